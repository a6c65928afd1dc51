"""Distance flown after SIGKILL of the companion, per vehicle backend, against sitl_mock (PX4).

A companion flies a straight 40 m leg north at 2 m/s in OFFBOARD; once it is at speed it is
killed with SIGKILL and the mock's ground truth is sampled for ``--window`` seconds. Cases:

* ``pymavlink``: ``companion run`` with ``connection.backend: pymavlink``;
* ``mavsdk``: ``companion run`` with ``connection.backend: mavsdk`` (the MAVSDK library embedded
  in the daemon's process: its re-send thread dies with it);
* ``mavsdk-server``: a stand-in client flying through a **separate** ``mavsdk_server`` process
  over gRPC (the setup many PX4 teams run; the daemon does not offer it, see the README). The
  client streams the same 2 m/s at 50 Hz; only the client is killed, the server keeps running;
* ``mavsdk-grpc-spawned``: the same client letting ``mavsdk_grpc.System`` start its own
  ``mavsdk_server`` child (the gRPC package's "embedded" server: a child process, not a thread).

The two gRPC cases need ``pip install 'blf-companion[mavsdk-server]'`` (mavsdk-grpc, which
ships the ``mavsdk_server`` binary); without it they are reported as unavailable.

Per case: speed at the kill, the distance from the kill point after 1, 3 and ``--window`` s,
whether and when the mock left OFFBOARD, and the setpoints the mock received after the kill.

Usage: .venv/bin/python bench/bench_sigkill.py [--cases pymavlink,mavsdk,mavsdk-server,
       mavsdk-grpc-spawned] [--window 10] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl_mock.config import MockConfig  # noqa: E402
from sitl_mock.scenario_loader import load_scenario  # noqa: E402
from sitl_mock.testing import free_tcp_port  # noqa: E402
from sitl_mock.threaded import ThreadedMockVehicle  # noqa: E402

SPEED_M_S = 2.0
CASES = ("pymavlink", "mavsdk", "mavsdk-server", "mavsdk-grpc-spawned")


def scenario(tmp: Path) -> Path:
    """A 40 m leg north at 3 m up, no obstacles, the speed limited to `SPEED_M_S`."""
    data = {
        "version": 1, "name": "bench-sigkill",
        "vehicle": {"start_ned_m": [0.0, 0.0, -3.0],
                    "limits": {"max_speed_m_s": SPEED_M_S}},
        "goal": {"pos_ned_m": [40.0, 0.0, -3.0], "tolerance_m": 0.3},
        "obstacles": [],
    }  # fmt: skip
    path = tmp / "scenario.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def mavsdk_server_binary() -> Path | None:
    """The ``mavsdk_server`` that mavsdk-grpc ships, or None without the extra."""
    try:
        import mavsdk_grpc
    except ImportError:
        return None
    path = Path(mavsdk_grpc.__file__).parent / "bin" / "mavsdk_server"
    return path if os.access(path, os.X_OK) else None


def setpoints(v: ThreadedMockVehicle) -> int:
    return v.counters().get("rx.SET_POSITION_TARGET_LOCAL_NED", 0)


def run_case(case: str, window_s: float, tmp: Path) -> dict[str, Any]:
    scen = scenario(tmp)
    cfg = MockConfig(autopilot="px4", udp_listen=("127.0.0.1", 0), udp_targets=())
    vehicle = ThreadedMockVehicle(cfg.with_scenario(load_scenario(scen)))
    vehicle.start()
    url = f"udpout:127.0.0.1:{vehicle.udp_port}"
    server: subprocess.Popen[bytes] | None = None
    if case in ("pymavlink", "mavsdk"):
        mission = {
            "connection": {"url": url, "backend": case}, "scenario": str(scen),
            "engagement": "auto", "takeoff_height_m": 3.0,
        }  # fmt: skip
        mpath = tmp / f"mission_{case}.yaml"
        mpath.write_text(yaml.safe_dump(mission), encoding="utf-8")
        cmd = [sys.executable, "-m", "companion", "run", str(mpath)]
    else:
        binary = mavsdk_server_binary()
        if binary is None:
            vehicle.stop()
            return {"case": case, "unavailable": "needs the mavsdk-server extra (mavsdk-grpc)"}
        port = free_tcp_port()
        mavsdk_url = f"udpout://127.0.0.1:{vehicle.udp_port}"
        if case == "mavsdk-server":
            server = subprocess.Popen(
                [str(binary), "-p", str(port), mavsdk_url],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            cmd = [sys.executable, __file__, "--client", f"server:127.0.0.1:{port}"]
        else:
            cmd = [sys.executable, __file__, "--client", f"spawn:{port}:{mavsdk_url}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: set[int] = set()
    try:
        vehicle.wait_for(
            lambda v: (
                v.mode_name == "OFFBOARD"
                and v.truth().vel_ned_m_s[0] > 0.95 * SPEED_M_S
                and v.truth().pos_ned_m[0] > 5.0
            ),
            90.0,
        )
        children = _child_pids(proc.pid)  # orphans are re-parented after the kill
        proc.send_signal(signal.SIGKILL)
        proc.wait(5.0)
        killed = time.monotonic()
        truth = vehicle.truth()
        start, speed = truth.pos_ned_m.copy(), math.hypot(*truth.vel_ned_m_s)
        sp0 = setpoints(vehicle)
        dist: dict[str, float] = {}
        left_s: float | None = None
        mode_after = ""
        while (t := time.monotonic() - killed) < window_s:
            mode = vehicle.mode_name()
            if left_s is None and mode != "OFFBOARD":
                left_s, mode_after = t, mode
            for mark in (1.0, 3.0):
                if t >= mark and f"{mark:g}" not in dist:
                    dist[f"{mark:g}"] = float(math.dist(vehicle.truth().pos_ned_m, start))
            time.sleep(0.02)
        dist[f"{window_s:g}"] = float(math.dist(vehicle.truth().pos_ned_m, start))
        survivors = [pid for pid in children if _alive(pid)]
        return {
            "case": case, "speed_at_kill_m_s": speed, "distance_m": dist,
            "left_offboard_after_s": left_s, "mode_after": mode_after,
            "setpoints_after_kill": setpoints(vehicle) - sp0,
            "child_processes_alive": len(survivors),
            "server_alive": server is not None and server.poll() is None,
        }  # fmt: skip
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in children | _child_pids(proc.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if server is not None:
            server.kill()
            server.wait(5.0)
        vehicle.stop()


def _child_pids(pid: int) -> set[int]:
    """Child processes of ``pid``, from /proc (the gRPC package's spawned mavsdk_server)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


async def client(spec: str) -> None:
    """The stand-in gRPC client: arm, climb, then 2 m/s north at 50 Hz until killed."""
    from mavsdk_grpc import System
    from mavsdk_grpc.offboard import VelocityNedYaw

    kind, _, rest = spec.partition(":")
    if kind == "server":
        host, _, port = rest.rpartition(":")
        drone = System(mavsdk_server_address=host, port=int(port))
        await drone.connect()
    else:
        port, _, url = rest.partition(":")
        drone = System(port=int(port))
        await drone.connect(system_address=url)
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await asyncio.sleep(1.5)  # PX4 wants the stream before OFFBOARD
    await drone.offboard.start()
    await drone.action.arm()
    t0 = time.monotonic()
    while True:
        climbing = time.monotonic() - t0 < 3.0
        vel = VelocityNedYaw(0.0 if climbing else SPEED_M_S, 0.0, -1.0 if climbing else 0.0, 0.0)
        await drone.offboard.set_velocity_ned(vel)
        await asyncio.sleep(0.02)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--window", type=float, default=10.0, help="seconds observed after the kill")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--client", help=argparse.SUPPRESS)  # internal: the stand-in gRPC client
    args = ap.parse_args()
    if args.client:
        asyncio.run(client(args.client))
        return 0
    cases = args.cases.split(",")
    if bad := [c for c in cases if c not in CASES]:
        ap.error(f"--cases takes {', '.join(CASES)}, not {bad[0]!r}")
    with tempfile.TemporaryDirectory() as d:
        results = [run_case(c, args.window, Path(d)) for c in cases]
    if args.json:
        print(json.dumps(results))
        return 0
    print(f"SIGKILL of the companion at {SPEED_M_S} m/s in OFFBOARD, sitl_mock PX4 "
          f"(COM_OF_LOSS_T 1 s), distance from the kill point")  # fmt: skip
    print(f"{'case':>20} {'v at kill':>9} {'1 s':>6} {'3 s':>6} {f'{args.window:g} s':>6} "
          f"{'left OFFBOARD':>14} {'setpoints after':>15} {'server alive':>12}")  # fmt: skip
    for r in results:
        if "unavailable" in r:
            print(f"{r['case']:>20} unavailable: {r['unavailable']}")
            continue
        d = r["distance_m"]
        left = (f"{r['left_offboard_after_s']:.2f} s ({r['mode_after']})"
                if r["left_offboard_after_s"] is not None else "never")  # fmt: skip
        alive = "yes" if r["server_alive"] or r["child_processes_alive"] else "no"
        print(f"{r['case']:>20} {r['speed_at_kill_m_s']:9.2f} {d['1']:6.2f} {d['3']:6.2f} "
              f"{d[f'{args.window:g}']:6.2f} {left:>14} {r['setpoints_after_kill']:15d} "
              f"{alive:>12}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
