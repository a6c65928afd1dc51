"""End to end: the daemon flies the paper's scenarios against sitl_mock over loopback MAVLink.

Every assertion reads the MOCK's ground-truth report (where the vehicle really was), never
what the daemon believes. Real time, real sockets, free ports.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.harness.flight import run_demo

CONFIGS = Path(__file__).resolve().parents[2] / "configs"

pytestmark = pytest.mark.integration


# Opt-in (`-m slow`): Section 4.1 is flown by default over Zenoh on both personalities
# (test_daemon_tracks.py) and by the demo; experiment 2 on ArduPilot; experiment 1 on PX4 is
# the scenario of most other flights (tests/integration/flying.py).
SLOW_REPEATS = {("paper_sec41", "px4"), ("paper_sec41", "ardupilot"), ("paper_exp2", "px4"),
                ("paper_exp1", "px4")}  # fmt: skip
FLIGHTS = [
    pytest.param(s, a, marks=[pytest.mark.slow] if (s, a) in SLOW_REPEATS else [])
    for s in ("paper_sec41", "paper_exp1", "paper_exp2")
    for a in ("px4", "ardupilot")
    if (s, a) != ("paper_exp1", "ardupilot")  # flown through the CLI below
]


@pytest.mark.parametrize(("scenario", "autopilot"), FLIGHTS)
def test_auto_engagement_flies_the_scenario_to_the_goal_without_collision(
    scenario: str, autopilot: str, tmp_path: Path
) -> None:
    result = run_demo(CONFIGS / f"{scenario}.yaml", autopilot, out_dir=tmp_path, timeout_s=60.0)
    s, report = result.summary, result.report
    assert s["reached"], f"goal not reached: {s}"
    assert s["collisions"] == 0, report["collisions"]
    assert s["min_clearance_m"] > 0.0
    assert s["final_distance_m"] <= report["goal"]["tolerance_m"] + 0.1
    assert result.daemon.final_state.value == "holding"
    # The stop at the end handed the vehicle to the autopilot's hold mode.
    assert report["modes"][-1]["mode"] in ("AUTO.LOITER", "BRAKE")
    assert result.daemon.stop_action_sent
    # Every tick is in the flight log, and the figures were drawn from it.
    with (tmp_path / "flight_log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == result.daemon.ticks
    assert {r["state"] for r in rows} >= {"engaging", "navigating", "holding"}
    assert all((tmp_path / f).is_file() for f in ("motion_3d.png", "report.json"))
    # Early wake (on by default): ticks started on their fresh pose, never more than the
    # window (20 % of the 20 ms period) before their deadline, and never late and early at once.
    early = [(float(r["early_s"]), float(r["late_s"])) for r in rows if float(r["early_s"]) > 0.0]
    assert len(early) == result.daemon.early_ticks > 0
    assert max(e for e, _ in early) <= 0.2 * 0.02 + 1e-6
    assert all(late == 0.0 for _, late in early)


def test_demo_command_prints_one_json_object_from_the_mock_report(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "demo", str(CONFIGS / "paper_exp1.yaml"),
         "--autopilot", "ardupilot", "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=90, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    report = json.loads((tmp_path / "report.json").read_text())
    for key in ("reached", "time_to_goal_s", "final_distance_m", "min_clearance_m",
                "collisions", "max_speed_m_s"):  # fmt: skip
        assert key in summary
    assert summary["reached"] and summary["collisions"] == 0
    assert summary["time_to_goal_s"] == report["goal"]["arrival_s"]
    assert summary["min_clearance_m"] == min(c["clearance_m"] for c in report["min_clearance"])
    assert len(list(tmp_path.glob("*.png"))) == 4
