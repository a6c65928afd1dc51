"""Mission config (field paths in errors), goal geometry, geofences, zones, obstacle sources."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.config.mission import load_mission, mission_from_dict
from companion.control.base import VehicleLimits
from companion.daemon.obstacles import ScriptedSource
from companion.errors import ConfigError
from companion.geodesy import GeoOrigin, LocalFrame
from companion.geometry import (
    BoxFence,
    CylinderFence,
    closest_clearance,
    ned_from_geodetic,
    zone_containing,
)
from companion.scenario import Linear, ScriptedObstacle, Static
from companion.types import Obstacles, vec3

ROOT = Path(__file__).resolve().parents[2]


def problems(data: dict[str, object]) -> dict[str, str]:
    with pytest.raises(ConfigError) as info:
        mission_from_dict(data, "m.yaml", ROOT / "configs")
    return dict(info.value.problems)


def test_example_missions_load() -> None:
    m = load_mission(ROOT / "configs" / "missions" / "sec41_px4.yaml")
    assert m.scenario is not None and m.config.autopilot == "px4"
    assert len(m.goals) == 1 and m.goals[0].pos_ned_m == (0.0, 0.0, -5.0)
    m2 = load_mission(ROOT / "configs" / "missions" / "waypoints_ardupilot.yaml")
    assert [g.geodetic for g in m2.goals] == [False, False, True]
    assert m2.tolerances_m() == (0.5, 0.5, 0.3)


def test_defaults_are_the_documented_ones() -> None:
    m = mission_from_dict({"scenario": "paper_exp1.yaml"}, "m.yaml", ROOT / "configs")
    c = m.config
    assert c.engagement == "wait" and c.end_action == "hold"
    assert c.control.rate_hz == 50.0 and c.failsafe.pose_timeout_s == 0.3
    assert c.failsafe.on_stop == "hold" and c.failsafe.actions.geofence == "rtl"
    assert m.goals[0].tolerance_m == 0.15  # from the scenario's goal
    assert c.vehicle.min_height_m == 1.0 and c.failsafe.min_height_margin_m == 0.5
    assert c.failsafe.max_setpoint_loss_s == 1.0 and c.failsafe.actions.min_height == "hold"
    assert c.failsafe.modes.ardupilot.hold == "BRAKE" and c.failsafe.modes.px4.hold == "AUTO.LOITER"
    assert c.control.setpoint == "position_velocity" and c.control.setpoint_lookahead_s == 0.0


def test_errors_name_every_bad_field() -> None:
    bad = problems({
        "scenario": "paper_exp1.yaml",
        "connection": {"url": "udp:1.2.3.4"},
        "control": {"rate_hz": -5},
        "engagement": "sometimes",
        "failsafe": {"actions": {"geofence": "explode"}},
        "geofence": {"type": "box", "min_ned_m": [0, 0, 0], "max_ned_m": [1, -1, 1]},
        "surprise": 1,
    })  # fmt: skip
    assert set(bad) >= {
        "connection.url", "control.rate_hz", "engagement", "failsafe.actions.geofence",
        "geofence.box", "surprise",  # the fence kind is named in the path
    }  # fmt: skip
    assert "expected udpin" in bad["connection.url"]


def test_link_settings_are_validated_with_their_paths() -> None:
    bad = problems({
        "scenario": "paper_exp1.yaml",
        "connection": {
            "vehicle_system_id": 0,
            "signing": {"key_file": "k", "link_id": 300, "passphrase": "x"},
        },
    })  # fmt: skip
    assert set(bad) >= {
        "connection.vehicle_system_id", "connection.signing.link_id",
        "connection.signing.passphrase",
    }  # fmt: skip
    ok = mission_from_dict({"scenario": "paper_exp1.yaml"}, "m.yaml", ROOT / "configs")
    assert ok.config.connection.signing is None and ok.config.connection.reconnect_max_s == 5.0
    backoff = {"reconnect_initial_s": 2.0, "reconnect_max_s": 1.0}
    order = problems({"scenario": "paper_exp1.yaml", "connection": backoff})
    assert any("reconnect_max_s" in why for why in order.values())


def test_a_goal_is_either_ned_or_geodetic() -> None:
    bad = problems({"goals": [{"pos_ned_m": [1, 2, 3], "lat_deg": 47.0}]})
    assert "not both" in bad["goals[0]"]
    bad = problems({"goals": [{"lat_deg": 47.0, "lon_deg": 8.0}]})
    assert "all of lat_deg" in bad["goals[0]"]


def test_a_mission_needs_goals_or_a_scenario() -> None:
    assert "goals" in problems({})
    assert "no such file" in problems({"scenario": "missing.yaml"})["scenario"]


@pytest.mark.parametrize(("frame", "m_per_deg"), [("ardupilot", 111_318.8), ("px4", 111_194.9)])
def test_geodetic_goal_converts_with_the_origin_in_the_autopilots_frame(
    frame: LocalFrame, m_per_deg: float
) -> None:
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    at_origin = ned_from_geodetic(47.397742, 8.545594, 488.0, origin, frame)
    np.testing.assert_allclose(at_origin, [0, 0, 0], atol=1e-9)
    north = ned_from_geodetic(47.397742 + 1e-4, 8.545594, 490.0, origin, frame)
    np.testing.assert_allclose(north, [m_per_deg * 1e-4, 0.0, -2.0], atol=1e-3)
    east = ned_from_geodetic(47.397742, 8.545594 + 1e-4, 488.0, origin, frame)
    expected = m_per_deg * 1e-4 * math.cos(math.radians(47.397742))
    assert east[1] == pytest.approx(expected, abs=1e-3)


def test_fences_contain_their_inside_only() -> None:
    box = BoxFence((-1, -1, -5), (1, 1, 0))
    assert box.contains(vec3(0, 0, -2)) and not box.contains(vec3(0, 2, -2))
    cyl = CylinderFence((0.0, 0.0), 10.0, 0.0, 20.0)
    assert cyl.contains(vec3(6, 6, -5)) and not cyl.contains(vec3(8, 8, -5))
    assert not cyl.contains(vec3(0, 0, -25))


def test_zone_and_clearance() -> None:
    obs = Obstacles(np.array([[0.0, 0, 0], [5, 0, 0]]), np.zeros((2, 3)), np.array([1.0, 2.0]),
                    ("a", "b"))  # fmt: skip
    assert zone_containing(vec3(4.0, 0, 0), obs) == "b"
    assert zone_containing(vec3(2.5, 0, 0), obs) is None
    assert closest_clearance(vec3(2.5, 0, 0), obs) == ("b", pytest.approx(0.5))
    assert zone_containing(vec3(0, 0, 0), Obstacles.empty()) is None


def test_scripted_source_follows_its_clock_and_waits_for_it() -> None:
    scripted = [ScriptedObstacle("m", 0.5, Linear((0, 0, 0), (1, 0, 0))),
                ScriptedObstacle("s", 1.0, Static((3, 3, 3)))]  # fmt: skip
    clock: list[float | None] = [None]
    src = ScriptedSource(scripted, lambda now: clock[0])
    snap = src.snapshot(0.0)
    assert not snap.fresh and snap.obstacles.count == 0
    clock[0] = 2.0
    snap = src.snapshot(123.0)
    assert snap.fresh and snap.scenario_t_s == 2.0
    np.testing.assert_allclose(snap.obstacles.pos_ned_m[0], [2, 0, 0])
    assert snap.obstacles.ids == ("m", "s")


def test_the_law_comes_from_the_mission_else_the_scenario() -> None:
    base = ROOT / "configs"
    m = mission_from_dict({"scenario": "paper_exp1.yaml"}, "m.yaml", base)
    assert m.scenario is not None and m.controller == m.scenario.controller
    m = mission_from_dict(
        {"scenario": "paper_exp1.yaml", "controller": {"law": "holonomic"}}, "m.yaml", base
    )
    assert m.controller.law == "holonomic"
    assert "controller.law" in problems({"scenario": "paper_exp1.yaml", "controller": {"law": "x"}})


def test_the_daemon_flies_plain_python_unless_the_mission_asks_for_compiled() -> None:
    base = ROOT / "configs"
    m = mission_from_dict({"scenario": "paper_exp1.yaml"}, "m.yaml", base)
    assert m.build_law(VehicleLimits()).backend == "python"  # type: ignore[attr-defined]
    pytest.importorskip("numba")
    m = mission_from_dict(
        {"scenario": "paper_exp1.yaml", "controller": {"backend": "auto"}}, "m.yaml", base
    )
    assert m.build_law(VehicleLimits()).backend == "compiled"  # type: ignore[attr-defined]


def test_a_daemon_built_with_the_defaults_never_imports_numba() -> None:
    # The point of the python default: numba costs ~90 MB resident. A fresh interpreter builds
    # the whole daemon (law, loop, state machine, vehicle link object) from a mission.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from companion.app import Daemon\n"
        "from companion.config.mission import mission_from_dict\n"
        f"base = Path({str(ROOT / 'configs')!r})\n"
        "m = mission_from_dict({'scenario': 'paper_sec41.yaml'}, 'm.yaml', base)\n"
        "d = Daemon(m)\n"
        "assert d.law.backend == 'python', d.law.backend\n"
        "assert 'numba' not in sys.modules, 'numba was imported'\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr


def test_the_keep_in_limits_are_the_minimum_height_and_the_geofence() -> None:
    base = ROOT / "configs"
    m = mission_from_dict({"goals": [{"pos_ned_m": [5, 0, -3]}]}, "m.yaml", base)
    assert m.config.vehicle.min_height_m == 1.0  # the documented default
    assert m.keep_in().groups == ("floor",)
    assert m.keep_in().margins_m([0.0, 0.0, -3.0]) == pytest.approx({"floor": 2.0})
    box = {"type": "box", "min_ned_m": [-10, -10, -20], "max_ned_m": [10, 10, 1]}
    m = mission_from_dict(
        {"goals": [{"pos_ned_m": [5, 0, -3]}], "vehicle": {"min_height_m": 2.0}, "geofence": box},
        "m.yaml",
        base,
    )
    assert m.keep_in().margins_m([9.0, 0.0, -3.0]) == pytest.approx({"floor": 1.0, "fence": 1.0})
    cyl = {"type": "cylinder", "radius_m": 8, "max_height_m": 20}
    m = mission_from_dict({"goals": [{"pos_ned_m": [5, 0, -3]}], "geofence": cyl}, "m.yaml", base)
    assert m.keep_in().cylinder is not None
    assert m.keep_in().margins_m([6.0, 0.0, -3.0])["fence"] == pytest.approx(2.0)
    # The daemon's default law flies inside them.
    law = m.build_law(m.config.limits.build() if m.config.limits else VehicleLimits())
    assert law.keep_in == m.keep_in()  # type: ignore[attr-defined]


def test_goals_where_the_default_law_cannot_fly_are_refused_naming_them() -> None:
    bad = problems({"goals": [{"pos_ned_m": [5, 0, -3]}, {"pos_ned_m": [5, 0, -0.8]}]})
    assert "goals[1].pos_ned_m" in bad and "vehicle.min_height_m" in bad["goals[1].pos_ned_m"]
    assert "goals[0].pos_ned_m" not in bad
    # Within its tolerance of the law's floor (1 m + 0.3 m margin) is reachable.
    ok = {"goals": [{"pos_ned_m": [5, 0, -1.2], "tolerance_m": 0.2}]}
    mission_from_dict(ok, "m.yaml", ROOT / "configs")
    fenced = {
        "goals": [{"pos_ned_m": [9.9, 0, -3]}],
        "geofence": {"type": "box", "min_ned_m": [-10, -10, -20], "max_ned_m": [10, 10, 1]},
    }
    assert "the geofence" in problems(fenced)["goals[0].pos_ned_m"]
    # The paper's experiments (1 m up) bring their own floor; a mission that sets 1 m refuses.
    exp1 = mission_from_dict({"scenario": "paper_exp1.yaml"}, "m.yaml", ROOT / "configs")
    assert exp1.min_height_m == 0.5 and exp1.config.vehicle.min_height_m == 1.0
    high = {"scenario": "paper_exp1.yaml", "vehicle": {"min_height_m": 1.0}}
    assert "vehicle.min_height_m 1 " in problems(high)["scenario goal"]
    # Only the default law enforces the limits, so only its goals are checked.
    held = {"goals": [{"pos_ned_m": [5, 0, -0.5]}], "controller": {"law": "holonomic"}}
    mission_from_dict(held, "m.yaml", ROOT / "configs")
    assert "vehicle.min_height_m" in problems({"scenario": "paper_exp1.yaml",
                                               "vehicle": {"min_height_m": -1}})  # fmt: skip


def test_the_minimum_height_is_the_mission_s_else_the_scenario_s_else_one_metre() -> None:
    base = ROOT / "configs"
    assert mission_from_dict({"scenario": "paper_sec41.yaml"}, "m.yaml", base).min_height_m == 1.0
    assert mission_from_dict({"scenario": "paper_exp1.yaml"}, "m.yaml", base).min_height_m == 0.5
    own = {"scenario": "paper_exp1.yaml", "vehicle": {"min_height_m": 0.2}}
    m = mission_from_dict(own, "m.yaml", base)
    assert m.min_height_m == 0.2 and m.keep_in().margins_m([0, 0, -1])["floor"] == 0.8
    law = m.build_law(VehicleLimits())
    assert law.keep_in == m.keep_in()  # type: ignore[attr-defined]


def test_goals_resolve_once_the_origin_and_the_autopilot_are_known() -> None:
    from companion.config.mission import GoalEntry
    from companion.daemon.goals import resolve_goals

    entries = [
        GoalEntry(pos_ned_m=(1.0, 2.0, -3.0), yaw_deg=90.0),
        GoalEntry(lat_deg=47.397742 + 1e-4, lon_deg=8.545594, alt_amsl_m=490.0),
    ]
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    assert resolve_goals(entries, None, "px4") is None
    assert resolve_goals(entries, origin, None) is None
    local, geo = resolve_goals(entries, origin, "ardupilot") or []
    np.testing.assert_array_equal(local.pos_ned_m, [1.0, 2.0, -3.0])
    assert local.yaw_rad == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(
        geo.pos_ned_m, ned_from_geodetic(47.397742 + 1e-4, 8.545594, 490.0, origin, "ardupilot")
    )
    assert resolve_goals(entries[:1], None, None) is not None  # local goals need neither
