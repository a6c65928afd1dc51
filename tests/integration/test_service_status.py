"""`companion status` against a daemon flying sitl_mock, and its per-flight logs.

The daemon runs as a process under systemd-like directories ($RUNTIME_DIRECTORY for the status
socket, $LOGS_DIRECTORY for the flights), or in-process with Zenoh on; `companion status` is
always a separate process, as an operator runs it. What the vehicle did is read from the mock's
ground truth.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from flying import flight, until

from companion.harness.mock import free_tcp_port, mock_config
from sitl_mock import ThreadedMockVehicle

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "configs" / "paper_exp1.yaml"

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def status(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", "status", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=30, check=False)  # fmt: skip


def test_status_follows_a_flight_and_the_flight_gets_its_own_log(tmp_path: Path) -> None:
    vehicle = ThreadedMockVehicle(mock_config(SCENARIO, "px4"))
    vehicle.start()
    run_dir, logs = tmp_path / "run", tmp_path / "logs"
    run_dir.mkdir()
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({
        "name": "status-test", "scenario": str(SCENARIO), "engagement": "auto",
        "takeoff_height_m": 1.0, "end_action": "land",
        "connection": {"url": f"udpout:127.0.0.1:{vehicle.udp_port}", "connect_timeout_s": 10},
    }))  # fmt: skip
    env = {**os.environ, "RUNTIME_DIRECTORY": str(run_dir), "LOGS_DIRECTORY": str(logs)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", str(mission)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    sock = run_dir / "status.sock"
    seen: list[str] = []
    arrived_distance = math.nan
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            got = status("--socket", str(sock), "--json")
            if got.returncode != 0:
                assert "no daemon status socket" in got.stderr, got.stderr  # not up yet
                time.sleep(0.2)
                continue
            st = json.loads(got.stdout)
            s = st["summary"]
            if not seen or seen[-1] != s["state"]:
                seen.append(s["state"])
            if s["state"] == "arrived" and math.isnan(arrived_distance):
                # Horizontal only: `arrived` hands over to LAND, which descends at once, and a
                # status call takes most of a second (mostly imports).
                goal = vehicle.report()["goal"]["pos_ned_m"]
                arrived_distance = math.dist(vehicle.truth().pos_ned_m[:2], goal[:2])
            if not vehicle.armed() and "arrived" in seen:
                break
        text = status("--socket", str(sock))
        assert text.returncode == 0 and "mode AUTO.LAND" in text.stdout, text.stdout
        assert f"via {sock}" in text.stdout
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        vehicle.stop()
    assert proc.returncode == 0, err
    # The state changed under our eyes: flying, then handed to the autopilot at the goal.
    assert "navigating" in seen and seen[-1] == "arrived", seen
    assert seen.index("navigating") < seen.index("arrived")
    assert arrived_distance < 0.5  # by the mock's truth, the vehicle was over the goal
    assert status("--socket", str(sock)).returncode == 2  # the daemon is gone, and says so
    # One flight, arm to disarm, in its own file; its summary line in the journal.
    (flight_log,) = logs.glob("flight-00001-*.csv")
    with flight_log.open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["armed"] == "1" and rows[-1]["armed"] == "0"
    assert {r["state"] for r in rows} >= {"navigating", "arrived"}
    summary = [ln for ln in err.splitlines() if "flight 1 ended (disarmed)" in ln]
    assert len(summary) == 1 and str(flight_log) in summary[0], err
    assert "Traceback" not in err


@pytest.mark.asyncio
async def test_status_over_zenoh_reads_the_daemons_telemetry(tmp_path: Path) -> None:
    port = free_tcp_port()
    zenoh = {"mode": "peer", "listen_endpoints": [f"tcp/127.0.0.1:{port}"],
             "multicast_scouting": False}  # fmt: skip
    tracks = {"publish": {"vehicle_id": "uav9", "telemetry_rate_hz": 5.0}}
    # The operator's copy of the mission: the daemon's Zenoh and publish sections.
    mission = tmp_path / "mission.yaml"
    # (A goal 1 m up is valid only with the floor paper_exp1 gives the daemon's copy.)
    mission.write_text(yaml.safe_dump({"goals": [{"pos_ned_m": [0, 0, -1]}],
                                       "vehicle": {"min_height_m": 0.5},
                                       "obstacles_from": "both", "zenoh": zenoh,
                                       "tracks": tracks}))  # fmt: skip
    seen: list[dict[str, Any]] = []
    overrides = {"obstacles_from": "both", "zenoh": zenoh, "tracks": tracks}
    async with flight("px4", "paper_exp1", mission=overrides) as (vehicle, daemon):
        deadline = time.monotonic() + 45.0
        while time.monotonic() < deadline:
            got = await asyncio.to_thread(status, "-c", str(mission), "--json")
            assert got.returncode == 0, got.stderr
            seen.append(json.loads(got.stdout))
            if seen[-1]["summary"]["state"] == "holding":
                break
        await until(lambda: daemon.memory.state.value == "holding", 5.0, "holding")
        goal = vehicle.report()["goal"]["pos_ned_m"]
    states = [s["summary"]["state"] for s in seen]
    assert states[-1] == "holding" and len(set(states)) >= 2, states
    last = seen[-1]
    assert last["vehicle_id"] == "uav9" and last["source"].startswith("zenoh blf/@v1/vehicles/uav9")
    assert last["summary"]["closest_id"] in {"virtual-1", "virtual-2"}
    assert last["summary"]["goal_count"] == 1
    assert [last["summary"][f"goal_{a}_m"] for a in "ned"] == pytest.approx(goal)
