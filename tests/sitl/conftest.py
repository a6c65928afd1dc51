"""Fixtures of the real-autopilot tier (marker ``sitl``).

The tier runs only where a SITL build is given:

* ``ARDUPILOT_SITL_BIN``: an ``arducopter`` SITL binary (``build/sitl/bin/arducopter``);
  ``ARDUPILOT_SITL_DEFAULTS`` optionally overrides its parameter defaults (by default
  ``Tools/autotest/default_params/copter.parm`` of the same checkout).
* ``PX4_SITL_ROOTFS``: the ``rootfs`` directory of a ``px4_sitl_default`` build (its
  ``../bin/px4`` and ``../etc`` are used).
* ``SITL_RESULTS``: optional JSON-lines file; each case appends its measured numbers there.

Without them every case is skipped at once with the reason (CI has no SITL). A variable that is
set but points at nothing is an error, not a skip.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import sitl_harness as h


def _ardupilot_paths() -> tuple[Path, Path] | str:
    value = os.environ.get(h.ENV_ARDUPILOT_BIN)
    if not value:
        return (
            f"{h.ENV_ARDUPILOT_BIN} is not set: the real-autopilot tier needs an ArduCopter "
            "SITL binary (README, 'Real-autopilot tier')"
        )
    binary = Path(value).expanduser().resolve()
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        pytest.fail(f"{h.ENV_ARDUPILOT_BIN}={value} is not an executable file")
    defaults_env = os.environ.get(h.ENV_ARDUPILOT_DEFAULTS)
    # build/sitl/bin/arducopter -> the checkout's Tools/autotest/default_params/copter.parm
    defaults = Path(defaults_env) if defaults_env else h.default_ardupilot_defaults(binary)
    if not defaults.is_file():
        pytest.fail(f"no ArduCopter defaults at {defaults}: set {h.ENV_ARDUPILOT_DEFAULTS}")
    return binary, defaults


def _px4_rootfs() -> Path | str:
    value = os.environ.get(h.ENV_PX4_ROOTFS)
    if not value:
        return (
            f"{h.ENV_PX4_ROOTFS} is not set: the real-autopilot tier needs a PX4 "
            "px4_sitl_default build (README, 'Real-autopilot tier')"
        )
    rootfs = Path(value).expanduser().resolve()
    if not (rootfs.parent / "bin" / "px4").is_file() or not (rootfs.parent / "etc").is_dir():
        pytest.fail(f"{h.ENV_PX4_ROOTFS}={value}: no ../bin/px4 and ../etc beside it")
    return rootfs


def make_sitl(autopilot: str) -> Callable[[Path], h.Sitl]:
    """A factory of the requested SITL, or skip the test with the reason."""
    if autopilot == "ardupilot":
        paths = _ardupilot_paths()
        if isinstance(paths, str):
            pytest.skip(paths)
        binary, defaults = paths
        return lambda workdir: h.ArduCopterSitl(binary, defaults, workdir)
    rootfs = _px4_rootfs()
    if isinstance(rootfs, str):
        pytest.skip(rootfs)
    return lambda workdir: h.Px4Sitl(rootfs, workdir)


@pytest.fixture(params=["ardupilot", "px4"])
def autopilot(request: pytest.FixtureRequest) -> str:
    """Both autopilots (each skipped without its build)."""
    return str(request.param)


@pytest.fixture
def booted(request: pytest.FixtureRequest) -> Iterator[Callable[..., h.Flight]]:
    """``booted(autopilot, sticks=...)``: a SITL booted and armable, torn down after the test."""
    stack: list[Any] = []

    def make(autopilot: str, **kwargs: Any) -> h.Flight:
        factory = make_sitl(autopilot)
        ctx = h.flight(factory)
        f = ctx.__enter__()
        stack.append(ctx)
        f.boot(**kwargs)
        return f

    yield make
    for ctx in reversed(stack):
        ctx.__exit__(None, None, None)


_ROW = pytest.StashKey[dict[str, Any]]()


def _daemon_commit() -> str:
    """The commit of the daemon under test (results rows say which code flew)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=h.ROOT,
                             capture_output=True, text=True, timeout=5, check=True)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip()


@pytest.fixture
def record(request: pytest.FixtureRequest) -> Callable[..., None]:
    """``record(flight, **numbers)``: the case's measured numbers, written with its outcome."""

    def write(f: h.Flight, **numbers: Any) -> None:
        row = request.node.stash.setdefault(_ROW, {})
        row.update(
            {
                "autopilot": f.sitl.name,
                "version": f.sitl.version,
                "armable_after_s": round(f.armable_after_s, 1),
            }
        )
        for k, v in numbers.items():
            # JSON has no infinity: "never" is null.
            row[k] = (round(v, 3) if math.isfinite(v) else None) if isinstance(v, float) else v

    return write


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    """Append one JSON line per flown case to ``SITL_RESULTS`` (passed / failed / xfailed)."""
    report = yield
    path = os.environ.get(h.ENV_RESULTS)
    row = item.stash.get(_ROW, None)
    if path and row is not None and report.when == "call":
        outcome = (
            "xfailed"
            if hasattr(report, "wasxfail") and report.skipped
            else "xpassed"
            if hasattr(report, "wasxfail")
            else report.outcome
        )
        if report.failed and "XPASS(strict)" in str(report.longrepr):
            outcome = "xpassed-strict"  # the feature landed: unmark the case
        line = {
            "case": item.name,
            "outcome": outcome,
            "daemon_commit": _daemon_commit(),
            "duration_s": round(report.duration, 1),
            "utc": round(time.time()),
            **row,
        }
        with Path(path).open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(line) + "\n")
    return report
