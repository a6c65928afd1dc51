"""The pilot's transmitter and how each autopilot reads its sticks (pure, sim time).

The mock has a transmitter, as ArduCopter SITL does: by default it lies idle with the sticks
centred and the throttle at its bottom (1000 us), the state in which a LOITER with nobody at the
sticks descends at the full pilot descent rate (measured on ArduCopter SITL: into the ground at
2.45 m/s). A ground station can override channels with RC_CHANNELS_OVERRIDE; an override
expires when it is not refreshed (ArduPilot ``RC_OVERRIDE_TIME``, PX4 ``COM_RC_LOSS_T``).

Channel order AETR (1 roll, 2 pitch, 3 throttle, 4 yaw), calibrated 1000-2000 us with trim
1500 us, as ArduCopter SITL's ``copter.parm`` sets them. Pitch below 1500 us is nose down
(forward), roll above 1500 us is right.

Stick to motion, from the autopilots' source:

* ArduCopter (``Copter::get_pilot_desired_climb_rate``, ``RC_Channel::pwm_to_range_dz``): the
  throttle's control value is ``(pwm - (min + dz)) * 1000 / (max - min - dz)`` with the default
  throttle dead zone of 30 us; mid-stick is the control value of (min + max) / 2 (484); ``THR_DZ``
  (100) around mid-stick is zero climb; below it the climb rate falls linearly to
  ``-PILOT_SPEED_DN`` (0: ``PILOT_SPEED_UP``, 250 cm/s) at the bottom, above it rises to
  ``PILOT_SPEED_UP``. Without RC input the climb rate is 0.
* PX4 (``FlightTaskManualAltitude::_scaleSticks``, ``Sticks``, ``math::expo_deadzone``): the
  throttle maps to [-1, 1]; with ``MAN_DEADZONE`` (0.1) and an expo of 0.6 it scales
  ``MPC_Z_VEL_MAX_DN`` (1.5 m/s) downward and ``MPC_Z_VEL_MAX_UP`` (3 m/s) upward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

CHANNELS = 16
PWM_MIN = 1000
PWM_MAX = 2000
PWM_TRIM = 1500
ROLL, PITCH, THROTTLE, YAW = 0, 1, 2, 3
_ARDU_THROTTLE_DZ_US = 30  # Copter::default_dead_zones: throttle 30 us at the bottom
_ARDU_ANGLE_DZ_US = 20  # roll, pitch, yaw: 20 us around trim
UINT16_MAX = 65535


def idle_channels() -> tuple[int, ...]:
    """An idle transmitter: sticks centred, throttle at its bottom, switches low."""
    values = [PWM_TRIM] * CHANNELS
    values[THROTTLE] = PWM_MIN
    return tuple(values)


def centred_channels() -> tuple[int, ...]:
    """A pilot holding every stick centred, the throttle too (climb rate zero)."""
    return (PWM_TRIM,) * CHANNELS


@dataclass(slots=True)
class Transmitter:
    """The pilot's RC link: the physical transmitter plus ground-station overrides.

    Attributes:
        physical: The transmitter's channels (us), or None if the vehicle has no RC receiver.
    """

    physical: tuple[int, ...] | None = field(default_factory=idle_channels)
    _override: list[int | None] = field(default_factory=lambda: [None] * CHANNELS)
    _override_s: float = -math.inf

    def set_physical(self, channels: tuple[int, ...] | None) -> None:
        """The pilot moves the sticks (None: the receiver has no transmitter)."""
        if channels is not None and len(channels) != CHANNELS:
            raise ValueError(f"a transmitter has {CHANNELS} channels")
        self.physical = channels

    def override(self, values: tuple[int, ...], now_s: float) -> None:
        """Apply an RC_CHANNELS_OVERRIDE (MAVLink rules for channels 1-8 and 9-16).

        Channels 1-8: UINT16_MAX ignores the field, 0 releases it to the radio. Channels 9-16:
        0 and UINT16_MAX ignore it, UINT16_MAX - 1 releases it.
        """
        for i, value in enumerate(values[:CHANNELS]):
            if i < 8:
                if value == UINT16_MAX:
                    continue
                self._override[i] = None if value == 0 else value
            else:
                if value in (0, UINT16_MAX):
                    continue
                self._override[i] = None if value == UINT16_MAX - 1 else value
        self._override_s = now_s

    def _override_live(self, now_s: float, timeout_s: float) -> bool:
        return now_s - self._override_s <= timeout_s and any(v is not None for v in self._override)

    def channels(self, now_s: float, timeout_s: float) -> tuple[int, ...] | None:
        """What the autopilot reads now: overrides younger than ``timeout_s``, else the radio."""
        if not self._override_live(now_s, timeout_s):
            return self.physical
        base = self.physical or (0,) * CHANNELS
        return tuple(o if o is not None else b for o, b in zip(self._override, base, strict=True))

    def present(self, now_s: float, timeout_s: float) -> bool:
        """True if the autopilot has valid RC input now (a transmitter or a fresh override)."""
        return self.physical is not None or self._override_live(now_s, timeout_s)


def _clip_pwm(pwm: int) -> int:
    return max(PWM_MIN, min(PWM_MAX, pwm))


def ardu_throttle_control(pwm: int) -> float:
    """ArduCopter's throttle control value 0..1000 (``pwm_to_range_dz`` with a 30 us dead zone)."""
    low = PWM_MIN + _ARDU_THROTTLE_DZ_US
    r_in = _clip_pwm(pwm)
    if r_in <= low:
        return 0.0
    return 1000.0 * (r_in - low) / (PWM_MAX - low)


def ardu_throttle_mid() -> float:
    """``RC_Channel::get_control_mid`` of the throttle (integer arithmetic, as the firmware)."""
    low = PWM_MIN + _ARDU_THROTTLE_DZ_US
    return float((1000 * ((PWM_MIN + PWM_MAX) // 2 - low)) // (PWM_MAX - low))


def ardu_climb_rate_m_s(
    pwm: int | None, thr_dz: float, speed_up_cm_s: float, speed_dn_cm_s: float
) -> float:
    """``Copter::get_pilot_desired_climb_rate`` in m/s (positive up); 0 without RC input."""
    if pwm is None:
        return 0.0
    control = ardu_throttle_control(pwm)
    dz = min(max(thr_dz, 0.0), 400.0)
    mid = ardu_throttle_mid()
    top, bottom = mid + dz, mid - dz
    down = abs(speed_dn_cm_s) if speed_dn_cm_s != 0 else abs(speed_up_cm_s)
    if control < bottom:
        rate = down * (control - bottom) / bottom
    elif control > top:
        rate = speed_up_cm_s * (control - top) / (1000.0 - top)
    else:
        rate = 0.0
    return rate / 100.0


def ardu_angle_stick(pwm: int | None) -> float:
    """A roll / pitch / yaw stick in [-1, 1] with the 20 us dead zone around trim."""
    if pwm is None:
        return 0.0
    r_in = _clip_pwm(pwm)
    if abs(r_in - PWM_TRIM) <= _ARDU_ANGLE_DZ_US:
        return 0.0
    span = (PWM_MAX - PWM_TRIM) - _ARDU_ANGLE_DZ_US
    return math.copysign((abs(r_in - PWM_TRIM) - _ARDU_ANGLE_DZ_US) / span, r_in - PWM_TRIM)


def ardu_throttle_unit(pwm: int | None) -> float:
    """Throttle 0..1 for a manual-throttle mode (STABILIZE); 0 without RC."""
    return 0.0 if pwm is None else ardu_throttle_control(pwm) / 1000.0


def px4_stick(pwm: int | None) -> float:
    """A PX4 stick in [-1, 1] (``manual_control_setpoint``); 0 without RC (sticks zeroed)."""
    if pwm is None:
        return 0.0
    return (_clip_pwm(pwm) - PWM_TRIM) / (PWM_MAX - PWM_TRIM)


def expo_deadzone(value: float, expo: float, deadzone: float) -> float:
    """PX4 ``math::expo_deadzone``: dead zone, rescaled to [-1, 1], then the cubic expo."""
    x = max(-1.0, min(1.0, value))
    x = 0.0 if abs(x) <= deadzone else (x - math.copysign(deadzone, x)) / (1.0 - deadzone)
    return (1.0 - expo) * x + expo * x * x * x


def px4_climb_rate_m_s(
    pwm: int | None, deadzone: float, vel_max_up_m_s: float, vel_max_dn_m_s: float
) -> float:
    """PX4 ALTCTL / POSCTL climb rate in m/s (positive up) from the throttle stick."""
    thr = px4_stick(pwm)
    scaled = expo_deadzone(thr, 0.6, deadzone)
    return scaled * (vel_max_dn_m_s if thr < 0.0 else vel_max_up_m_s)


__all__ = [
    "CHANNELS",
    "PITCH",
    "ROLL",
    "THROTTLE",
    "YAW",
    "Transmitter",
    "ardu_angle_stick",
    "ardu_climb_rate_m_s",
    "ardu_throttle_control",
    "ardu_throttle_mid",
    "ardu_throttle_unit",
    "centred_channels",
    "expo_deadzone",
    "idle_channels",
    "px4_climb_rate_m_s",
    "px4_stick",
]
