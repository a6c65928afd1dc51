"""The daemon's final limits on every command."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.control.base import VehicleLimits
from companion.daemon.limits import command_for, limit_command
from companion.daemon.machine import Setpoint
from companion.types import ControlOutput, Diagnostics, VelocityCommand, vec3

LIMITS = VehicleLimits(max_speed_m_s=2.0, max_yaw_rate_rad_s=1.0)


def test_a_command_within_limits_passes_untouched() -> None:
    cmd = VelocityCommand(vec3(1.0, 0.5, 0.0), 0.5)
    out, active = limit_command(cmd, LIMITS)
    assert out is cmd and not active


def test_speed_is_clipped_along_its_direction_and_yaw_rate_by_sign() -> None:
    out, active = limit_command(VelocityCommand(vec3(3.0, 4.0, 0.0), -5.0), LIMITS)
    np.testing.assert_allclose(out.vel_ned_m_s, [1.2, 1.6, 0.0])
    assert out.yaw_rate_rad_s == -1.0
    assert active == {"daemon_speed", "daemon_yaw_rate"}


@given(
    st.tuples(*(st.floats(-100, 100) for _ in range(3))),
    st.floats(-50, 50),
)
def test_limited_commands_never_exceed_the_limits(v: tuple[float, float, float], r: float) -> None:
    out, _ = limit_command(VelocityCommand(vec3(*v), r), LIMITS)
    assert np.linalg.norm(out.vel_ned_m_s) <= 2.0 + 1e-9
    assert abs(out.yaw_rate_rad_s) <= 1.0
    if np.linalg.norm(v) > 1e-6 and np.linalg.norm(out.vel_ned_m_s) > 1e-9:
        cos = np.dot(out.vel_ned_m_s, v) / (np.linalg.norm(out.vel_ned_m_s) * np.linalg.norm(v))
        assert cos == pytest.approx(1.0)


def output_of(cmd: VelocityCommand) -> ControlOutput:
    return ControlOutput(cmd, Diagnostics(v1=0.0, h=np.zeros(0)))


def test_a_control_tick_sends_the_laws_command_limited() -> None:
    out = output_of(VelocityCommand(vec3(3.0, 4.0, 0.0), 0.2))
    cmd, clipped = command_for(Setpoint.CONTROL, out, LIMITS, climb_speed_m_s=1.0)
    assert cmd is not None
    np.testing.assert_allclose(cmd.vel_ned_m_s, [1.2, 1.6, 0.0])
    assert clipped == {"daemon_speed"}


def test_a_control_tick_without_an_output_and_a_neutral_tick_hover() -> None:
    for setpoint in (Setpoint.CONTROL, Setpoint.NEUTRAL):
        cmd, clipped = command_for(setpoint, None, LIMITS, climb_speed_m_s=1.0)
        assert cmd is not None and not clipped
        np.testing.assert_array_equal(cmd.vel_ned_m_s, [0.0, 0.0, 0.0])
        assert cmd.yaw_rate_rad_s == 0.0


def test_a_neutral_tick_ignores_the_laws_output() -> None:
    out = output_of(VelocityCommand(vec3(1.0, 0.0, 0.0), 0.0))
    cmd, _ = command_for(Setpoint.NEUTRAL, out, LIMITS, climb_speed_m_s=1.0)
    assert cmd is not None and not cmd.vel_ned_m_s.any()


def test_a_climb_tick_climbs_straight_up_and_none_sends_nothing() -> None:
    cmd, _ = command_for(Setpoint.CLIMB, None, LIMITS, climb_speed_m_s=0.7)
    assert cmd is not None
    np.testing.assert_array_equal(cmd.vel_ned_m_s, [0.0, 0.0, -0.7])
    assert command_for(Setpoint.NONE, None, LIMITS, climb_speed_m_s=0.7) == (None, frozenset())
