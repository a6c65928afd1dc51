"""Pure multirotor point-mass model: the mock vehicle's physics (no I/O, no clock).

State / inputs / outputs / parameters:
    state:   `BodyState` (NED position, velocity, last acceleration, yaw, yaw rate, ground contact)
    inputs:  `Demand` from the autopilot's inner loops (velocity + yaw-rate target, motors on;
             or, for a pilot's lean angle / thrust, an acceleration per axis), wind velocity in
             NED, step length ``dt_s``
    outputs: the next `BodyState`
    params:  `DynamicsParams`

The autopilot's velocity loop is modelled as a first-order response toward the velocity target
(time constants ``tau_s`` horizontally, ``tau_z_s`` vertically, after a command delay
``delay_s``) whose acceleration is clipped (horizontal norm and vertical separately),
because a real multirotor is acceleration-limited: measured on ArduCopter SITL defaults, a 2 m/s
step is reached in about 1.5 s. The defaults reproduce that (90 % of a 2 m/s step after ~1.2 s,
95 % after ~1.6 s). With the motors off the vehicle falls under gravity; the ground
(``z = ground_z_ned_m``) stops it and holds it still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.frames import wrap_pi
from companion.types import FloatArray


@dataclass(frozen=True, slots=True)
class DynamicsParams:
    """Physical parameters of the point-mass model.

    Attributes:
        tau_s: Time constant of the velocity-tracking response (horizontal, and vertical
            unless ``tau_z_s`` is given).
        tau_z_s: Time constant of the vertical response (None: ``tau_s``).
        delay_s: Command delay: the velocity and yaw-rate targets act this long after the
            autopilot received them (transport, estimator and inner-loop lag lumped; applied
            by the vehicle, which keeps the history: this model is memoryless).
        max_accel_xy_m_s2: Largest horizontal acceleration (norm) the vehicle produces.
        max_accel_z_m_s2: Largest vertical acceleration, up or down.
        max_yaw_rate_rad_s: Largest yaw rate.
        yaw_tau_s: Time constant of the yaw-rate response.
        gravity_m_s2: Gravity, used when the motors are off.
        wind_drag_per_s: Coupling of the wind into acceleration; with the velocity loop's
            finite gain this leaves a steady drift downwind (``wind_drag_per_s * tau_s`` times
            the wind speed), as a real vehicle shows before its integrator catches up.
        ground_z_ned_m: Height of the ground in NED (down positive).
        vel_error_std_m_s: Standard deviation of the autopilot's velocity-estimate error per
            horizontal axis (``vel_error_z_std_m_s`` vertical): a Gauss-Markov process of
            correlation time ``vel_error_time_s``, applied by the vehicle. The velocity loop
            makes the *estimate* follow the setpoint, so the vehicle flies setpoint - error
            and reports its true velocity + the error through the same lag (the estimate then
            follows the setpoint with the nominal lag); the reported position stays true. PX4
            v1.16.2 SIH (EKF2 against its ground truth in a tier hold): 0.13 / 0.27 m/s north /
            east, 0.16 m/s down, up to 0.98 m/s, correlation 2.0-2.8 s.
    """

    tau_s: float = 0.5
    tau_z_s: float | None = None
    delay_s: float = 0.0
    max_accel_xy_m_s2: float = 2.5
    max_accel_z_m_s2: float = 2.5
    max_yaw_rate_rad_s: float = math.radians(90.0)
    yaw_tau_s: float = 0.15
    gravity_m_s2: float = 9.80665
    wind_drag_per_s: float = 0.1
    ground_z_ned_m: float = 0.0
    vel_error_std_m_s: float = 0.0
    vel_error_z_std_m_s: float = 0.0
    vel_error_time_s: float = 2.5

    def __post_init__(self) -> None:
        for name in ("vel_error_std_m_s", "vel_error_z_std_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"DynamicsParams.{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(self.vel_error_time_s) and self.vel_error_time_s > 0.0):
            raise ValueError(
                f"DynamicsParams.vel_error_time_s must be finite and > 0, got "
                f"{self.vel_error_time_s}"
            )
        for name in ("tau_s", "max_accel_xy_m_s2", "max_accel_z_m_s2", "max_yaw_rate_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"DynamicsParams.{name} must be finite and > 0, got {value}")
        if self.tau_z_s is not None and not (math.isfinite(self.tau_z_s) and self.tau_z_s > 0.0):
            raise ValueError(f"DynamicsParams.tau_z_s must be finite and > 0, got {self.tau_z_s}")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 1.0):
            raise ValueError(f"DynamicsParams.delay_s must be in [0, 1] s, got {self.delay_s}")
        if not (math.isfinite(self.yaw_tau_s) and self.yaw_tau_s >= 0.0):
            raise ValueError(
                f"DynamicsParams.yaw_tau_s must be finite and >= 0, got {self.yaw_tau_s}"
            )


@dataclass(frozen=True, slots=True)
class BodyState:
    """The vehicle's true state.

    Attributes:
        pos_ned_m: Position in the local NED frame (origin at home), metres, shape (3,).
        vel_ned_m_s: Velocity in NED, m/s, shape (3,).
        accel_ned_m_s2: Acceleration of the last step (used for the reported attitude).
        yaw_rad: Heading from North toward East, wrapped to (-pi, pi].
        yaw_rate_rad_s: Heading rate.
        on_ground: True while the vehicle rests on the ground.
    """

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    accel_ned_m_s2: FloatArray
    yaw_rad: float
    yaw_rate_rad_s: float
    on_ground: bool

    @staticmethod
    def resting(pos_ned_m: FloatArray, yaw_rad: float = 0.0) -> BodyState:
        """Return a vehicle at rest at ``pos_ned_m`` (on the ground if at or below z = 0)."""
        pos = np.array(pos_ned_m, dtype=np.float64)
        return BodyState(pos, np.zeros(3), np.zeros(3), wrap_pi(yaw_rad), 0.0, pos[2] >= 0.0)


@dataclass(frozen=True, slots=True)
class Demand:
    """What the autopilot's inner loops ask of the airframe for one step.

    Attributes:
        vel_ned_m_s: Velocity target in NED, m/s, shape (3,).
        yaw_rate_rad_s: Yaw-rate target (clipped to the model's limit).
        motors_on: False when disarmed: no thrust, the vehicle falls.
        accel_xy_m_s2: If set, the horizontal acceleration itself (N, E) instead of tracking the
            velocity target: a pilot's lean angle in ALT_HOLD / STABILIZE (clipped to the
            model's horizontal limit).
        accel_z_m_s2: If set, the vertical acceleration (NED, down positive) instead of tracking
            the velocity target: a pilot's thrust in STABILIZE / MANUAL, between full thrust
            up (the vertical limit) and free fall (motors at idle).
    """

    vel_ned_m_s: FloatArray
    yaw_rate_rad_s: float
    motors_on: bool
    accel_xy_m_s2: tuple[float, float] | None = None
    accel_z_m_s2: float | None = None

    @staticmethod
    def off() -> Demand:
        """Motors off."""
        return Demand(np.zeros(3), 0.0, False)


# Far beyond any multirotor; keeps absurd (finite) demands from overflowing the arithmetic.
_MAX_ABS_DEMAND = 1.0e3


def _finite_or_zero(vec: FloatArray) -> FloatArray:
    arr = np.asarray(vec, dtype=np.float64)
    return np.clip(np.where(np.isfinite(arr), arr, 0.0), -_MAX_ABS_DEMAND, _MAX_ABS_DEMAND)


def clip_norm(vec: FloatArray, max_norm: float) -> FloatArray:
    """Scale ``vec`` down to ``max_norm`` if it is longer (direction kept)."""
    norm = float(np.linalg.norm(vec))
    if norm > max_norm > 0.0:
        return vec * (max_norm / norm)
    return vec


def step(
    state: BodyState,
    demand: Demand,
    params: DynamicsParams,
    dt_s: float,
    wind_ned_m_s: FloatArray | None = None,
) -> BodyState:
    """Advance the model by ``dt_s`` (semi-implicit Euler, stable for ``dt_s`` < ``tau_s``).

    Non-finite demand components are treated as zero and absurd ones clipped, so that no NaN can
    enter the state: the MAVLink edge already rejects them, this is the last line of defence.
    """
    vel = state.vel_ned_m_s
    wind = np.zeros(3) if wind_ned_m_s is None else _finite_or_zero(wind_ned_m_s)
    if demand.motors_on:
        target = _finite_or_zero(demand.vel_ned_m_s)
        accel = (target - vel) / params.tau_s
        if params.tau_z_s is not None:
            accel[2] = (target[2] - vel[2]) / params.tau_z_s
        accel_xy = clip_norm(accel[:2], params.max_accel_xy_m_s2)
        accel_z = float(np.clip(accel[2], -params.max_accel_z_m_s2, params.max_accel_z_m_s2))
        if demand.accel_xy_m_s2 is not None:
            accel_xy = clip_norm(
                _finite_or_zero(np.array(demand.accel_xy_m_s2)), params.max_accel_xy_m_s2
            )
        if demand.accel_z_m_s2 is not None:
            az = demand.accel_z_m_s2 if math.isfinite(demand.accel_z_m_s2) else 0.0
            accel_z = float(np.clip(az, -params.max_accel_z_m_s2, params.gravity_m_s2))
        accel = np.array((accel_xy[0], accel_xy[1], accel_z))
        # The velocity loop is tuned against still-air drag, so only the wind is a disturbance;
        # it pushes only horizontally: the altitude loop is stiff enough to hide the rest.
        accel[:2] += params.wind_drag_per_s * wind[:2]
        yaw_rate_cmd = demand.yaw_rate_rad_s if math.isfinite(demand.yaw_rate_rad_s) else 0.0
        # Clipped before use, so even an absurd finite demand cannot overflow.
        yaw_rate_cmd = float(
            np.clip(yaw_rate_cmd, -params.max_yaw_rate_rad_s, params.max_yaw_rate_rad_s)
        )
    else:
        accel = np.array((0.0, 0.0, params.gravity_m_s2))
        accel[:2] += params.wind_drag_per_s * (wind[:2] - vel[:2])
        yaw_rate_cmd = 0.0

    if params.yaw_tau_s > 0.0:
        alpha = min(1.0, dt_s / params.yaw_tau_s)
        yaw_rate = state.yaw_rate_rad_s + alpha * (yaw_rate_cmd - state.yaw_rate_rad_s)
    else:
        yaw_rate = yaw_rate_cmd

    new_vel = vel + accel * dt_s
    new_pos = state.pos_ned_m + new_vel * dt_s
    on_ground = False
    if new_pos[2] >= params.ground_z_ned_m:
        # Ground contact: no penetration, and the landing gear's friction stops any sliding.
        new_pos[2] = params.ground_z_ned_m
        if new_vel[2] >= 0.0:
            if state.on_ground:
                new_pos[:2] = state.pos_ned_m[:2]
            new_vel = np.zeros(3)
            # The ground, not the rotors, stopped it: the airframe sits level (the reported
            # attitude comes from this), so the stop is no tilt and no motor acceleration.
            accel = np.zeros(3)
            on_ground = True
            yaw_rate = 0.0 if not demand.motors_on else yaw_rate
    return replace(
        state,
        pos_ned_m=new_pos,
        vel_ned_m_s=new_vel,
        accel_ned_m_s2=accel,
        yaw_rad=wrap_pi(state.yaw_rad + yaw_rate * dt_s),
        yaw_rate_rad_s=yaw_rate,
        on_ground=on_ground,
    )


def attitude_from_accel(
    accel_ned_m_s2: FloatArray, yaw_rad: float, gravity_m_s2: float
) -> tuple[float, float]:
    """Return (roll, pitch) in radians of a multirotor producing ``accel_ned_m_s2``.

    A multirotor tilts its thrust vector to accelerate: forward acceleration needs nose down
    (negative pitch), acceleration to the right needs right wing down (positive roll).
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    a_fwd = c * accel_ned_m_s2[0] + s * accel_ned_m_s2[1]
    a_right = -s * accel_ned_m_s2[0] + c * accel_ned_m_s2[1]
    # Thrust must also cancel gravity and any vertical acceleration (NED z down: up is negative).
    lift = max(gravity_m_s2 - float(accel_ned_m_s2[2]), 0.1)
    pitch = -math.atan2(a_fwd, lift)
    roll = math.atan2(a_right * math.cos(pitch), lift)
    return roll, pitch


#: Each personality's response, from the daemon's flight logs on the real SITLs fitted by
#: ``companion identify`` (README, "Know the vehicle"): PX4 v1.16.2 SIH is slow horizontally
#: (its default MPC_* jerk and acceleration limits) and quick vertically with little delay;
#: ArduCopter SITL is quicker horizontally but answers later. PX4 SIH's velocity estimate also
#: wanders off the truth: `PX4_SIH_VEL_ERROR_M_S`, opt-in (`--vel-error`), not in the default
#: personality yet: flights whose premise is an exact estimate (a straight line through an
#: obstacle, a stop within 5 s, a floor margin) would need reworking first.
PX4_SIH_VEL_ERROR_M_S = (0.2, 0.15)
"""`DynamicsParams.vel_error_std_m_s` / ``vel_error_z_std_m_s`` of PX4 v1.16.2 SIH's EKF2."""
PERSONALITY_DYNAMICS: dict[str, DynamicsParams] = {
    "px4": DynamicsParams(tau_s=1.1, tau_z_s=0.21, delay_s=0.05),
    "ardupilot": DynamicsParams(tau_s=0.5, tau_z_s=0.34, delay_s=0.18),
}
