"""``companion identify``: a flight log written by `FlightLog` fitted back to its plant."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.errors import CompanionError
from companion.flightlog import FlightLog, TickRecord, read_response
from companion.types import Obstacles, VelocityCommand, vec3

DT = 0.02


def write_log(path: Path, tau_s: float, delay_s: float, seconds: float = 60.0) -> None:
    """A flight log of a first-order plant (same tau on every axis) flown on random steps."""
    rng = np.random.default_rng(3)
    log = FlightLog(path, ())
    v = np.zeros(3)
    queue: list[np.ndarray] = [np.zeros(3)] * round(delay_s / (DT / 10))
    u = np.zeros(3)
    for k in range(round(seconds / DT)):
        if k % 100 == 0:
            u = rng.uniform(-2.0, 2.0, 3) * (1.0, 1.0, 0.5)
        # The first second the vehicle is still taking off: no setpoint of ours is flown.
        flown = k * DT >= 1.0
        log.write(TickRecord(
            t_s=k * DT, state="navigating" if flown else "engaging", goal_index=0,
            mode="OFFBOARD", armed=True, pos_ned_m=vec3(0, 0, -2),
            vel_ned_m_s=v + rng.normal(0.0, 0.02, 3), yaw_rad=0.0, pose_age_s=0.0,
            goal_ned_m=vec3(5, 0, -2), setpoint="control" if flown else "climb",
            command=VelocityCommand(u.copy(), 0.0), v1=math.nan, h_min_m2=math.nan, phase="",
            limits_active=(), obstacles=Obstacles.empty(), late_s=0.0, compute_s=0.0,
            overruns=0,
        ))  # fmt: skip
        for _ in range(10):
            queue.append(u)
            v = v + (queue.pop(0) - v) * (DT / 10) / tau_s
    log.close()


def test_identify_prints_the_fitted_model_as_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_log(tmp_path / "f.csv", 0.9, 0.1)
    assert main(["identify", str(tmp_path / "f.csv"), "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["horizontal"]["confident"] and fit["vertical"]["confident"]
    assert fit["horizontal"]["tau_s"] == pytest.approx(0.9, rel=0.08)
    assert fit["delay_s"] == pytest.approx(0.1, abs=0.03)
    assert fit["suggested"]["limits.tau_s"] >= fit["horizontal"]["tau_s"]
    assert fit["suggested"]["limits.tau_s"] in (0.9, 0.95)
    assert fit["flown_ticks"] == fit["ticks"] - 50


def test_identify_text_says_what_to_set(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_log(tmp_path / "f.csv", 0.6, 0.0, seconds=30.0)
    assert main(["identify", str(tmp_path / "f.csv")]) == 0
    out = capsys.readouterr().out
    assert "confident" in out and "limits.tau_s: 0.6" in out


def test_a_log_without_excitation_is_not_confident_and_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = FlightLog(tmp_path / "hover.csv", ())
    log.close()
    assert main(["identify", str(tmp_path / "hover.csv")]) == 1
    assert "too little excitation" in capsys.readouterr().out


def test_a_file_that_is_not_a_flight_log_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(CompanionError, match="not a flight log"):
        read_response(tmp_path / "x.csv")
    assert main(["identify", str(tmp_path / "missing.csv")]) == 2


def test_the_log_carries_the_identified_model_columns(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.csv", ())
    log.write(TickRecord(
        t_s=0.0, state="navigating", goal_index=0, mode="OFFBOARD", armed=True,
        pos_ned_m=None, vel_ned_m_s=None, yaw_rad=0.0, pose_age_s=0.0, goal_ned_m=vec3(0, 0, 0),
        setpoint="none", command=None, v1=math.nan, h_min_m2=math.nan, phase="",
        limits_active=(), obstacles=Obstacles.empty(), late_s=0.0, compute_s=0.0, overruns=0,
        filter_tau_s=1.1, ident_tau_h_s=1.1, ident_tau_v_s=math.nan, ident_delay_s=0.06,
    ))  # fmt: skip
    log.close()
    header, row = (tmp_path / "f.csv").read_text().splitlines()
    cells = dict(zip(header.split(","), row.split(","), strict=True))
    assert cells["filter_tau_s"] == "1.1" and cells["ident_tau_h_s"] == "1.1"
    assert cells["ident_tau_v_s"] == "" and cells["ident_delay_s"] == "0.06"


def test_a_bad_identification_setting_names_its_field() -> None:
    from companion.config.mission import mission_from_dict
    from companion.errors import ConfigError

    goals = [{"pos_ned_m": [1.0, 0.0, -2.0]}]
    with pytest.raises(ConfigError, match=r"identification\.max_delay_s"):
        mission_from_dict(
            {"goals": goals, "identification": {"max_delay_s": 3.0}}, "m.yaml", Path(".")
        )
    m = mission_from_dict(
        {"goals": goals, "identification": {"enabled": False}}, "m.yaml", Path(".")
    )
    model = m.config.identification.build(0.4)
    assert not model.enabled and model.configured_tau_s == 0.4


def test_companion_status_shows_the_filter_model_and_what_was_identified() -> None:
    from companion.cli.status import format_status

    summary = {"state": "navigating", "mode": "OFFBOARD", "filter_tau_s": 1.09,
               "ident_tau_h_s": 1.09, "ident_tau_v_s": None, "ident_delay_s": 0.06}  # fmt: skip
    text = format_status({"vehicle_id": "uav1", "summary": summary}, "socket")
    assert (
        "filter tau 1.09 s (identified tau 1.09 s horizontal, - s vertical, delay 0.06 s)" in text
    )
    summary.update(ident_tau_h_s=None, ident_delay_s=None, filter_tau_s=0.4)
    assert "filter tau 0.40 s (not identified yet)" in format_status({"summary": summary}, "x")


def test_a_fit_on_enough_data_that_is_not_one_lag_is_offered_as_a_starting_point() -> None:
    from companion.cli.identify import suggested_tau_s
    from companion.ident import AxisEstimate

    poor = AxisEstimate(tau_s=1.56, rel_se=0.126, blocks=249.0, confident=False)
    sparse = AxisEstimate(tau_s=0.16, rel_se=0.17, blocks=2.0, confident=False)
    assert suggested_tau_s(poor, sparse) is None
    assert suggested_tau_s(poor, sparse, fitted=True) == pytest.approx(1.6)
    assert suggested_tau_s(sparse, sparse, fitted=True) is None
