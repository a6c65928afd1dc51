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


@pytest.mark.parametrize(
    ("backend", "default", "expected"),
    [
        ("compiled", "python", "compiled"),
        ("auto", "python", "compiled"),
        ("python", "auto", "python"),
        (None, "python", "python"),
        (None, "auto", "compiled"),
    ],
)
def test_controller_backend_selects_how_the_law_is_evaluated(
    tmp_path: Path, backend: str | None, default: str, expected: str
) -> None:
    pytest.importorskip("numba")
    controller = {} if backend is None else {"backend": backend}
    scenario = load_scenario(write(tmp_path, {**MINIMAL, "controller": controller}))
    for law in ("default", "holonomic"):
        config = scenario.controller.model_copy(update={"law": law})
        built = config.build(VehicleLimits(), default_backend=default)  # type: ignore[arg-type]
        assert built.backend == expected  # type: ignore[attr-defined]


def test_controller_backend_must_be_one_of_three(tmp_path: Path) -> None:
    data = {**MINIMAL, "controller": {"backend": "fast"}}
    assert "controller.backend" in problems(tmp_path, data)


@pytest.mark.parametrize("value", [True, False])
def test_the_old_compiled_key_is_refused_naming_the_new_one(tmp_path: Path, value: bool) -> None:
    data = {**MINIMAL, "controller": {"safety": {"compiled": value}}}
    with pytest.raises(ConfigError, match=r"controller\.safety\.compiled was replaced by "
                       r"controller\.backend"):  # fmt: skip
        load_scenario(write(tmp_path, data))


def test_compiled_without_numba_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Fault injection: an installation without the [fast] extra.
    import sys

    from companion.control import kernel
    from companion.errors import CompanionError, DependencyError

    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(kernel, "_compiled", [])
    scenario = load_scenario(write(tmp_path, {**MINIMAL, "controller": {"backend": "compiled"}}))
    with pytest.raises(DependencyError, match=r"blf-companion\[fast\]") as info:
        scenario.controller.build(VehicleLimits())
    assert isinstance(info.value, CompanionError)  # the CLI turns it into exit code 2
    auto = scenario.controller.model_copy(update={"backend": "auto"})
    assert auto.build(VehicleLimits()).backend == "python"  # type: ignore[attr-defined]


def test_a_scenario_floor_is_optional_and_refuses_a_goal_beneath_it(tmp_path: Path) -> None:
    free = load_scenario(write(tmp_path, MINIMAL))
    assert free.vehicle.min_height_m is None and free.keep_in() is None
    floored = {**MINIMAL, "vehicle": {"start_ned_m": [0, 0, -1], "min_height_m": 0.5}}
    keep = load_scenario(write(tmp_path, floored)).keep_in()
    assert keep is not None and keep.margins_m([0.0, 0.0, -1.0]) == {"floor": 0.5}
    high = {**MINIMAL, "vehicle": {"start_ned_m": [0, 0, -1], "min_height_m": 1.0}}
    reasons = problems(tmp_path, high)  # goal 1 m up, the law's floor at 1.3 m
    assert any("vehicle.min_height_m" in r for r in reasons.values())
    assert "vehicle.min_height_m" in problems(
        tmp_path, {**MINIMAL, "vehicle": {"start_ned_m": [0, 0, -1], "min_height_m": -1}}
    )


def test_a_bad_evasion_parameter_names_its_path(tmp_path: Path) -> None:
    data = {**MINIMAL, "controller": {"safety": {"evade_directions": 0}}}
    found = problems(tmp_path, data)
    assert "evade_directions" in found["controller.safety"]
    ok = {**MINIMAL, "controller": {"safety": {"evade": False, "evade_margin_m": 0.2}}}
    scenario = load_scenario(write(tmp_path, ok))
    assert scenario.controller.safety.evade is False
