"""`companion run` as a real process: SIGTERM, SIGKILL, and clear start-up errors.

The daemon runs as ``python -m companion run MISSION`` against a thread-hosted sitl_mock on
loopback; every wait is a condition with a deadline.
"""

from __future__ import annotations

import csv
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from companion.harness.mock import mock_config
from sitl_mock import ThreadedMockVehicle
from sitl_mock.testing import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "configs" / "paper_exp1.yaml"
EXTERNAL = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}

pytestmark = pytest.mark.integration


def write_mission(tmp: Path, **fields: Any) -> Path:
    data: dict[str, Any] = {
        "name": "process-test",
        "connection": {"url": "udpout:127.0.0.1:1", "connect_timeout_s": 10.0},
        "scenario": str(SCENARIO),
        "engagement": "auto",
        "takeoff_height_m": 1.5,
        "flight_log": str(tmp / "log.csv"),
    }
    data.update(fields)
    path = tmp / "mission.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def companion(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "companion", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


@pytest.fixture
def vehicle(request: pytest.FixtureRequest) -> Iterator[ThreadedMockVehicle]:
    v = ThreadedMockVehicle(mock_config(SCENARIO, request.param))
    v.start()
    yield v
    v.stop()


def speed(v: Any) -> float:
    return math.hypot(*v.truth().vel_ned_m_s)


# (autopilot, connection.backend): the MAVSDK backend flies PX4 only.
BACKENDS = [("px4", "pymavlink"), ("ardupilot", "pymavlink"), ("px4", "mavsdk")]
# SIGTERM through MAVSDK is opt-in (suite time); its SIGKILL and stall cases fly by default.
SIGTERM_CASES = [("px4", "pymavlink"), ("ardupilot", "pymavlink"),
                 pytest.param("px4", "mavsdk", marks=pytest.mark.slow)]  # fmt: skip


def fly_until_moving(
    vehicle: ThreadedMockVehicle, tmp_path: Path, backend: str = "pymavlink"
) -> subprocess.Popen[str]:
    autopilot = vehicle.vehicle.config.autopilot
    url = f"udpout:127.0.0.1:{vehicle.udp_port}"
    mission = write_mission(tmp_path, connection={"url": url, "backend": backend})
    proc = companion("run", str(mission))
    try:
        vehicle.wait_for(
            # Flying toward the goal: horizontal speed (the takeoff climbs vertically).
            lambda v: v.mode_name == EXTERNAL[autopilot]
            and math.hypot(*v.truth().vel_ned_m_s[:2]) > 0.3,
            timeout_s=30.0,
        )  # fmt: skip
    except BaseException:
        proc.kill()
        raise
    return proc


@pytest.mark.parametrize(("vehicle", "backend"), SIGTERM_CASES, indirect=["vehicle"])
def test_sigterm_commands_the_safe_action_exits_0_and_completes_the_log(
    vehicle: ThreadedMockVehicle, backend: str, tmp_path: Path
) -> None:
    proc = fly_until_moving(vehicle, tmp_path, backend)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10.0)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    hold = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}[vehicle.vehicle.config.autopilot]
    vehicle.wait_for(lambda v: v.mode_name == hold, timeout_s=3.0)
    assert "stopped in navigating" in out or "stopped in holding" in out
    with (tmp_path / "log.csv").open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    assert len(rows) > 100
    assert all(len(r) == len(header) for r in rows)  # no torn last line
    assert rows[-1][header.index("state")] in ("navigating", "holding")


@pytest.mark.parametrize(("vehicle", "backend"), BACKENDS, indirect=["vehicle"])
def test_sigkill_mid_flight_stops_the_vehicle_within_the_setpoint_loss_bound(
    vehicle: ThreadedMockVehicle, backend: str, tmp_path: Path
) -> None:
    # With MAVSDK embedded, its re-send thread dies with the daemon: the stream stops too.
    proc = fly_until_moving(vehicle, tmp_path, backend)
    proc.kill()
    at_kill = vehicle.truth()
    killed = time.monotonic()
    proc.wait(timeout=5.0)
    # The fastest the vehicle went afterwards: it may still be speeding up to the last command.
    v_max = float(np.linalg.norm(at_kill.vel_ned_m_s))
    farthest = 0.0
    while time.monotonic() - killed < 5.0:
        t = vehicle.truth()
        farthest = max(farthest, float(np.linalg.norm(t.pos_ned_m - at_kill.pos_ned_m)))
        v_max = max(v_max, float(np.linalg.norm(t.vel_ned_m_s)))
        time.sleep(0.02)
    # The README's set-up (the demo's): GUID_TIMEOUT / COM_OF_LOSS_T 1 s, then PX4 holds
    # (COM_OBL_RC_ACT 5) and ArduCopter zeroes the velocity in GUIDED. Flying on for 1 s and
    # braking from v (the mock's 0.5 s velocity time constant) bound the distance.
    assert farthest <= v_max * (1.0 + 0.5) + 0.15, (farthest, v_max)
    assert speed(vehicle) < 0.1  # stopped
    mode = {"px4": "AUTO.LOITER", "ardupilot": "GUIDED"}[vehicle.vehicle.config.autopilot]
    assert vehicle.mode_name() == mode and vehicle.armed()
    assert vehicle.report()["collisions"] == []


def run_to_exit(*args: str, timeout_s: float = 20.0) -> tuple[int, str]:
    proc = companion(*args)
    _, err = proc.communicate(timeout=timeout_s)
    assert "Traceback" not in err, err
    return proc.returncode, err


def test_wrong_url_is_a_config_error_naming_the_field(tmp_path: Path) -> None:
    mission = write_mission(tmp_path, connection={"url": "udp:localhost"})
    code, err = run_to_exit("run", str(mission))
    assert code == 2
    assert "connection.url" in err and "expected udpin" in err


def test_config_error_names_the_bad_field(tmp_path: Path) -> None:
    mission = write_mission(tmp_path, engagment="auto", failsafe={"pose_timeout_s": -1})
    code, err = run_to_exit("run", str(mission))
    assert code == 2
    assert "engagment" in err and "failsafe.pose_timeout_s" in err


def test_missing_mission_file_is_a_clear_error(tmp_path: Path) -> None:
    code, err = run_to_exit("run", str(tmp_path / "nope.yaml"))
    assert code == 2 and "nope.yaml" in err


def test_unreachable_vehicle_gives_up_after_the_connect_timeout(tmp_path: Path) -> None:
    port = free_udp_port()  # nobody listens there
    mission = write_mission(
        tmp_path, connection={"url": f"udpout:127.0.0.1:{port}", "connect_timeout_s": 1.0}
    )
    start = time.monotonic()
    code, err = run_to_exit("run", str(mission))
    assert code == 2
    assert "no autopilot heartbeat" in err and str(port) in err
    assert time.monotonic() - start < 10.0


def test_refused_tcp_connection_is_a_clear_error(tmp_path: Path) -> None:
    port = free_tcp_port()
    mission = write_mission(tmp_path, connection={"url": f"tcp:127.0.0.1:{port}"})
    code, err = run_to_exit("run", str(mission))
    assert code == 2
    assert f"cannot open tcp:127.0.0.1:{port}" in err


def test_wrong_autopilot_is_refused(tmp_path: Path) -> None:
    v = ThreadedMockVehicle(mock_config(SCENARIO, "ardupilot"))
    v.start()
    try:
        mission = write_mission(
            tmp_path, autopilot="px4", connection={"url": f"udpout:127.0.0.1:{v.udp_port}"}
        )
        code, err = run_to_exit("run", str(mission))
    finally:
        v.stop()
    assert code == 2 and "expected a px4 autopilot, the vehicle is ardupilot" in err


@pytest.mark.parametrize("vehicle", ["px4"], indirect=True)
def test_sigusr1_reengages_after_a_failsafe_and_nothing_else_does(
    vehicle: ThreadedMockVehicle, tmp_path: Path
) -> None:
    proc = fly_until_moving(vehicle, tmp_path)
    try:
        vehicle.blackout(1.0)
        vehicle.wait_for(lambda v: v.mode_name == "AUTO.LOITER", timeout_s=5.0)
        window_end = time.monotonic() + 1.5  # link healthy again: the daemon must stay out
        while time.monotonic() < window_end:
            assert vehicle.mode_name() == "AUTO.LOITER"
            time.sleep(0.05)
        proc.send_signal(signal.SIGUSR1)
        vehicle.wait_for(lambda v: v.mode_name == "OFFBOARD", timeout_s=10.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
    assert proc.returncode == 0, err
    assert "failsafe: pose stale" in err and "re-engaged by the operator" in err


def test_unwritable_flight_log_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    mission = write_mission(tmp_path, flight_log=str(blocker / "log.csv"))
    code, err = run_to_exit("run", str(mission))
    assert code == 2 and "cannot write the flight log" in err
