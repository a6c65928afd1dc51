"""How far the vehicle flies after the daemon is SIGKILLed, per design and autopilot.

The daemon runs as its own process (``python -m companion run``) and flies a straight leg at a
steady speed (1 or 3 m/s: the law's cruise speed and the speed limit) 5 m up; the mock runs on
a thread of this process. Once the speed has been steady for half a second the daemon gets
SIGKILL, and the mock's ground truth tells how far the vehicle went from where it was at that
instant: the largest 3D distance over the next 10 s (``max``), where it came to rest
(``rest``), how much height it lost and the mode it ended in.

Designs (``control.setpoint``): ``velocity`` (velocity + yaw rate only) and
``position_velocity`` (also a position target: where the vehicle is, plus
``control.setpoint_lookahead_s`` of the command). Autopilot set-ups: the firmware default of
the setpoint-loss timeout (``GUID_TIMEOUT`` 3 s, ``COM_OF_LOSS_T`` 1 s), the daemon's default
limit ``failsafe.max_setpoint_loss_s`` (1 s), and a tight one (default 0.2 s). PX4 runs with
``COM_OBL_RC_ACT`` 5 (Hold) unless ``--px4-default-action`` adds the firmware default 0
(Position mode, which with the mock's idle transmitter descends on the throttle).

Usage (take the flight lock: timing-sensitive):
    flock /work/coord/flight.lock .venv/bin/python bench/bench_failstop.py [--speeds 1,3]
        [--autopilots px4,ardupilot] [--designs velocity,position_velocity]
        [--timeouts default,1,0.2] [--lookahead 0] [--px4-default-action] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl_mock.config import MockConfig  # noqa: E402
from sitl_mock.threaded import ThreadedMockVehicle  # noqa: E402

HEIGHT_M = 5.0
EXTERNAL = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
TIMEOUT_PARAM = {"px4": "COM_OF_LOSS_T", "ardupilot": "GUID_TIMEOUT"}
FIRMWARE_DEFAULT_S = {"px4": 1.0, "ardupilot": 3.0}


@dataclass(frozen=True)
class Case:
    """One measurement."""

    autopilot: str
    design: str
    speed_m_s: float
    timeout_s: float
    px4_action: int = 5
    lookahead_s: float = 0.0


def mission(tmp: Path, port: int, case: Case) -> Path:
    """A 200 m leg north at HEIGHT_M, cruise speed = speed limit = the case's speed."""
    data: dict[str, Any] = {
        "name": "failstop",
        "connection": {"url": f"udpout:127.0.0.1:{port}", "connect_timeout_s": 10.0},
        "engagement": "auto",
        "takeoff_height_m": HEIGHT_M,
        "goals": [{"pos_ned_m": [200.0, 0.0, -HEIGHT_M]}],
        "controller": {"law": "default", "holonomic": {"cruise_speed_m_s": case.speed_m_s}},
        "limits": {"max_speed_m_s": case.speed_m_s},
        "control": {"setpoint": case.design, "setpoint_lookahead_s": case.lookahead_s},
        # The check would refuse the firmware defaults; here they are measured on purpose.
        "failsafe": {"max_setpoint_loss_s": None},
    }
    path = tmp / "mission.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def params(case: Case) -> dict[str, float]:
    out = {TIMEOUT_PARAM[case.autopilot]: case.timeout_s}
    if case.autopilot == "px4":
        out["COM_OBL_RC_ACT"] = float(case.px4_action)
    return out


def fly(case: Case) -> dict[str, Any]:
    """Fly one case; return the measurement (positions from the mock's ground truth)."""
    cfg = MockConfig(
        autopilot=case.autopilot,  # type: ignore[arg-type]
        udp_listen=("127.0.0.1", 0),
        udp_targets=(),
        params=params(case),
    )
    vehicle = ThreadedMockVehicle(cfg).start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = mission(Path(tmp), vehicle.udp_port, case)
            proc = subprocess.Popen(
                [sys.executable, "-m", "companion", "run", str(path)],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
            try:
                return _measure(vehicle, proc, case)
            finally:
                if proc.poll() is None:
                    proc.kill()
                proc.wait()
    finally:
        vehicle.stop()


def _steady(vehicle: ThreadedMockVehicle, case: Case) -> bool:
    v = vehicle.truth().vel_ned_m_s
    return bool(
        vehicle.mode_name() == EXTERNAL[case.autopilot]
        and abs(math.hypot(v[0], v[1]) - case.speed_m_s) < 0.03 * case.speed_m_s
        and abs(v[2]) < 0.05
    )


def _measure(
    vehicle: ThreadedMockVehicle, proc: subprocess.Popen[str], case: Case
) -> dict[str, Any]:
    deadline = time.monotonic() + 60.0
    steady_since: float | None = None
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"daemon exited early: {proc.stderr.read() if proc.stderr else ''}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"never steady at {case.speed_m_s} m/s ({vehicle.mode_name()})")
        if _steady(vehicle, case):
            steady_since = steady_since or time.monotonic()
            if time.monotonic() - steady_since >= 0.5:
                break
        else:
            steady_since = None
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    truth = vehicle.truth()
    kill_pos, kill_height = truth.pos_ned_m.copy(), -float(truth.pos_ned_m[2])
    t0 = time.monotonic()
    farthest, lowest, rest_s = 0.0, kill_height, math.nan
    while time.monotonic() - t0 < 10.0:
        t = vehicle.truth()
        farthest = max(farthest, float(np.linalg.norm(t.pos_ned_m - kill_pos)))
        lowest = min(lowest, -float(t.pos_ned_m[2]))
        still = float(np.linalg.norm(t.vel_ned_m_s)) < 0.05
        if still and math.isnan(rest_s):
            rest_s = time.monotonic() - t0
        elif not still:
            rest_s = math.nan
        if still and time.monotonic() - t0 - rest_s > 1.0:
            break
        time.sleep(0.02)
    end = vehicle.truth()
    return {
        "autopilot": case.autopilot,
        "design": case.design,
        "lookahead_s": case.lookahead_s,
        "speed_m_s": case.speed_m_s,
        "timeout_s": case.timeout_s,
        "px4_action": case.px4_action if case.autopilot == "px4" else None,
        "max_m": round(farthest, 2),
        "rest_m": round(float(np.linalg.norm(end.pos_ned_m - kill_pos)), 2),
        "height_lost_m": round(kill_height - lowest, 2),
        "stopped_after_s": None if math.isnan(rest_s) else round(rest_s, 2),
        "mode": vehicle.mode_name(),
        "on_ground": bool(end.on_ground),
    }


def cases(args: argparse.Namespace) -> list[Case]:
    out: list[Case] = []
    for autopilot in args.autopilots.split(","):
        for timeout in args.timeouts.split(","):
            t_s = FIRMWARE_DEFAULT_S[autopilot] if timeout == "default" else float(timeout)
            if autopilot == "px4" and timeout == "default" and "1" in args.timeouts.split(","):
                continue  # PX4's default is the daemon's limit: measured once
            for design in args.designs.split(","):
                for speed in (float(s) for s in args.speeds.split(",")):
                    case = Case(autopilot, design, speed, t_s, lookahead_s=args.lookahead)
                    out.append(case)
                    if autopilot == "px4" and args.px4_default_action and design == "velocity":
                        out.append(replace(case, px4_action=0))
    return out


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| autopilot | setpoint | timeout (s) | loss action | speed (m/s) | max distance (m) "
        "| rest (m) | height lost (m) | stopped after (s) | mode |\n|" + "---|" * 10
    )
    lines = [head]
    for r in rows:
        action = "" if r["px4_action"] is None else str(r["px4_action"])
        lines.append(
            f"| {r['autopilot']} | {r['design']} | {r['timeout_s']:g} | {action} | "
            f"{r['speed_m_s']:g} | {r['max_m']:.2f} | {r['rest_m']:.2f} | "
            f"{r['height_lost_m']:.2f} | {r['stopped_after_s']} | {r['mode']} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--speeds", default="1,3")
    p.add_argument("--autopilots", default="px4,ardupilot")
    p.add_argument("--designs", default="velocity,position_velocity")
    p.add_argument("--timeouts", default="default,1,0.2")
    p.add_argument("--lookahead", type=float, default=0.0)
    p.add_argument("--px4-default-action", action="store_true")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    rows = []
    for case in cases(args):
        row = fly(case)
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    print(json.dumps(rows, indent=1) if args.json else table(rows))


if __name__ == "__main__":
    main()
