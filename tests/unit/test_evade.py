"""The evasion backup: its predictions, its gate, its choice, and the flights it saves."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion import campaign
from companion.control import evade, kernel
from companion.control.base import VehicleLimits
from companion.control.keepin import KeepIn
from companion.control.safety import DefaultLaw, SafetyFilter, SafetyParams
from companion.scenario import Circle
from companion.sim import lag_step
from companion.types import Goal, Obstacles, VehicleState

LIMITS = VehicleLimits()  # 3 m/s, 3 m/s^2, tau 0.4 s


def _model(directions: int = 100, margin_m: float = 0.1) -> evade.EvadeModel:
    return evade.EvadeModel(
        tau_s=LIMITS.tau_s,
        max_accel_m_s2=LIMITS.max_accel_m_s2,
        max_speed_m_s=LIMITS.max_speed_m_s,
        horizon_s=2.0,
        commit_s=0.1,
        step_s=0.04,
        margin_m=margin_m,
        directions=evade.sphere_directions(directions),
    )


@pytest.mark.parametrize(("tau_s", "amax"), [(0.4, 3.0), (1.5, 2.0), (0.2, math.inf)])
def test_lag_positions_is_the_simulators_plant_in_closed_form(tau_s: float, amax: float) -> None:
    rng = np.random.default_rng(7)
    times = np.arange(1, 101) * 0.02
    for _ in range(5):
        p0, v0 = rng.normal(size=3), rng.normal(size=3) * 2.0
        u = rng.normal(size=(1, 3)) * 3.0  # errors beyond a_max tau: the saturated phase too
        pos, vel = evade.lag_positions(p0, v0, u, times, tau_s=tau_s, max_accel_m_s2=amax,
                                       velocities=True)  # fmt: skip
        assert vel is not None
        p, v = p0.tolist(), v0.tolist()
        for k in range(times.size):
            p, v = lag_step(p, v, u[0].tolist(), 0.02, tau_s=tau_s, max_accel_m_s2=amax)
            np.testing.assert_allclose(pos[0, k], p, atol=1e-12)
            np.testing.assert_allclose(vel[0, k], v, atol=1e-12)
    # tau 0: the setpoint at once.
    pos, vel = evade.lag_positions(p0, v0, u, times, tau_s=0.0, max_accel_m_s2=0.0, velocities=True)
    assert vel is not None
    np.testing.assert_allclose(pos[0, -1], p0 + u[0] * times[-1], atol=1e-12)
    np.testing.assert_allclose(vel[0, 0], u[0])


def test_turning_positions_follow_a_circle_and_a_straight_line() -> None:
    circle = Circle((1.0, 2.0, -1.0), 1.2, -2.9, 0.3)  # 2.9 m/s on 1.2 m: 2.4 rad/s
    o, v = (np.array(x) for x in circle.state_at(0.0))
    a = -(v @ v) / 1.2 * (o - np.array([1.0, 2.0, -1.0])) / 1.2  # centripetal, toward the centre
    times = np.linspace(0.0, 2.0, 51)
    pred = evade.turning_positions(o[None], v[None], a[None], times)
    truth = np.array([circle.state_at(t)[0] for t in times])
    np.testing.assert_allclose(pred[:, 0], truth, atol=1e-9)  # more than three quarters of a turn
    # A spurious part along the velocity (a lagging estimate) does not change the prediction.
    pred2 = evade.turning_positions(o[None], v[None], (a + 0.7 * v)[None], times)
    np.testing.assert_allclose(pred2, pred, atol=1e-12)
    # No acceleration: a straight line; none and no speed: still.
    line = evade.turning_positions(o[None], v[None], np.zeros((1, 3)), times)
    np.testing.assert_allclose(line[:, 0], o + times[:, None] * v, atol=1e-12)
    still = evade.turning_positions(o[None], np.zeros((1, 3)), a[None], times)
    np.testing.assert_allclose(still[:, 0], np.broadcast_to(o, (51, 3)))


def _gate(p, vel, op, ov, rad, gain=2.0):
    prm = [0.0] * kernel.N_PARAMS
    prm[kernel.P_EVADE], prm[kernel.P_EVADE_G] = 1.0, gain
    return kernel.evade_gate(p, vel, op, ov, rad, prm)


def test_the_gate_opens_only_clearly_outside_psi1() -> None:
    here, still = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    # A 1 m sphere 2 m off (1 m clearance, h = 3) closing at 3 m/s:
    # dh/dt + 2 h = 2 (2)(-3) + 6 < 0.
    assert _gate(here, still, [2.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [1.0])
    # The same sphere receding, or passing across: no.
    assert not _gate(here, still, [2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [1.0])
    assert not _gate(here, still, [2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [1.0])
    # Closing at 1 m/s: psi1 = dh/dt + g1 h = -4 + 3 < 0, on the filter's boundary or a
    # little beyond, which the filter itself restores; dh/dt + 2 h = 2 > 0: no.
    assert not _gate(here, still, [2.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0])
    assert _gate(here, still, [2.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0], gain=1.0)
    # Far: 2 (10)(-3) + 2 (99) > 0 (contact in 3 s, beyond 2 / g = 1 s): no.
    assert not _gate(here, still, [10.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [1.0])
    # Inside the zone: the law's own escape, not the gate.
    assert not _gate(here, still, [0.5, 0.0, 0.0], [-3.0, 0.0, 0.0], [1.0])
    # The vehicle's own speed counts: flying at 3 m/s into a static sphere 1 m ahead.
    assert _gate(here, [3.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0])


def test_no_override_when_the_command_or_an_escape_stays_clear() -> None:
    model = _model()
    z3 = np.zeros((1, 3))
    # A sphere receding: the command stands.
    kw = {"obst_vel": np.array([[2.0, 0.0, 0.0]]), "obst_accel": z3, "radius_m": np.ones(1),
          "planes": np.zeros((0, 4))}  # fmt: skip
    u, z = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    assert evade.evade(model, z, z, u, obst_pos=np.array([[3.0, 0, 0]]), **kw) is None
    # Head-on at 2 m/s from 2.5 m clearance: flying into it is refused, but braking away
    # after the commit time is still open, so a command that turns away stands.
    kw["obst_vel"] = np.array([[-2.0, 0.0, 0.0]])
    away = np.array([-3.0, 0.0, 0.0])
    assert evade.evade(model, z, z, away, obst_pos=np.array([[3.5, 0, 0]]), **kw) is None


def _fly_gatekeeper(model, op, ov, rad, planes, seconds=2.0):
    """Hover as long as the backup lets it stand, its escape where not."""
    command = np.zeros(3)
    p, v = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    z3 = np.zeros_like(op)
    gaps, first = [], None
    for k in range(round(seconds / 0.02)):
        t = k * 0.02
        o = op + ov * t
        u = evade.evade(model, np.array(p), np.array(v), command, obst_pos=o, obst_vel=ov,
                        obst_accel=z3, radius_m=rad, planes=planes)  # fmt: skip
        if u is not None and first is None:
            first = t
        cmd = command if u is None else u
        p, v = lag_step(p, v, cmd.tolist(), 0.02, tau_s=0.4, max_accel_m_s2=3.0)
        gaps.append(float(np.min(np.linalg.norm(np.array(p) - (o + ov * 0.02), axis=1) - rad)))
        if planes.shape[0]:
            gaps.append(float(np.min(planes[:, :3] @ np.array(p) + planes[:, 3])))
    return min(gaps), first, p


def test_a_sphere_closing_on_a_vehicle_at_rest_is_escaped_at_the_last_safe_moment() -> None:
    # A 0.5 m sphere at 2.5 m/s, 1.8 m clearance, straight at a vehicle hovering: hovering
    # on collides; with the backup the hover stands while an escape stays open after it, then
    # the escape is flown, and the sphere is missed.
    model = _model()
    op, ov, rad = np.array([[2.3, 0.0, 0.0]]), np.array([[-2.5, 0.0, 0.0]]), np.array([0.5])
    none = np.zeros((0, 4))
    times = np.arange(1, 101) * 0.02
    pos, _ = evade.lag_positions(np.zeros(3), np.zeros(3), np.zeros((1, 3)), times,
                                 tau_s=0.4, max_accel_m_s2=3.0)  # fmt: skip
    assert (np.linalg.norm(pos[0] - (op[0] + times[:, None] * ov[0]), axis=1) < 0.5).any()
    gap, first, _ = _fly_gatekeeper(model, op, ov, rad, none)
    assert gap > 0.0 and first is not None and 0.0 < first < 0.5
    # With a floor 0.2 m below the vehicle (NED: inside where -z + 0.2 >= 0), the escape
    # keeps above it.
    floor = np.array([[0.0, 0.0, -1.0, 0.2]])
    gap, first, _ = _fly_gatekeeper(model, op, ov, rad, floor)
    assert gap >= 0.0 and first is not None


def test_the_default_law_and_the_filter_behind_the_holonomic_law_evade_alike() -> None:
    from companion.control.holonomic import HolonomicBLF

    state = VehicleState(np.zeros(3), np.zeros(3), 0.0)
    goal = Goal(np.array([8.0, 0.0, 0.0]), 0.0)
    obs = Obstacles(np.array([[1.8, 0, 0]]), np.array([[-2.5, 0, 0]]), np.array([0.8]), ("a",))
    outs = []
    inner = HolonomicBLF(None, LIMITS, backend="python")
    laws = (DefaultLaw(None, None, LIMITS, backend="python"), SafetyFilter(inner, None, LIMITS))
    for law in laws:
        out, _ = law.step(law.initial_memory(state, goal), state, obs, goal, 0.02)
        outs.append(out)
        assert "evade" in out.diagnostics.limits_active
    np.testing.assert_array_equal(outs[0].command.vel_ned_m_s, outs[1].command.vel_ned_m_s)
    # Off: the filter's own command.
    off = DefaultLaw(None, SafetyParams(evade=False), LIMITS, backend="python")
    out, _ = off.step(off.initial_memory(state, goal), state, obs, goal, 0.02)
    assert "evade" not in out.diagnostics.limits_active


@pytest.mark.parametrize(("seed", "index"), [(3, 389), (4, 6), (4, 115)])
def test_fast_spheres_near_a_vehicle_at_rest_are_evaded(seed: int, index: int) -> None:
    # Stress scenarios where a sphere circling at 2.2-2.8 m/s starts 0.7-1.2 m from the
    # vehicle at rest (lagged plant): without the backup the filter only asks psi1 to recover
    # and the sphere is reached within the first second (escapes exist: the oracle finds
    # them); with it, no contact. Positions and clearances are the simulator's ground truth.
    sc = campaign.generate_stress_scenario(seed, index)
    without = campaign.run_one(sc, "default_no_evade", "lagged", classify=True)
    assert without.summary.collisions == 1 and without.avoidable
    res = campaign.run_one(sc, "default", "lagged").summary
    assert res.collisions == 0 and res.min_clearance_m > 0.05 and res.reached


@pytest.mark.parametrize(
    ("seed", "index", "plant"), [(6, 85, "lagged"), (8, 443, "lagged"), (7, 150, "kinematic")]
)
def test_what_the_first_backup_still_hit_is_missed(seed: int, index: int, plant: str) -> None:
    # Stress scenarios the first version of the backup still collided in (7-71 mm): a sphere
    # circling at 2.6-2.8 m/s starting 0.5-0.7 m from the vehicle at rest while the
    # acceleration estimate rose from zero through its filter (6/85, 8/443; now the first
    # difference starts it), and the filter and the backup alternating tick by tick on the
    # kinematic plant (7/150; now the backup keeps flying while its gate is open). The
    # default without the backup collides in the first two as well.
    sc = campaign.generate_stress_scenario(seed, index)
    res = campaign.run_one(sc, "default", plant).summary
    assert res.collisions == 0 and res.min_clearance_m > 0.0 and res.reached
    if plant == "lagged":
        assert campaign.run_one(sc, "default_no_evade", plant).summary.collisions == 1


def test_keep_in_is_kept_by_the_escape_too(tmp_path: Path) -> None:
    # A sphere dropping onto a vehicle 1.1 m above a 1 m minimum height: the escape may not
    # dive through the floor (the filter's margin may be used, the limit not).
    keep_in = KeepIn.floor(1.0)
    law = DefaultLaw(None, None, LIMITS, keep_in=keep_in, backend="python")
    state = VehicleState(np.array([0.0, 0.0, -1.1]), np.zeros(3), 0.0)
    goal = Goal(np.array([8.0, 0.0, -1.1]), 0.0)
    obs = Obstacles(np.array([[0, 0, -2.9]]), np.array([[0, 0, 2.5]]), np.array([0.8]), ("a",))
    out, _ = law.step(law.initial_memory(state, goal), state, obs, goal, 0.02)
    assert "evade" in out.diagnostics.limits_active
    u = out.command.vel_ned_m_s
    times = np.arange(1, 101) * 0.02
    pos, _ = evade.lag_positions(state.pos_ned_m, np.zeros(3), u[None], times,
                                 tau_s=0.4, max_accel_m_s2=3.0)  # fmt: skip
    assert keep_in.margin_m(pos[0, -1]) >= 0.0 and (pos[0, :, 2] <= -1.0 + 1e-9).all()


@pytest.mark.parametrize(
    ("field", "value"),
    [("evade_directions", 0), ("evade_directions", 1001), ("evade_horizon_s", 0.0),
     ("evade_step_s", -1.0), ("evade_gain_per_s", math.nan), ("evade_margin_m", -0.1)],
)  # fmt: skip
def test_bad_evasion_parameters_are_refused_by_name(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SafetyParams(**{field: value})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="evade_step_s"):
        SafetyParams(evade_step_s=3.0, evade_horizon_s=2.0)
