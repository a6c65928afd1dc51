"""The per-tick CSV flight log: columns, empty cells for unknowns, and back to a Trace."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.errors import CompanionError
from companion.flightlog import FlightLog, TickRecord, read_trace, sidecar_path
from companion.plots import write_figures
from companion.types import Obstacles, VelocityCommand, vec3


def record(t: float, pos: tuple[float, float, float] | None, with_cmd: bool = True) -> TickRecord:
    obs = Obstacles(np.array([[1.0, 0, -2], [0, 3, -2]]), np.zeros((2, 3)), np.array([0.5, 0.7]),
                    ("ball", "pole"))  # fmt: skip
    return TickRecord(
        t_s=t, state="navigating", goal_index=0, mode="OFFBOARD", armed=True,
        pos_ned_m=vec3(*pos) if pos else None, vel_ned_m_s=vec3(0.5, 0, 0) if pos else None,
        yaw_rad=0.1, pose_age_s=0.004, goal_ned_m=vec3(5, 0, -2), setpoint="control",
        command=VelocityCommand(vec3(1, 0, 0), 0.0) if with_cmd else None, v1=2.0, h_min_m2=0.5,
        phase="navigate", limits_active=("speed", "cbf"), obstacles=obs, late_s=0.0002,
        compute_s=0.0003, overruns=0,
    )  # fmt: skip


def test_rows_have_every_column_and_unknowns_are_empty(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.csv", ("ball", "pole"))
    log.write(record(0.0, None, with_cmd=False))
    log.write(record(0.02, (0.0, 0.0, -2.0)))
    log.close()
    with (tmp_path / "f.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and log.rows == 2
    first, second = rows
    assert first["pos_n_m"] == "" and first["cmd_vn_m_s"] == "" and first["obs_ball_h_m2"] == ""
    assert float(second["obs_ball_h_m2"]) == pytest.approx(1.0 - 0.25)
    assert float(second["clearance_min_m"]) == pytest.approx(0.5)
    assert float(second["goal_dist_m"]) == pytest.approx(5.0)
    assert second["limits_active"] == "cbf|speed"
    assert "nan" not in (tmp_path / "f.csv").read_text()


def test_read_trace_gives_the_plots_what_they_need(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.csv", ("ball", "pole"))
    log.write(record(1.0, None))
    for k in range(5):
        log.write(record(1.0 + 0.02 * (k + 1), (0.1 * k, 0.0, -2.0)))
    log.close()
    tr = read_trace(tmp_path / "f.csv")
    assert tr.t_s.shape == (5,) and tr.t_s[0] == 0.0
    assert tr.obstacle_ids == ("ball", "pole")
    assert tr.obstacle_pos_ned_m.shape == (5, 2, 3)
    np.testing.assert_allclose(tr.obstacle_radius_m, [0.5, 0.7])
    np.testing.assert_allclose(tr.goal_ned_m, [5, 0, -2])
    assert math.isclose(float(tr.clearance_m()[0, 0]), 0.5)


def test_plot_command_draws_the_four_figures_from_a_log(tmp_path: Path) -> None:
    from companion.cli import main

    log = FlightLog(tmp_path / "f.csv", ("ball", "pole"))
    for k in range(20):
        log.write(record(0.02 * k, (0.1 * k, 0.0, -2.0)))
    log.close()
    assert main(["plot", str(tmp_path / "f.csv"), "--out", str(tmp_path / "figs")]) == 0
    assert len(list((tmp_path / "figs").glob("*.png"))) == 4


def test_a_file_that_is_not_a_log_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(CompanionError, match="not a flight log"):
        read_trace(tmp_path / "x.csv")
    with pytest.raises(CompanionError, match="cannot read"):
        read_trace(tmp_path / "missing.csv")


def test_obstacles_unknown_at_open_go_to_the_sidecar_and_back_into_the_trace(
    tmp_path: Path,
) -> None:
    # Live tracks appear by id during the flight: no fixed column can exist for them.
    path = tmp_path / "flight.csv"
    log = FlightLog(path, [])
    for k in range(5):
        present = ("sim/a", "sim/b") if k >= 2 else ("sim/a",)
        obstacles = Obstacles(
            np.array([[float(k), 1.0, -2.0], [0.0, float(k), -3.0]][: len(present)]),
            np.zeros((len(present), 3)),
            np.array([0.5, 0.25][: len(present)]),
            present,
        )
        rec = record(0.1 * k, (0.0, 0.0, -2.0))
        log.write(dataclasses.replace(rec, obstacles=obstacles))
    log.close()
    side = sidecar_path(path)
    rows = side.read_text().splitlines()
    assert rows[0] == "t_s,id,n_m,e_m,d_m,r_m,h_m2"
    assert len(rows) == 1 + 5 + 3  # sim/a every tick, sim/b from the third
    trace = read_trace(path)
    assert trace.obstacle_ids == ("sim/a", "sim/b")
    np.testing.assert_allclose(trace.obstacle_pos_ned_m[4, 0], [4.0, 1.0, -2.0])
    assert np.isnan(trace.obstacle_pos_ned_m[0, 1]).all()
    np.testing.assert_allclose(trace.obstacle_pos_ned_m[3, 1], [0.0, 3.0, -3.0])
    np.testing.assert_allclose(trace.obstacle_radius_m, [0.5, 0.25])
    assert write_figures(trace, tmp_path / "fig")  # NaN stretches draw without error


def test_rows_reach_the_file_at_each_flush_and_all_of_them_on_close(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    log = FlightLog(path, ("ball", "pole"))

    def on_disk() -> int:
        with path.open() as fh:
            return len(list(csv.DictReader(fh)))

    for k in range(60):  # 50 Hz for 1.2 s: batches of rows, a flush at t = 0 and t = 1.0
        log.write(record(0.02 * k, (0.02 * k, 0.0, -2.0)))
        if k == 50:
            assert on_disk() == 51  # the row that triggered the flush is on disk
    assert log.rows == 60
    log.close()
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["t_s"]) for r in rows] == pytest.approx([0.02 * k for k in range(60)])
    assert [float(r["pos_n_m"]) for r in rows] == pytest.approx([0.02 * k for k in range(60)])


def test_a_full_disk_stops_the_log_once_and_never_raises(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    log = FlightLog(tmp_path / "f.csv", ("ball", "pole"))
    for k in range(40):
        log.write(record(0.02 * k, (0.0, 0.0, -2.0)))
    written = log.rows
    # The disk fills up: /dev/full fails every write with ENOSPC, as a full card does.
    log._file = Path("/dev/full").open("w", encoding="utf-8")  # noqa: SIM115 - replaces the file
    with caplog.at_level("ERROR", logger="companion.flightlog"):
        for k in range(40, 200):
            log.write(record(0.02 * k, (0.0, 0.0, -2.0)))
        log.close()
    assert log.failed is not None and "space" in log.failed.lower()
    assert [r.levelname for r in caplog.records] == ["ERROR"]  # said once
    assert written <= log.rows < 200 and log.rows + log.rows_lost == 200
    assert len(log_rows := (tmp_path / "f.csv").read_text().splitlines()) >= 1
    assert all(line.count(",") == log_rows[0].count(",") for line in log_rows[1:])
