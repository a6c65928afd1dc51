"""End to end: the daemon identifies a slow mock vehicle in flight and flies its filter on it.

The mock is told its response (``--tau``, ``--tau-z``, ``--delay``); the daemon is configured
for 0.4 s. The assertions read the mock's ground truth for the flight and the parameters the
mock was given for the fit: `companion identify` on the flight log must find them.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from companion.cli.demo import run_demo

CONFIGS = Path(__file__).resolve().parents[2] / "configs"

pytestmark = pytest.mark.integration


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
