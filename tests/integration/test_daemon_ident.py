"""End to end: the daemon identifies a slow mock vehicle in flight and flies its filter on it.

The mock is told its response (``--tau``, ``--tau-z``, ``--delay``); the daemon is configured
for 0.4 s. The assertions read the mock's ground truth for the flight and the parameters the
mock was given for the fit: `companion identify` on the flight log must find them.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flying import flight, until

from companion.cli.demo import run_demo
from companion.commands import State
from sitl_mock.dynamics import PERSONALITY_DYNAMICS, PX4_SIH_VEL_ERROR_M_S

CONFIGS = Path(__file__).resolve().parents[2] / "configs"

pytestmark = pytest.mark.integration


# Opt-in (suite time): the identifier on slow delayed plants is covered offline
# (test_ident.py, test_sim_ident.py); the PX4-personality flight below flies it by default.
@pytest.mark.slow
def test_a_slow_vehicle_is_identified_in_flight_and_the_filter_flies_on_it(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    daemons: list[Any] = []
    caplog.set_level(logging.WARNING, logger="companion.app")
    result = run_demo(
        CONFIGS / "paper_exp2.yaml",
        "px4",
        out_dir=tmp_path,
        timeout_s=60.0,
        mock_args=["--tau", "1.5", "--tau-z", "0.3", "--delay", "0.15"],
        on_daemon=daemons.append,
    )
    s, report = result.summary, result.report
    assert s["reached"], s
    assert s["collisions"] == 0, report["collisions"]
    model = daemons[0].response.model
    # The filter's model moved from the configured 0.4 s to what the vehicle does.
    assert model.tau_s == pytest.approx(1.5, rel=0.15)
    assert model.delay_s == pytest.approx(0.15, abs=0.05)
    slow = [r for r in caplog.records if "slower than configured" in r.getMessage()]
    assert len(slow) == 1 and "0.40" in slow[0].getMessage()
    # The same fit offline, from the log, through the CLI.
    out = subprocess.run(
        [sys.executable, "-m", "companion", "identify", str(tmp_path / "flight_log.csv"),
         "--json"],
        capture_output=True, text=True, check=True, timeout=60,
    )  # fmt: skip
    fit = json.loads(out.stdout)
    assert fit["horizontal"]["confident"]
    assert fit["horizontal"]["tau_s"] == pytest.approx(1.5, rel=0.15)
    assert fit["delay_s"] == pytest.approx(0.15, abs=0.05)
    assert fit["suggested"]["limits.tau_s"] >= 1.3


GOAL = (-3.0, 2.0, -8.0)  # 8 m east of paper_sec41's start, at its height


async def fly_leg_and_hold(lead_goal: bool, drift_fix: bool = True) -> tuple[float, float, Any]:
    """The PX4 personality flies 8 m east and holds 8 s: (overshoot, hold error), ground truth.

    The personality (tau 1.1 s) with PX4 SIH's velocity-estimate error (0.2 m/s rms, EKF2).
    ``drift_fix``: the drift correction and the goal as the holding setpoint's position.
    """
    mission = {
        "goals": [{"pos_ned_m": list(GOAL), "tolerance_m": 0.3}],
        "identification": {"lead_goal": lead_goal, "correct_drift": drift_fix},
        "control": {"hold_goal_position": drift_fix},
    }
    h, v = PX4_SIH_VEL_ERROR_M_S
    sih = replace(PERSONALITY_DYNAMICS["px4"], vel_error_std_m_s=h, vel_error_z_std_m_s=v)
    mock = {"dynamics": sih}
    async with flight("px4", "paper_sec41", mission=mission, mock=mock) as (vehicle, daemon):
        trace: list[tuple[float, np.ndarray]] = []

        async def sample(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                trace.append((time.monotonic(), vehicle.truth().pos_ned_m.copy()))
                await asyncio.sleep(0.05)

        sampler = asyncio.create_task(sample(60.0))
        try:
            await until(lambda: daemon.memory.state == State.HOLDING, 45.0, "arrival")
            t_arr = time.monotonic()
            await asyncio.sleep(8.0)
        finally:
            sampler.cancel()
        model = daemon.response.model
    past = max(float(p[1]) - GOAL[1] for _, p in trace)  # beyond the goal along the leg
    hold = max(math.dist(p.tolist(), GOAL) for t, p in trace if t >= t_arr + 2.0)
    return past, hold, model


@pytest.mark.asyncio
async def test_the_px4_personality_arrives_without_overshoot_and_holds_the_goal() -> None:
    """PX4 SITL overshot by 0.7 m and held 0.3-1.0 m off; the lag-led goal and the drift
    correction (PX4 SIH's velocity estimate wanders, so does the mock's) remove both."""
    past, hold, model = await fly_leg_and_hold(lead_goal=True)
    assert past < 0.15, f"overshot the goal by {past:.2f} m"
    assert hold < 0.15, f"held {hold:.2f} m off the goal"
    assert model.tau_h_s == pytest.approx(1.1, rel=0.15)


# Opt-in (suite time): it shows the mock's estimate error, the flight above the fix of it.
@pytest.mark.slow
@pytest.mark.asyncio
async def test_without_the_drift_correction_the_px4_personality_drifts_off_the_goal() -> None:
    """The mock shows PX4 SIH's hold problem: the velocity loop follows a wrong estimate."""
    _past, hold, _model = await fly_leg_and_hold(lead_goal=True, drift_fix=False)
    # Measured 0.24 m (the fix: 0.11 m); PX4 SIH itself 0.4-1.05 m before the fix.
    assert hold > 0.18, f"held within {hold:.2f} m without the fix: the mock lost the drift"
