"""The mock PX4 personality's velocity-estimate error (PX4 SIH's EKF2), sans I/O."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sitl_mock.config import MockConfig
from sitl_mock.dynamics import PERSONALITY_DYNAMICS, PX4_SIH_VEL_ERROR_M_S, Demand
from sitl_mock.vehicle import MockVehicle


def errors(
    autopilot: str, seconds: float = 120.0, sih: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(what the vehicle flies for a hover demand, what it reports beyond the truth)."""
    h, v = PX4_SIH_VEL_ERROR_M_S if sih else (0.0, 0.0)
    dyn = replace(PERSONALITY_DYNAMICS[autopilot], vel_error_std_m_s=h, vel_error_z_std_m_s=v)
    cfg = MockConfig(
        autopilot=autopilot, udp_listen=("127.0.0.1", 0), udp_targets=(),
        start_pos_ned_m=(0.0, 0.0, -5.0), seed=4, dynamics=dyn,
    )  # fmt: skip
    vehicle = MockVehicle(cfg)  # not started: no sockets; airborne at 5 m
    hover = Demand(np.zeros(3), 0.0, True)
    flown, reported = [], []
    for _ in range(int(seconds * cfg.physics_rate_hz)):
        flown.append(vehicle._estimated(hover).vel_ned_m_s.copy())
        reported.append(vehicle._reported_vel() - vehicle.truth().vel_ned_m_s)
    return np.array(flown), np.array(reported)


def test_a_px4_sih_estimate_error_flies_off_a_hover_demand() -> None:
    flown, reported = errors("px4")
    std = flown.std(axis=0)
    assert std[:2] == pytest.approx([0.2, 0.2], rel=0.4)
    assert std[2] == pytest.approx(0.15, rel=0.4)
    # Correlated over seconds, not white: a hold's P loop cannot average it away.
    x = flown[:, 1] - flown[:, 1].mean()
    lag = 100  # 1 s at the physics rate
    assert float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x)) > 0.5
    # The estimate is the truth plus the error: what the loop flew, seen through the lag.
    assert float(np.abs(reported).max()) > 0.2


def test_by_default_the_personalities_have_no_estimate_error() -> None:
    for autopilot in ("px4", "ardupilot"):
        assert PERSONALITY_DYNAMICS[autopilot].vel_error_std_m_s == 0.0
    flown, reported = errors("px4", 10.0, sih=False)
    np.testing.assert_array_equal(flown, 0.0)
    np.testing.assert_array_equal(reported, 0.0)
