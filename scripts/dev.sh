#!/usr/bin/env bash
# One entry point for the README's two commands and for CI:
#   bash scripts/dev.sh demo [ARGS]   set up .venv, run the main job
#   bash scripts/dev.sh test [ARGS]   set up .venv, run ruff, mypy and the test suite
#   bash scripts/dev.sh fleet [ARGS]  set up .venv, fly the fleet demo (README, "A fleet")
set -euo pipefail
cd "$(dirname "$0")/.."

py=${PYTHON:-}
if [ -z "$py" ]; then
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      py=$cand; break
    fi
  done
fi
[ -n "$py" ] || { echo "dev.sh: Python 3.11 is required (set PYTHON=/path/to/python3.11)" >&2; exit 2; }

# (Re)install only when the project metadata changed: keeps repeated runs fast.
stamp=.venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)
if [ ! -f "$stamp" ]; then
  [ -x .venv/bin/python ] || "$py" -m venv .venv
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e '.[dev]'
  rm -f .venv/.installed-*; touch "$stamp"
fi

cmd=${1:-}; shift || true
case "$cmd" in
  demo)
    # The main job: a full mock flight on loopback. sitl_mock (PX4 personality) and the daemon
    # fly the paper's Section 4.1 scenario; the mock's ground-truth report is printed and the
    # flight log, report and the paper's four figures are written to out/demo/.
    exec .venv/bin/companion demo configs/paper_sec41.yaml --out out/demo "$@" ;;
  fleet)
    # A fleet of five crossing a circle through two moving obstacles, over a Zenoh router with
    # mutual TLS and access control (certificates made for the run); reports in out/fleet/.
    exec .venv/bin/companion demo configs/fleet_moving.yaml --fleet 5 --zenoh-tls --out out/fleet "$@" ;;
  test)
    .venv/bin/ruff check .
    .venv/bin/mypy
    # pytest exits 5 when it collected no test: that must fail, not pass silently.
    check() { if [ "$1" -eq 5 ]; then echo "dev.sh: pytest collected no tests ($2)" >&2; return 1; fi; return "$1"; }
    set +e
    if [ "$#" -gt 0 ]; then
      .venv/bin/pytest "$@"; check $? "pytest $*"; exit $?
    fi
    # The whole suite: the unit tests (CPU-bound, no real-time flights) run beside the
    # real-time flights, which mostly wait on the clock; on 2 cores that saves their ~3 minutes.
    # The flights themselves use about a third of a core each, so two pytest-xdist workers fly
    # them two at a time (each test alone in its worker, on its own free ports; a worker that
    # runs dry takes queued tests from the other). The 20 slowest are listed: the suite's
    # budget (~10 minutes) is kept by looking at them. The unit report is printed after theirs.
    unit_log=$(mktemp)
    .venv/bin/pytest tests/unit -q >"$unit_log" 2>&1 &
    unit_pid=$!
    .venv/bin/pytest --ignore=tests/unit -n 2 --dist worksteal --durations=20
    check $? "tests outside tests/unit"; rest_rc=$?
    wait "$unit_pid"
    check $? "tests/unit"; unit_rc=$?
    echo "---- tests/unit ----"; cat "$unit_log"; rm -f "$unit_log"
    set -e
    if [ "$rest_rc" -ne 0 ]; then exit "$rest_rc"; fi
    exit "$unit_rc" ;;
  *)
    echo "usage: bash scripts/dev.sh demo|fleet|test [ARGS]" >&2; exit 2 ;;
esac
