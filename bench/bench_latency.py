"""Daemon latency and CPU against sitl_mock on loopback, at 50 Hz and 200 Hz, 10 obstacles.

The daemon runs as its own process (``python -m companion run``) so its CPU time can be read
from /proc; the mock runs on a thread of this process. During a steady stretch of a long,
obstacle-rich flight the bench reads, per tick, from the daemon's flight log:

* ``compute``: tick wake-up -> setpoint handed to the socket (estimate, obstacles, law, state
  machine, encode, send);
* ``deadline->out``: the tick's absolute deadline -> setpoint out (adds the wake-up jitter;
  negative when an early-woken tick had its setpoint out before its deadline);
* ``pose-in->out``: receive stamp of the pose the tick used -> setpoint out. This includes the
  wait for the tick: the loop runs on its own clock (setpoints only from the tick), so without
  phase lock and early wake the pose waits up to one period; ``control.phase_lock`` slews the
  tick grid to sit just after the pose arrivals, and ``control.early_wake`` starts the tick as
  soon as the fresh pose is complete if its deadline is at most ``early_wake_window`` of a
  period away (else the tick runs at its deadline, as without it);
* ``early``: the share of ticks that started early, and the median / max of how early (ms);
* ``old pose``: ticks that used a pose at least half a period old, i.e. that ran just before
  their pose arrived and used the one a period older (these make the p99).

* ``mock pose->sp``: measured at the mock, independent of the daemon's own stamps: the mock's
  send of LOCAL_POSITION_NED -> its receipt of the next setpoint (both loopback hops, both
  parsers, and for MAVSDK its own thread hand-over, which the daemon's stamps cannot see).

Each rate runs with every combination of ``--phase-lock``, ``--early-wake``, ``--backends`` and
``--vehicles`` (``connection.backend``: pymavlink and/or mavsdk, side by side in one run)
asked for. Per backend (``controller.backend`` of the mission) the bench also reads:

* ``RSS``: the daemon's resident memory (``VmRSS`` of /proc/PID/status) at the end of the window,
  and its peak (``VmHWM``);
* ``start``: process spawn -> the mock's first message from the daemon (interpreter, imports,
  mission, law, link), to the mock's 10 ms physics step. ``compiled-cold`` runs ``compiled``
  with an empty ``NUMBA_CACHE_DIR``, so its start includes compiling the kernel; ``compiled``
  uses a cache filled beforehand (what every start after the first one sees).

The mock's physics (which paces its streams) runs at max(100 Hz, rate), so the pose stream
really arrives at the rate the daemon requests (at 100 Hz physics a 200 Hz request gives 100 Hz).
``att split`` is how far the mock's ATTITUDE stream runs behind LOCAL_POSITION_NED (modulo the
period): pose-in->out uses the older of the two, so it cannot go below the split.

Usage: .venv/bin/python bench/bench_latency.py [--rates 50,200] [--phase-lock off,on]
       [--early-wake off,on] [--backends python,compiled-cold,compiled]
       [--vehicles pymavlink,mavsdk] [--window 8] [--json]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl_mock import streams  # noqa: E402
from sitl_mock.config import MockConfig  # noqa: E402
from sitl_mock.scenario_loader import load_scenario  # noqa: E402
from sitl_mock.threaded import ThreadedMockVehicle  # noqa: E402

OBSTACLES = 10


def scenario(tmp: Path) -> Path:
    """A 30 m leg with ten obstacles beside it (evaluated every tick, none blocking)."""
    obstacles: list[dict[str, Any]] = []
    for i in range(OBSTACLES):
        side = 1.0 if i % 2 else -1.0
        north = 3.0 + 3.0 * i
        if i % 3 == 0:
            motion: dict[str, Any] = {"type": "static", "pos_ned_m": [north, side * 5.0, -3.0]}
        else:
            motion = {"type": "circle", "center_ned_m": [north, side * 6.0, -3.0],
                      "radius_m": 1.0, "speed_m_s": 0.4}  # fmt: skip
        obstacles.append({"id": f"o{i}", "radius_m": 0.5, "motion": motion})
    data = {
        "version": 1, "name": "bench-latency",
        "vehicle": {"start_ned_m": [0.0, 0.0, -3.0]},
        "goal": {"pos_ned_m": [40.0, 0.0, -3.0], "tolerance_m": 0.3},
        "obstacles": obstacles,
    }  # fmt: skip
    path = tmp / "scenario.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def status_kb(pid: int, key: str) -> int:
    """A ``kB`` field of /proc/PID/status (VmRSS, VmHWM)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def fill_numba_cache(cache_dir: Path) -> None:
    """Compile the kernel into ``cache_dir`` once, in a process of its own."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    code = "from companion.control import kernel; assert kernel.load_compiled() is not None"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True)


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def run(
    rate_hz: float,
    window_s: float,
    tmp: Path,
    phase_lock: bool,
    early_wake: bool,
    backend: str = "python",
    link: str = "pymavlink",
) -> dict[str, Any]:
    scen = scenario(tmp)
    cfg = MockConfig(
        autopilot="px4", udp_listen=("127.0.0.1", 0), udp_targets=(),
        physics_rate_hz=max(100.0, rate_hz),
    )  # fmt: skip
    vehicle = ThreadedMockVehicle(cfg.with_scenario(load_scenario(scen)))
    vehicle.start()
    probe = _RoundTrip(vehicle)
    tag = f"{int(rate_hz)}_{int(phase_lock)}{int(early_wake)}_{backend}_{link}"
    log = tmp / f"log_{tag}.csv"
    mission = {
        "connection": {"url": f"udpout:127.0.0.1:{vehicle.udp_port}", "backend": link},
        "scenario": str(scen), "engagement": "auto", "takeoff_height_m": 3.0,
        "control": {"rate_hz": rate_hz, "pose_rate_hz": rate_hz, "phase_lock": phase_lock,
                    "early_wake": early_wake},
        "controller": {"backend": backend.removesuffix("-cold")},
        "flight_log": str(log),
    }  # fmt: skip
    env = dict(os.environ)
    if backend == "compiled-cold":
        env["NUMBA_CACHE_DIR"] = str(tmp / f"numba-cold-{tag}")  # empty: compiles at start
    elif backend == "compiled":
        env["NUMBA_CACHE_DIR"] = str(tmp / "numba-warm")
        if not (tmp / "numba-warm").exists():
            fill_numba_cache(tmp / "numba-warm")
    mpath = tmp / f"mission_{tag}.yaml"
    mpath.write_text(yaml.safe_dump(mission), encoding="utf-8")
    spawn = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", str(mpath)], cwd=ROOT, env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        vehicle.wait_for(lambda v: v.counters["rx.HEARTBEAT"] > 0, 60.0)
        start_s = time.perf_counter() - spawn
        vehicle.wait_for(
            lambda v: v.mode_name == "OFFBOARD" and abs(v.truth().vel_ned_m_s[0]) > 0.5, 30.0
        )
        c0, w0 = cpu_s(proc.pid), time.monotonic()
        probe.start()
        time.sleep(window_s)  # the measurement window itself
        round_trips = probe.stop()
        c1, w1 = cpu_s(proc.pid), time.monotonic()
        rss_kb, hwm_kb = status_kb(proc.pid, "VmRSS"), status_kb(proc.pid, "VmHWM")
        split_ms = vehicle.call(lambda v: _attitude_split_s(v.streams, rate_hz)) * 1e3
    finally:
        proc.terminate()
        proc.wait(10)
        vehicle.stop()
    with log.open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["state"] == "navigating" and r["pose_age_s"]]
    rows = rows[len(rows) // 10 :]  # steady part
    compute = [float(r["compute_s"]) * 1e3 for r in rows]
    late = [float(r["late_s"]) * 1e3 for r in rows]
    early = [float(r["early_s"]) * 1e3 for r in rows]
    out = [c + lt - e for c, lt, e in zip(compute, late, early, strict=True)]
    age = [float(r["pose_age_s"]) * 1e3 for r in rows]
    pose = [a + c for a, c in zip(age, compute, strict=True)]
    leads = [e for e in early if e > 0.0] or [0.0]
    half_period_ms = 500.0 / rate_hz
    return {
        "rate_hz": rate_hz,
        "phase_lock": phase_lock,
        "early_wake": early_wake,
        "backend": backend,
        "vehicle": link,
        "start_s": start_s,
        "rss_mb": rss_kb / 1024.0,
        "peak_rss_mb": hwm_kb / 1024.0,
        "obstacles": OBSTACLES,
        "ticks": len(rows),
        "overruns": int(rows[-1]["overruns"]) if rows else 0,
        "compute_ms": (statistics.median(compute), pct(compute, 0.99)),
        "deadline_to_out_ms": (statistics.median(out), pct(out, 0.99)),
        "pose_in_to_out_ms": (statistics.median(pose), pct(pose, 0.99)),
        "early_pct": 100.0 * sum(e > 0.0 for e in early) / max(1, len(rows)),
        "early_ms": (statistics.median(leads), max(leads)),
        "old_pose_ticks": sum(a >= half_period_ms for a in age),
        "cpu_pct": 100.0 * (c1 - c0) / (w1 - w0),
        "att_split_ms": split_ms,
        "mock_round_trip_ms": (
            (statistics.median(round_trips), pct(round_trips, 0.99)) if round_trips else (0, 0)
        ),
    }


class _RoundTrip:
    """At the mock: LOCAL_POSITION_NED sent -> the next setpoint received (wall clock, ms).

    A bench probe on the mock's internals (its stream sender and its flight stack's setpoint
    entry, both on the mock's thread), so it sees every backend the same way.
    """

    def __init__(self, vehicle: ThreadedMockVehicle) -> None:
        self._mock = vehicle.vehicle
        self._pose_out_s: float | None = None
        self._on = False
        self.samples: list[float] = []
        send, setpoint = self._mock._send_stream, self._mock.stack.setpoint

        def send_stream(msg_id: int) -> None:
            send(msg_id)
            if msg_id == streams.LOCAL_POSITION_NED:
                self._pose_out_s = time.perf_counter()

        def on_setpoint(*args: Any) -> bool:
            pose, self._pose_out_s = self._pose_out_s, None
            if self._on and pose is not None:  # the first setpoint after a pose
                self.samples.append(1e3 * (time.perf_counter() - pose))
            return setpoint(*args)

        self._mock._send_stream = send_stream  # type: ignore[method-assign]
        self._mock.stack.setpoint = on_setpoint  # type: ignore[method-assign]

    def start(self) -> None:
        self._on = True

    def stop(self) -> list[float]:
        self._on = False
        return list(self.samples)


def _attitude_split_s(sched: streams.StreamScheduler, rate_hz: float) -> float:
    """How long after LOCAL_POSITION_NED the mock sends ATTITUDE, modulo the loop period.

    ``pose_age_s`` is the age of the older of the two, so when the mock happened to start
    the two streams on different physics steps no tick can see both fresh: pose-in->out is at
    least this split (or the period minus it). Read from the mock's stream schedule.
    """
    nxt = sched._next_s  # a bench diagnostic: the mock has no public getter for it
    period = 1.0 / rate_hz
    return (nxt[streams.ATTITUDE] - nxt[streams.LOCAL_POSITION_NED]) % period


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="50,200")
    ap.add_argument("--phase-lock", default="off,on", help="control.phase_lock settings to run")
    ap.add_argument("--early-wake", default="off,on", help="control.early_wake settings to run")
    ap.add_argument(
        "--backends", default="python", help="controller.backend of each run: python, compiled "
        "(kernel cache filled first) and/or compiled-cold (empty cache: compiles at start)",
    )  # fmt: skip
    ap.add_argument(
        "--vehicles", default="pymavlink", help="connection.backend of each run: pymavlink "
        "and/or mavsdk",
    )  # fmt: skip
    ap.add_argument("--window", type=float, default=8.0, help="seconds of steady flight measured")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as d:
        locks, wakes = args.phase_lock.split(","), args.early_wake.split(",")
        for flag, values in (("--phase-lock", locks), ("--early-wake", wakes)):
            if bad := [v for v in values if v not in ("on", "off")]:
                ap.error(f"{flag} takes on and/or off, not {bad[0]!r}")
        backends = args.backends.split(",")
        if bad := [b for b in backends if b not in ("python", "compiled", "compiled-cold")]:
            ap.error(f"--backends takes python, compiled, compiled-cold, not {bad[0]!r}")
        links = args.vehicles.split(",")
        if bad := [v for v in links if v not in ("pymavlink", "mavsdk")]:
            ap.error(f"--vehicles takes pymavlink, mavsdk, not {bad[0]!r}")
        for rate in (float(r) for r in args.rates.split(",")):
            for lock in locks:
                for wake in wakes:
                    for backend in backends:
                        for link in links:
                            results.append(
                                run(rate, args.window, Path(d), lock == "on", wake == "on",
                                    backend, link)
                            )  # fmt: skip
    if args.json:
        print(json.dumps(results))
        return 0
    print(f"daemon vs sitl_mock on loopback, {OBSTACLES} obstacles, default law (median / p99, ms)")
    print(f"{'rate':>6} {'lock':>4} {'early':>5} {'backend':>13} {'vehicle':>9} {'ticks':>6} "
          f"{'overruns':>8} "
          f"{'compute':>15} {'deadline->out':>15} {'pose-in->out':>15} "
          f"{'early % / med / max':>21} {'old pose':>8} {'CPU %core':>10} {'att split':>9} "
          f"{'start s':>7} {'RSS MB':>7} {'peak MB':>7} {'mock pose->sp':>15}")  # fmt: skip
    for r in results:
        cells = [f"{a:6.3f} / {b:6.3f}" for a, b in
                 (r["compute_ms"], r["deadline_to_out_ms"], r["pose_in_to_out_ms"])]  # fmt: skip
        lock = "on" if r["phase_lock"] else "off"
        wake = "on" if r["early_wake"] else "off"
        lead = f"{r['early_pct']:5.1f} / {r['early_ms'][0]:5.2f} / {r['early_ms'][1]:5.2f}"
        tail = f"{r['old_pose_ticks']:8d} {r['cpu_pct']:10.1f} {r['att_split_ms']:9.2f}"
        mem = f"{r['start_s']:7.2f} {r['rss_mb']:7.1f} {r['peak_rss_mb']:7.1f}"
        rt = "{:6.3f} / {:6.3f}".format(*r["mock_round_trip_ms"])
        print(f"{r['rate_hz']:6.0f} {lock:>4} {wake:>5} {r['backend']:>13} {r['vehicle']:>9} "
              f"{r['ticks']:6d} {r['overruns']:8d} {cells[0]:>15} {cells[1]:>15} {cells[2]:>15} "
              f"{lead:>21} {tail} {mem} {rt:>15}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
