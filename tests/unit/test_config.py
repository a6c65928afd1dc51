"""The scenario config: the three paper files load, and every kind of error names its field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from companion.config.scenario import load_scenario
from companion.control.base import VehicleLimits
from companion.errors import ConfigError

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PAPER_FILES = ["paper_sec41.yaml", "paper_exp1.yaml", "paper_exp2.yaml"]

MINIMAL = {
    "name": "t",
    "vehicle": {"start_ned_m": [0, 0, -1]},
    "goal": {"pos_ned_m": [1, 0, -1]},
    "obstacles": [
        {"id": "a", "radius_m": 0.5, "motion": {"type": "static", "pos_ned_m": [5, 5, -1]}},
        {
            "id": "b",
            "radius_m": 0.5,
            "motion": {"type": "circle", "center_ned_m": [0, 3, -1], "radius_m": 1, "speed_m_s": 1},
        },
    ],
}


def write(tmp_path: Path, data: object) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.mark.parametrize("name", PAPER_FILES)
def test_the_paper_scenarios_load(name: str) -> None:
    scenario = load_scenario(CONFIGS / name)
    assert scenario.obstacles, "every paper scenario has moving obstacles"
    assert len(scenario.scripted_obstacles()) == len(scenario.obstacles)


def test_degrees_in_yaml_become_radians_inside(tmp_path: Path) -> None:
    data = {**MINIMAL, "goal": {"pos_ned_m": [1, 0, -1], "yaw_deg": 90}}
    goal = load_scenario(write(tmp_path, data)).goal.build()
    assert goal.yaw_rad == pytest.approx(math.pi / 2)


def test_vehicle_radius_inflates_every_obstacle(tmp_path: Path) -> None:
    data = {**MINIMAL, "vehicle": {"start_ned_m": [0, 0, -1], "radius_m": 0.25}}
    radii = [o.radius_m for o in load_scenario(write(tmp_path, data)).scripted_obstacles()]
    assert radii == [0.75, 0.75]


def problems(tmp_path: Path, data: object) -> dict[str, str]:
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, data))
    return dict(info.value.problems)


def test_wrong_type_names_the_field(tmp_path: Path) -> None:
    data = {**MINIMAL, "goal": {"pos_ned_m": [1, "north", -1]}}
    assert "goal.pos_ned_m[1]" in problems(tmp_path, data)


def test_unknown_key_names_the_field(tmp_path: Path) -> None:
    data = {**MINIMAL, "vehicle": {"start_ned_m": [0, 0, -1], "max_sped": 3}}
    assert "extra" in problems(tmp_path, data)["vehicle.max_sped"].lower()


def test_missing_field_names_the_field(tmp_path: Path) -> None:
    data = {k: v for k, v in MINIMAL.items() if k != "goal"}
    assert problems(tmp_path, data)["goal"] == "Field required"


def test_out_of_range_value_names_the_field_inside_a_list(tmp_path: Path) -> None:
    obstacles = [dict(o) for o in MINIMAL["obstacles"]]  # type: ignore[attr-defined]
    obstacles[1] = {**obstacles[1], "radius_m": -1}
    found = problems(tmp_path, {**MINIMAL, "obstacles": obstacles})
    assert "greater than 0" in found["obstacles[1].radius_m"]


def test_unknown_motion_type_names_the_field(tmp_path: Path) -> None:
    obstacles = [{"id": "a", "radius_m": 1, "motion": {"type": "teleport"}}]
    assert "obstacles[0].motion" in problems(tmp_path, {**MINIMAL, "obstacles": obstacles})


def test_non_finite_values_are_rejected(tmp_path: Path) -> None:
    path = tmp_path / "scenario.yaml"
    text = yaml.safe_dump(MINIMAL).replace("- -1\n", "- .nan\n", 1)
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert any("finite" in reason for _, reason in info.value.problems)


def test_duplicate_obstacle_ids_are_rejected(tmp_path: Path) -> None:
    obstacles = [MINIMAL["obstacles"][0]] * 2  # type: ignore[index]
    found = problems(tmp_path, {**MINIMAL, "obstacles": obstacles})
    assert any("unique" in reason for reason in found.values())


def test_invalid_yaml_reports_the_line(tmp_path: Path) -> None:
    path = tmp_path / "scenario.yaml"
    path.write_text("name: t\nvehicle: [unclosed\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.problems[0][0].startswith("line ")


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="No such file"):
        load_scenario(tmp_path / "absent.yaml")


@pytest.mark.parametrize(("compiled", "backend"), [(True, "compiled"), (False, "python")])
def test_controller_safety_compiled_selects_the_law_backend(
    tmp_path: Path, compiled: bool, backend: str
) -> None:
    pytest.importorskip("numba")
    data = {**MINIMAL, "controller": {"safety": {"compiled": compiled}}}
    scenario = load_scenario(write(tmp_path, data))
    law = scenario.controller.build(VehicleLimits())
    assert law.backend == backend  # type: ignore[attr-defined]


def test_controller_safety_compiled_must_be_a_bool(tmp_path: Path) -> None:
    data = {**MINIMAL, "controller": {"safety": {"compiled": "fast"}}}
    assert "controller.safety.compiled" in problems(tmp_path, data)
