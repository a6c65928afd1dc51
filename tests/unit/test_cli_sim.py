"""``companion sim``: the paper's scenarios fly safely, the JSON summary is complete, bad configs
stop with exit code 2 and the field path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.cli import main

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PAPER = ["paper_sec41.yaml", "paper_exp1.yaml", "paper_exp2.yaml"]
FIELDS = {
    "reached", "time_to_goal_s", "final_distance_m", "min_clearance_m", "collisions",
    "max_speed_m_s", "max_yaw_rate_rad_s",
}  # fmt: skip


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, object]]:
    code = main(["sim", *args, "--json"])
    out = capsys.readouterr().out
    return code, json.loads(out)


@pytest.mark.parametrize("name", PAPER)
@pytest.mark.parametrize(
    ("law", "plant"),
    [("default", "lagged"), ("default", "kinematic"), ("paper_exact", "kinematic")],
)
def test_paper_scenarios_reach_the_goal_without_collision(
    capsys: pytest.CaptureFixture[str], name: str, law: str, plant: str
) -> None:
    code, summary = run_json(capsys, str(CONFIGS / name), "--law", law, "--plant", plant)
    assert summary.keys() >= FIELDS
    assert summary["reached"] is True
    assert summary["collisions"] == 0
    assert isinstance(summary["min_clearance_m"], float) and summary["min_clearance_m"] > 0
    assert isinstance(summary["final_distance_m"], float) and summary["final_distance_m"] < 0.25
    assert code == 0


def test_the_section_4_1_scenario_is_a_real_threat_to_the_unfiltered_law(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # The obstacles are timed to cross the path: the holonomic law without the lag-aware
    # filter enters a zone on the lagged plant. This keeps the scenario honest as a test.
    code, summary = run_json(
        capsys, str(CONFIGS / "paper_sec41.yaml"), "--law", "holonomic", "--plant", "lagged"
    )
    assert summary["collisions"] >= 1
    assert code == 1


def test_out_writes_the_flight_log_and_the_four_figures(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, _ = run_json(capsys, str(CONFIGS / "paper_exp1.yaml"), "--out", str(tmp_path))
    assert code == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(
        ["flight_log.csv", "motion_3d.png", "obstacle_distance.png", "position.png",
         "orientation.png"]
    )  # fmt: skip
    for png in tmp_path.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (tmp_path / "flight_log.csv").read_text().splitlines()
    assert len(rows) > 100
    assert "obs_virtual-1_n_m" in rows[0]


def bad_config(tmp_path: Path, mutate: dict[str, object]) -> Path:
    data = yaml.safe_load((CONFIGS / "paper_exp1.yaml").read_text())
    for dotted, value in mutate.items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node[int(key)] if key.isdigit() else node[key]
        if value is KeyError:
            del node[leaf]
        else:
            node[leaf] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        ({"goal.tolerance_m": "close"}, "goal.tolerance_m"),  # wrong type
        ({"vehicle.colour": "red"}, "vehicle.colour"),  # unknown key
        ({"goal.pos_ned_m": KeyError}, "goal.pos_ned_m"),  # missing field
        ({"obstacles.1.radius_m": -0.3}, "obstacles[1].radius_m"),  # out of range
        ({"controller.law": "magic"}, "controller.law"),  # not one of the choices
        ({"controller.holonomic": {"c2": "big"}}, "controller.holonomic.c2"),  # law parameter
    ],
)
def test_bad_configs_exit_2_naming_the_field(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, mutate: dict[str, object], field: str
) -> None:
    code = main(["sim", str(bad_config(tmp_path, mutate))])
    err = capsys.readouterr().err
    assert code == 2
    assert f"  {field}: " in err


def test_a_bad_config_gives_exit_2_and_no_traceback_as_a_process(tmp_path: Path) -> None:
    path = bad_config(tmp_path, {"sim.duration_s": 0})
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "sim", str(path)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "sim.duration_s: Input should be greater than 0" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_the_compiled_backend_without_numba_exits_2_naming_the_extra(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Fault injection: an installation without the [fast] extra (numba not importable).
    from companion.control import kernel

    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(kernel, "_compiled", [])
    path = bad_config(tmp_path, {"controller.backend": "compiled"})
    assert main(["sim", str(path)]) == 2
    err = capsys.readouterr().err
    assert "blf-companion[fast]" in err and "Traceback" not in err
    auto = bad_config(tmp_path, {"controller.backend": "auto", "sim.duration_s": 1})
    assert main(["sim", str(auto), "--json"]) == 1  # runs (as plain Python), not reached in 1 s
