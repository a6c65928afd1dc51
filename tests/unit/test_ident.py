"""The response identifier on synthetic flights with known parameters and seeded noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.ident import (
    IdentParams,
    ResponseIdentifier,
    ResponseModel,
    identify_series,
)
from companion.types import Obstacles, VehicleState

DT = 0.02  # the daemon's 50 Hz tick


@dataclass
class Plant:
    """First-order velocity response per axis group, a command delay, an acceleration limit.

    Integrated in 2 ms steps (Euler is exact enough at tau >= 0.1 s); the command sent at a
    tick acts ``delay_s`` later.
    """

    tau_h_s: float
    tau_v_s: float
    delay_s: float
    accel_m_s2: float = math.inf

    def fly(
        self,
        commands: list[np.ndarray],
        noise_m_s: float,
        seed: int,
    ) -> tuple[list[float], list[np.ndarray], list[np.ndarray]]:
        """Fly one command per tick; return (t, command, measured velocity) per tick."""
        rng = np.random.default_rng(seed)
        noise = rng.normal(0.0, noise_m_s, (len(commands), 3)).tolist()
        sub = 10
        h = DT / sub
        lag = round(self.delay_s / h)
        applied: list[list[float]] = [[0.0, 0.0, 0.0]] * lag
        vx = vy = vz = 0.0
        kh, kv, amax = h / self.tau_h_s, h / self.tau_v_s, self.accel_m_s2
        ts, us, vs = [], [], []
        for k, u in enumerate(commands):
            ts.append(k * DT)
            us.append(u)
            vs.append(np.array([vx, vy, vz]) + noise[k])
            ul = u.tolist()
            for _ in range(sub):
                applied.append(ul)
                ux, uy, uz = applied.pop(0)
                ax, ay, az = (ux - vx) * kh, (uy - vy) * kh, (uz - vz) * kv
                n = math.hypot(ax, ay)
                if n > amax * h:
                    ax, ay = ax * amax * h / n, ay * amax * h / n
                az = max(-amax * h, min(amax * h, az))
                vx, vy, vz = vx + ax, vy + ay, vz + az
        return ts, us, vs


def steps(seed: int, duration_s: float, *, hold_s: tuple[float, float] = (1.0, 3.0),
          h_max: float = 3.0, v_max: float = 1.0) -> list[np.ndarray]:  # fmt: skip
    """Random velocity steps (a mission's legs and the filter's corrections alike)."""
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    u = np.zeros(3)
    change = 0.0
    for k in range(round(duration_s / DT)):
        if k * DT >= change:
            u = np.array([rng.uniform(-h_max, h_max), rng.uniform(-h_max, h_max),
                          rng.uniform(-v_max, v_max)])  # fmt: skip
            change = k * DT + rng.uniform(*hold_s)
        out.append(u)
    return out


def fit(plant: Plant, commands: list[np.ndarray], noise: float = 0.02, seed: int = 0):  # type: ignore[no-untyped-def]
    ident = ResponseIdentifier()
    for t, u, v in zip(*plant.fly(commands, noise, seed), strict=True):
        ident.update(t, u, v, True)
    return ident, ident.estimate()


@pytest.mark.parametrize(
    ("tau_h", "tau_v", "delay"),
    [(0.4, 0.4, 0.0), (1.1, 0.21, 0.05), (1.5, 0.34, 0.15), (0.5, 0.34, 0.18)],
)
def test_known_time_constants_and_delay_are_recovered_from_a_noisy_flight(
    tau_h: float, tau_v: float, delay: float
) -> None:
    _, est = fit(Plant(tau_h, tau_v, delay), steps(1, 60.0))
    for group, tau in ((est.horizontal, tau_h), (est.vertical, tau_v)):
        assert group.confident
        assert group.tau_s == pytest.approx(tau, rel=0.08)
        assert abs(group.delay_s - delay) <= 0.03
    assert est.delay_s == pytest.approx(delay, abs=0.03)


def test_an_acceleration_limited_response_is_not_read_as_a_slow_time_constant() -> None:
    # 6 m/s steps at tau 0.4 s ask for 15 m/s^2; the plant gives 2: most of each step is a ramp.
    _, est = fit(Plant(0.4, 0.4, 0.0, accel_m_s2=2.0), steps(2, 90.0, hold_s=(2.0, 4.0)))
    h = est.horizontal
    assert h.confident
    assert h.tau_s == pytest.approx(0.4, rel=0.15)
    assert h.accel_limit_m_s2 == pytest.approx(2.0, rel=0.15)


def test_hover_carries_no_information_and_gives_no_confidence() -> None:
    ident, est = fit(Plant(1.0, 0.3, 0.1), [np.zeros(3)] * 3000, noise=0.02)
    assert not est.horizontal.confident and not est.vertical.confident
    assert math.isnan(est.horizontal.tau_s)
    assert ident.blocks_used == 0
    assert est.delay_s == 0.0


def test_minutes_of_hover_keep_what_the_flight_taught() -> None:
    plant = Plant(1.0, 0.3, 0.1)
    commands = steps(3, 40.0) + [np.zeros(3)] * 9000  # then 3 minutes of hover
    _, est = fit(plant, commands)
    assert est.horizontal.confident
    assert est.horizontal.tau_s == pytest.approx(1.0, rel=0.1)


def test_ticks_the_autopilot_did_not_fly_are_left_out() -> None:
    # Half the flight the vehicle does something else (another mode): commands say 0 while it
    # flies at 2 m/s. Marked not followed, it must not bias the fit.
    plant = Plant(0.8, 0.3, 0.05)
    ts, us, vs = plant.fly(steps(4, 60.0), 0.02, 4)
    ident = ResponseIdentifier()
    for k, (t, u, v) in enumerate(zip(ts, us, vs, strict=True)):
        other = (k // 250) % 2 == 1
        ident.update(t, np.zeros(3) if other else u, v + (2.0 if other else 0.0), not other)
    est = ident.estimate()
    assert est.horizontal.confident
    assert est.horizontal.tau_s == pytest.approx(0.8, rel=0.1)


def test_memory_and_history_stay_bounded_over_a_long_flight() -> None:
    plant = Plant(0.6, 0.3, 0.1)
    ident = ResponseIdentifier()
    ts, us, vs = plant.fly(steps(5, 150.0), 0.02, 5)
    for t, u, v in zip(ts, us, vs, strict=True):
        ident.update(t, u, v, True)
    assert len(ident._t) < 64 + 0.6 / DT  # the delay window, not the flight
    assert ident.estimate().horizontal.tau_s == pytest.approx(0.6, rel=0.1)


def test_non_finite_input_is_dropped_without_poisoning_the_fit() -> None:
    plant = Plant(0.7, 0.3, 0.0)
    ts, us, vs = plant.fly(steps(6, 40.0), 0.02, 6)
    ident = ResponseIdentifier()
    for k, (t, u, v) in enumerate(zip(ts, us, vs, strict=True)):
        bad = k % 97 == 0
        ident.update(t, u, np.array([math.nan, 0.0, 0.0]) if bad else v, True)
    est = ident.estimate()
    assert est.horizontal.confident and math.isfinite(est.horizontal.tau_s)
    assert est.horizontal.tau_s == pytest.approx(0.7, rel=0.1)


def test_sharp_corrections_like_an_obstacle_filter_are_just_more_excitation() -> None:
    # The safety filter changes the command every few ticks near obstacles.
    _, est = fit(Plant(1.0, 0.25, 0.1), steps(7, 40.0, hold_s=(0.06, 0.4), h_max=2.0))
    assert est.horizontal.confident
    assert est.horizontal.tau_s == pytest.approx(1.0, rel=0.1)
    assert abs(est.horizontal.delay_s - 0.1) <= 0.03


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tau=st.floats(0.2, 2.0),
    delay=st.sampled_from([0.0, 0.04, 0.1, 0.16, 0.24]),
    seed=st.integers(0, 1000),
)
def test_any_first_order_plant_with_delay_is_fitted(tau: float, delay: float, seed: int) -> None:
    _, est = fit(Plant(tau, tau, delay), steps(seed, 60.0), seed=seed)
    assert est.horizontal.confident
    assert est.horizontal.tau_s == pytest.approx(tau, rel=0.12)
    assert abs(est.horizontal.delay_s - delay) <= 0.04


def test_batch_fit_of_a_recorded_flight_matches_the_plant() -> None:
    ts, us, vs = Plant(1.2, 0.21, 0.06).fly(steps(8, 60.0), 0.02, 8)
    est = identify_series(ts, us, vs, [True] * len(ts))
    assert est.horizontal.tau_s == pytest.approx(1.2, rel=0.08)
    assert est.vertical.tau_s == pytest.approx(0.21, rel=0.1)


def test_bad_params_are_refused_with_the_field_name() -> None:
    with pytest.raises(ValueError, match="block_s"):
        IdentParams(block_s=0.0)
    with pytest.raises(ValueError, match="tau_max_s"):
        IdentParams(tau_min_s=1.0, tau_max_s=0.5)


# -- the filter's model ------------------------------------------------------------------------


def model_after(plant: Plant, configured: float, seconds: float = 60.0) -> ResponseModel:
    model = ResponseModel(configured)
    for t, u, v in zip(*plant.fly(steps(9, seconds), 0.02, 9), strict=True):
        model.observe(t, u, v, True)
    model.refresh()
    return model


def test_the_filter_keeps_the_configured_tau_until_the_estimate_is_confident() -> None:
    model = ResponseModel(0.4)
    assert model.refresh().tau_s == 0.4
    assert model.model.delay_s == 0.0 and math.isnan(model.model.tau_h_s)


def test_a_slower_vehicle_slows_the_filter_and_warns_once_with_both_values() -> None:
    model = model_after(Plant(1.2, 0.3, 0.1), configured=0.4)
    assert model.model.tau_s == pytest.approx(1.2, rel=0.1)
    assert model.model.delay_s == pytest.approx(0.1, abs=0.03)
    assert model.warning is not None
    assert "1.2" in model.warning and "0.40" in model.warning
    first = model.warning
    model.refresh()
    assert model.warning is first


def test_a_faster_vehicle_never_makes_the_filter_faster_than_configured() -> None:
    model = model_after(Plant(0.25, 0.2, 0.0), configured=0.5)
    assert model.model.tau_h_s == pytest.approx(0.25, rel=0.15)
    assert model.model.tau_s == 0.5
    assert model.warning is None


def test_prediction_over_the_delay_replays_the_commands_already_sent() -> None:
    model = ResponseModel(0.5)
    model.model = model.model.__class__(tau_s=0.5, delay_s=0.2, tau_h_s=0.5, tau_v_s=0.5)
    for k in range(20):  # 2 m/s north sent for the last 0.4 s
        model.observe(k * DT, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    now = 19 * DT
    state = VehicleState(np.zeros(3), np.zeros(3), 0.0)
    obstacles = Obstacles(np.array([[5.0, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]),
                          np.array([1.0]), ("a",))  # fmt: skip
    ahead, moved = model.predict(state, obstacles, now)
    # From rest toward 2 m/s over 0.2 s at tau 0.5: v = 2 (1 - e^-0.4).
    assert ahead.vel_ned_m_s[0] == pytest.approx(2.0 * (1.0 - math.exp(-0.4)), rel=1e-6)
    expected_pos = 2.0 * 0.2 - 2.0 * 0.5 * (1.0 - math.exp(-0.4))
    assert ahead.pos_ned_m[0] == pytest.approx(expected_pos, rel=1e-6)
    np.testing.assert_allclose(moved.pos_ned_m, [[4.8, 0.0, 0.0]])


def test_prediction_without_a_delay_is_the_identity() -> None:
    model = ResponseModel(0.4)
    state = VehicleState(np.ones(3), np.ones(3), 0.3)
    obstacles = Obstacles.empty()
    assert model.predict(state, obstacles, 1.0) == (state, obstacles)


def test_a_disabled_model_stays_configured() -> None:
    model = ResponseModel(0.4, enabled=False)
    plant = Plant(1.2, 0.3, 0.1)
    for t, u, v in zip(*plant.fly(steps(9, 30.0), 0.02, 9), strict=True):
        model.observe(t, u, v, True)
    assert model.refresh().tau_s == 0.4
    assert model.identifier.blocks_used == 0


def test_a_known_model_predicts_over_its_delay_without_identifying() -> None:
    model = ResponseModel.known(1.0, 0.1)
    for k in range(20):
        model.observe(k * DT, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0), True)
    ahead, _ = model.predict(
        VehicleState(np.zeros(3), np.array([1.0, 0, 0]), 0.0), Obstacles.empty(), 19 * DT
    )
    assert ahead.pos_ned_m[0] == pytest.approx(0.1)
    assert model.refresh().tau_s == 1.0 and model.identifier.blocks_used == 0
