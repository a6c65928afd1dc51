"""The autopilot logic of the two personalities (PX4, ArduCopter), pure.

Modes, arming, takeoff/land, setpoint interpretation and the setpoint-loss failsafes. Time comes
in as ``now_s`` (sim seconds), the true vehicle state as a `BodyState`; the output is a `Demand`
for the dynamics.

What each personality does where a companion can tell the difference (sources: PX4 commander and
mavlink_receiver, ArduCopter GCS_MAVLink_Copter and mode_guided, and shared/design/MAVLINK.md):

======================  =====================================  ====================================
                        PX4                                    ArduCopter
======================  =====================================  ====================================
external mode           OFFBOARD (main 6), needs a setpoint    GUIDED (4), no stream needed
                        received within COM_OF_LOSS_T
setpoint frames         LOCAL_NED, BODY_NED (no positions)     LOCAL_NED, LOCAL_OFFSET_NED,
                                                               BODY_NED, BODY_OFFSET_NED; any
                                                               other frame stops the vehicle
setpoints outside mode  kept as proof of life, not flown       dropped
on the ground           flown (an upward velocity lifts off)   ignored until MAV_CMD_NAV_TAKEOFF;
                                                               a new target ends a takeoff climb
position + velocity     held as sent: vel = ff + MPC_XY_P *    the position target advances with
setpoint                (pos - p) (PositionControl)            the velocity (input_pos_vel_accel)
setpoint loss           after COM_OF_LOSS_T: leave OFFBOARD    after GUID_TIMEOUT: velocity and
                        for COM_OBL_RC_ACT (0-2 without RC:    yaw rate to zero (the position
                        NAV_RCL_ACT, default Return)           target stops), stay in GUIDED
yaw fields both ignored hold heading                           face the direction of travel
takeoff                 armed; param7 AMSL (NaN: MIS_TAKEOFF_  armed, landed, in GUIDED/LOITER/
                        ALT), AUTO.TAKEOFF then AUTO.LOITER    POSHOLD; param7 relative altitude
auto-disarm on ground   COM_DISARM_PRFLT / COM_DISARM_LAND     DISARM_DELAY; LAND disarms at
                                                               touchdown
refusals (ack)          TEMPORARILY_REJECTED                   FAILED
stick modes             POSCTL, ALTCTL (climb rate from the    LOITER, POSHOLD, ALT_HOLD (climb
                        throttle, MPC_Z_VEL_MAX_*), MANUAL,    rate, get_pilot_desired_climb_
                        STABILIZED (thrust); refused without   rate), STABILIZE (thrust); without
                        RC, which after COM_RC_LOSS_T is the   RC the climb rate is 0
                        NAV_RCL_ACT failsafe
arming with RC          ALTCTL/POSCTL: throttle <= 20 % above  throttle at its bottom and sticks
                        centre; MANUAL/STABILIZED: low         neutral, in every mode
modes that ignore the   AUTO.* (Hold, Land, Return),           BRAKE, RTL, LAND, GUIDED
sticks                  OFFBOARD
======================  =====================================  ====================================

The pilot's transmitter is `sitl_mock.rc.Transmitter` (idle by default: sticks centred,
throttle at the bottom, as ArduCopter SITL's), overridable by RC_CHANNELS_OVERRIDE.

Simplifications (documented, not hidden): the lean-angle modes (ALT_HOLD, ALTCTL, STABILIZE,
MANUAL) coast with a little drag when the sticks are centred; RTL climbs to RTL_RETURN_ALT /
RTL_ALT, flies home straight and lands (no cone, no loiter at home); PX4's failsafe does not
return to OFFBOARD by itself when the stream comes back; acceleration fields are ignored (an
acceleration-only target counts as empty); ArduCopter's radio failsafe is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Literal

import numpy as np

from companion.frames import wrap_pi
from companion.types import FloatArray, vec3
from sitl_mock import rc
from sitl_mock.dynamics import BodyState, Demand, clip_norm
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS, ParamStore


class Cmd(IntEnum):
    """MAV_CMD values the mock handles."""

    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    GET_HOME_POSITION = 410
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520
    USER_1 = 31010


class Result(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Frame(IntEnum):
    """MAV_FRAME values accepted by SET_POSITION_TARGET_LOCAL_NED somewhere."""

    LOCAL_NED = 1
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


# POSITION_TARGET_TYPEMASK bits.
_POS_IGNORE = 0b111
_VEL_IGNORE = 0b111 << 3
_ACC_IGNORE = 0b111 << 6
_YAW_IGNORE = 1 << 10
_YAW_RATE_IGNORE = 1 << 11

FORCE_ARM_MAGIC = 21196.0
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_INFO = 6


StickModel = Literal["position", "altitude", "thrust"]


# ArduCopter/config.h: BRAKE's acceleration limit (its stop is shaped with PSC_JERK_XY / this).
BRAKE_MODE_DECEL_RATE_M_S2 = 7.5
# PSC_JERK_XY 5 / WPNAV_ACCEL 2.5: the shaping time constant of GUIDED, which the airframe's
# 0.5 s velocity response (fitted to ArduCopter SITL's GUIDED steps) already stands for.
GUIDED_SHAPING_TAU_S = 0.5


class Behaviour(Enum):
    """What a flight mode makes the vehicle do."""

    EXTERNAL = "external"
    HOLD = "hold"
    PILOT = "pilot"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"


@dataclass(frozen=True, slots=True)
class ModeSpec:
    """A flight mode of one personality.

    Attributes:
        name: Upper-case name (``OFFBOARD``, ``GUIDED``, ``AUTO.LOITER``...).
        custom_mode: The HEARTBEAT ``custom_mode`` value.
        behaviour: What the mock does in this mode.
        armable: Whether arming is allowed in this mode.
        manual: A pilot-flown mode (HEARTBEAT MANUAL_INPUT flag).
        sticks: How a pilot mode reads the sticks: ``position`` (sticks set a velocity,
            centred holds position; throttle sets the climb rate), ``altitude`` (sticks set
            a lean angle; throttle the climb rate) or ``thrust`` (lean angle and thrust).
    """

    name: str
    custom_mode: int
    behaviour: Behaviour
    armable: bool = True
    manual: bool = False
    sticks: StickModel | None = None


@dataclass(frozen=True, slots=True)
class CommandResult:
    """The outcome of a command: a MAV_RESULT and an optional operator message."""

    result: Result
    text: str | None = None


@dataclass(frozen=True, slots=True)
class SetpointMsg:
    """A decoded SET_POSITION_TARGET_LOCAL_NED in SI units, as the wire carried it.

    Attributes:
        frame: MAV_FRAME value.
        type_mask: POSITION_TARGET_TYPEMASK bits.
        pos_m: x, y, z (metres, frame-dependent).
        vel_m_s: vx, vy, vz (m/s, frame-dependent).
        yaw_rad: Yaw target.
        yaw_rate_rad_s: Yaw-rate target.
    """

    frame: int
    type_mask: int
    pos_m: tuple[float, float, float]
    vel_m_s: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class ExternalTarget:
    """A setpoint resolved into the local NED frame at receive time."""

    pos_ned_m: FloatArray | None
    vel_ned_m_s: FloatArray | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    rx_s: float


@dataclass(frozen=True, slots=True)
class StackConfig:
    """Knobs of the flight stack that are not autopilot parameters.

    Attributes:
        rc_present: Whether the vehicle has a pilot RC link: a transmitter lying idle (sticks
            centred, throttle at its bottom). Without one, PX4 refuses its stick modes and an
            offboard loss with a stick-mode COM_OBL_RC_ACT runs NAV_RCL_ACT instead.
        offboard_min_stream_s: PX4 only: how long a setpoint stream must have run before
            OFFBOARD is accepted (0: one recent setpoint is enough, as in PX4 1.14+).
        pos_gain_per_s: Gain of the position-hold loop.
        pos_lead_s: The position loops act on where the vehicle coasts to, p + lead v
            (horizontal; ``pos_lead_z_s`` vertical): an autopilot's own position control is
            tuned to its airframe's velocity response, so the vehicle sets these to its
            ``tau_s`` / ``tau_z_s``. With a gain k on a lag tau this is damping >= 1; without
            it a 1.1 s personality would ring round every hold point (damping 0.48).
        hold_speed_m_s: Speed limit of position-hold corrections.
        cruise_speed_m_s: Speed of RTL legs and of position-only setpoints.
        yaw_gain_per_s: Gain of the heading loop (yaw targets).
        land_detect_s: How long the vehicle rests on the ground before the land detector trips.
        stop_decel_m_s2: Deceleration assumed when computing a stopping point.
        coast_drag_per_s: Horizontal drag of a lean-angle mode with the sticks centred.
    """

    rc_present: bool = True
    offboard_min_stream_s: float = 0.0
    pos_gain_per_s: float = 1.0
    pos_lead_s: float = 0.0
    pos_lead_z_s: float = 0.0
    hold_speed_m_s: float = 2.0
    cruise_speed_m_s: float = 5.0
    yaw_gain_per_s: float = 2.0
    land_detect_s: float = 1.0
    stop_decel_m_s2: float = 2.5
    coast_drag_per_s: float = 0.3


ModeListener = Callable[[str, float, str], None]


class FlightStack:
    """Shared mechanics of both personalities; subclasses hold the autopilot-specific rules.

    Attributes:
        params: Live parameter store.
        armed: Motor state.
        mode: Current flight mode.
        texts: STATUSTEXT messages (severity, text) waiting to be sent; the I/O layer drains it.
        events: Notable events (sim time, name) for the ground-truth report.
    """

    autopilot_name: str = "generic"
    pilot_mode_name: str = ""
    external_mode_name: str = ""
    refusal: Result = Result.FAILED

    def __init__(
        self,
        params: ParamStore,
        modes: tuple[ModeSpec, ...],
        initial_mode: str,
        config: StackConfig,
        home_yaw_rad: float = 0.0,
    ) -> None:
        self.params = params
        self.config = config
        self._modes = {m.name: m for m in modes}
        self.mode = self._modes[initial_mode]
        self.armed = False
        self.texts: list[tuple[int, str]] = []
        self.events: list[tuple[float, str]] = []
        self.mode_listeners: list[ModeListener] = []
        self.prearm_failure: str | None = None
        self.home_ned_m = np.zeros(3)
        self.home_alt_amsl_m = 0.0
        self.counters: dict[str, int] = {
            "setpoints_received": 0,
            "setpoints_flown": 0,
            "setpoints_ignored": 0,
        }
        self._target: ExternalTarget | None = None
        self._stream_start_s: float | None = None
        self._last_sp_s: float | None = None
        self._hold_pos: FloatArray | None = None
        self._brake_from: tuple[float, FloatArray] | None = None  # (time, velocity N, E)
        self._rtl_cruise_z_m: float | None = None
        self._yaw_hold_rad = home_yaw_rad
        self._takeoff_alt_ned_m = 0.0
        self._has_flown = False
        self._ground_since_s: float | None = None
        self._motors_killed = False
        self.rc = rc.Transmitter(rc.idle_channels() if config.rc_present else None)
        """The pilot's transmitter (and any ground-station override of it)."""
        self._alt_hold_z_m: float | None = None
        self._rc_lost_since_s: float | None = None

    # -- the pilot's sticks ------------------------------------------------------------------

    def _rc_timeout_s(self) -> float:
        """How long an RC_CHANNELS_OVERRIDE stays valid without a refresh."""
        return 3.0

    def rc_channels(self, now_s: float) -> tuple[int, ...] | None:
        """The RC input the autopilot uses now (None: no RC)."""
        return self.rc.channels(now_s, self._rc_timeout_s())

    def rc_present(self, now_s: float) -> bool:
        """True while the autopilot has valid RC input."""
        return self.rc.present(now_s, self._rc_timeout_s())

    def rc_override(self, values: tuple[int, ...], now_s: float, source_system: int) -> bool:
        """Handle RC_CHANNELS_OVERRIDE from ``source_system``; False if it is not accepted."""
        if not self._accepts_rc_override(source_system):
            return False
        self.rc.override(values, now_s)
        return True

    def _accepts_rc_override(self, source_system: int) -> bool:
        return True

    @staticmethod
    def _channel(channels: tuple[int, ...] | None, index: int) -> int | None:
        if channels is None or channels[index] == 0:
            return None  # no RC, or a channel nobody drives
        return channels[index]

    def _sticks(self, channels: tuple[int, ...] | None) -> tuple[float, float, float]:
        """Roll (right +), pitch (nose down -, i.e. forward is negative) and yaw in [-1, 1]."""
        return (0.0, 0.0, 0.0)

    def _pilot_climb_rate_m_s(self, channels: tuple[int, ...] | None) -> float:
        """The climb rate (up positive) the throttle stick asks for."""
        return 0.0

    def _pilot_thrust_ratio(self, channels: tuple[int, ...] | None) -> float:
        """Thrust of a manual-throttle mode relative to the hover thrust."""
        return 1.0

    def _pilot_speed_m_s(self) -> float:
        """Horizontal speed at full stick in a position mode."""
        return 10.0

    def _pilot_lean_max_rad(self) -> float:
        """Lean angle at full stick in a lean-angle mode."""
        return math.radians(30.0)

    def _pilot_yaw_rate_max_rad_s(self) -> float:
        """Yaw rate at full yaw stick."""
        return math.radians(150.0)

    def _pilot_demand(self, now_s: float, truth: BodyState) -> Demand:
        """A stick mode: what the pilot's transmitter asks for (an idle throttle descends)."""
        channels = self.rc_channels(now_s)
        model = self.mode.sticks
        roll, pitch, yaw = self._sticks(channels)
        if yaw != 0.0:
            yaw_rate = yaw * self._pilot_yaw_rate_max_rad_s()
            self._yaw_hold_rad = truth.yaw_rad
        else:
            yaw_rate = self._yaw_rate_to(self._yaw_hold_rad, truth)
        c, s = math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)
        fwd, right = -pitch, roll
        g = 9.80665
        accel_xy: tuple[float, float] | None = None
        vel = np.zeros(3)
        if model == "position":
            if fwd != 0.0 or right != 0.0:
                speed = self._pilot_speed_m_s()
                vel[0] = speed * (c * fwd - s * right)
                vel[1] = speed * (s * fwd + c * right)
                self._hold_pos = None
            else:
                speed_xy = float(np.hypot(*truth.vel_ned_m_s[:2]))
                if self._hold_pos is None and speed_xy <= 0.3:
                    self._hold_pos = truth.pos_ned_m.copy()
                if self._hold_pos is not None:
                    target = vec3(self._hold_pos[0], self._hold_pos[1], truth.pos_ned_m[2])
                    vel = self._goto(target, truth, self.config.hold_speed_m_s, 0.0)
        else:
            lean = self._pilot_lean_max_rad()
            a_fwd = g * math.tan(fwd * lean)
            a_right = g * math.tan(right * lean)
            drag = self.config.coast_drag_per_s
            accel_xy = (
                c * a_fwd - s * a_right - drag * float(truth.vel_ned_m_s[0]),
                s * a_fwd + c * a_right - drag * float(truth.vel_ned_m_s[1]),
            )
        accel_z: float | None = None
        if model == "thrust":
            ratio = self._pilot_thrust_ratio(channels)
            accel_z = g * (1.0 - ratio)
            if truth.on_ground and ratio <= 1.0:
                return Demand(np.zeros(3), 0.0, True)
        else:
            climb = self._pilot_climb_rate_m_s(channels)
            if truth.on_ground and climb <= 0.0:
                self._alt_hold_z_m = None
                return Demand(np.zeros(3), 0.0, True)  # throttle down on the ground: stay down
            if climb != 0.0:
                self._alt_hold_z_m = None
                vel[2] = -climb
            else:
                if self._alt_hold_z_m is None:
                    self._alt_hold_z_m = float(truth.pos_ned_m[2])
                err = self._alt_hold_z_m - float(truth.pos_ned_m[2])
                vel[2] = float(np.clip(self.config.pos_gain_per_s * err, -1.0, 1.0))
        return Demand(vel, yaw_rate, True, accel_xy, accel_z)

    # -- modes -------------------------------------------------------------------------------

    def mode_named(self, name: str) -> ModeSpec | None:
        """Return the mode called ``name`` (case-insensitive) or None."""
        return self._modes.get(name.upper())

    @property
    def last_setpoint_s(self) -> float | None:
        """Sim time of the last setpoint PX4 counted as proof of life (None: never)."""
        return self._last_sp_s

    @property
    def in_external_mode(self) -> bool:
        """True in OFFBOARD (PX4) / GUIDED (ArduCopter)."""
        return self.mode.behaviour is Behaviour.EXTERNAL

    def _enter(self, mode: ModeSpec, now_s: float, truth: BodyState, reason: str) -> None:
        if mode is self.mode:
            return
        previous = self.mode
        self.mode = mode
        self._hold_pos = None
        self._brake_from = None
        self._rtl_cruise_z_m = None
        self._alt_hold_z_m = None
        self._yaw_hold_rad = truth.yaw_rad
        if mode.behaviour is Behaviour.EXTERNAL:
            self._on_enter_external(now_s, truth)
        for listener in self.mode_listeners:
            listener(mode.name, now_s, reason)
        if previous.behaviour is Behaviour.EXTERNAL and reason != "command":
            self.events.append((now_s, f"left {previous.name}: {reason}"))

    def _on_enter_external(self, now_s: float, truth: BodyState) -> None:
        """Personality hook: what entering the external mode does to the current target."""

    def request_mode(self, mode: ModeSpec | None, now_s: float, truth: BodyState) -> CommandResult:
        """Handle a mode change request from MAVLink (DO_SET_MODE or SET_MODE)."""
        if mode is None:
            return CommandResult(self.refusal, "Mode change rejected: unknown mode")
        refusal = self._mode_refusal(mode, now_s, truth)
        if refusal is not None:
            return refusal
        self._enter(mode, now_s, truth, "command")
        return CommandResult(Result.ACCEPTED)

    def _mode_refusal(self, mode: ModeSpec, now_s: float, truth: BodyState) -> CommandResult | None:
        return None

    def pilot_override(self, now_s: float, truth: BodyState, mode_name: str | None = None) -> str:
        """The pilot flips the mode switch: leave the external mode for ``mode_name``.

        Returns:
            The name of the mode entered.

        Raises:
            ValueError: ``mode_name`` is not a mode of this personality.
        """
        mode = self.mode_named(mode_name or self.pilot_mode_name)
        if mode is None:
            raise ValueError(f"unknown {self.autopilot_name} mode {mode_name!r}")
        self.texts.append((SEVERITY_INFO, f"Pilot override: {mode.name}"))
        self.events.append((now_s, f"pilot override to {mode.name}"))
        self._enter(mode, now_s, truth, "pilot override")
        return mode.name

    # -- commands ----------------------------------------------------------------------------

    def arm(self, force: bool, now_s: float, truth: BodyState) -> CommandResult:
        """Handle MAV_CMD_COMPONENT_ARM_DISARM(1)."""
        if self.armed:
            return CommandResult(Result.ACCEPTED)
        refusal = self._arm_refusal(force, now_s, truth)
        if refusal is not None:
            return refusal
        self.armed = True
        self._motors_killed = False
        self._has_flown = not truth.on_ground
        self._ground_since_s = now_s if truth.on_ground else None
        self._hold_pos = None
        self._yaw_hold_rad = truth.yaw_rad
        self.events.append((now_s, "armed"))
        return CommandResult(Result.ACCEPTED)

    def _arm_refusal(self, force: bool, now_s: float, truth: BodyState) -> CommandResult | None:
        if self.prearm_failure is not None and not force:
            return CommandResult(self.refusal, self._prearm_text(self.prearm_failure))
        return None

    def _prearm_text(self, reason: str) -> str:
        return f"Arming denied: {reason}"

    def disarm(self, force: bool, now_s: float, truth: BodyState) -> CommandResult:
        """Handle MAV_CMD_COMPONENT_ARM_DISARM(0): refused in the air unless forced."""
        if not self.armed:
            return CommandResult(Result.ACCEPTED)
        if not truth.on_ground and not force:
            return CommandResult(self.refusal, self._disarm_denied_text())
        self._disarm(now_s, "disarmed by command" if not force else "force-disarmed")
        return CommandResult(Result.ACCEPTED)

    def _disarm_denied_text(self) -> str:
        return "Disarming denied: not landed"

    def _disarm(self, now_s: float, why: str) -> None:
        self.armed = False
        self._ground_since_s = None
        self.events.append((now_s, why))

    def takeoff(self, params7: tuple[float, ...], now_s: float, truth: BodyState) -> CommandResult:
        """Handle MAV_CMD_NAV_TAKEOFF."""
        raise NotImplementedError

    def land(self, now_s: float, truth: BodyState) -> CommandResult:
        """Handle MAV_CMD_NAV_LAND: switch to the land mode."""
        return self.request_mode(self._land_mode(), now_s, truth)

    def return_to_launch(self, now_s: float, truth: BodyState) -> CommandResult:
        """Handle MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self.request_mode(self._rtl_mode(), now_s, truth)

    def _land_mode(self) -> ModeSpec:
        raise NotImplementedError

    def _rtl_mode(self) -> ModeSpec:
        raise NotImplementedError

    def _hold_mode(self) -> ModeSpec:
        raise NotImplementedError

    # -- setpoints ---------------------------------------------------------------------------

    def setpoint(self, sp: SetpointMsg, now_s: float, truth: BodyState) -> bool:
        """Handle a SET_POSITION_TARGET_LOCAL_NED; return True if it became the flown target."""
        self.counters["setpoints_received"] += 1
        flown = self._setpoint(sp, now_s, truth)
        self.counters["setpoints_flown" if flown else "setpoints_ignored"] += 1
        return flown

    def _setpoint(self, sp: SetpointMsg, now_s: float, truth: BodyState) -> bool:
        raise NotImplementedError

    def _note_stream(self, now_s: float) -> None:
        """Track the proof-of-life stream (a gap longer than COM_OF_LOSS_T restarts it)."""
        if self._last_sp_s is None or now_s - self._last_sp_s > self._stream_timeout_s():
            self._stream_start_s = now_s
        self._last_sp_s = now_s

    def _stream_timeout_s(self) -> float:
        return 1.0

    @staticmethod
    def _resolve(
        sp: SetpointMsg, truth: BodyState, *, offset: bool, body: bool, now_s: float
    ) -> ExternalTarget | None:
        """Turn a setpoint into NED targets; None for a type mask that asks for nothing."""
        mask = sp.type_mask
        c, s = math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)

        def rotate(x: float, y: float, z: float) -> FloatArray:
            return vec3(c * x - s * y, s * x + c * y, z) if body else vec3(x, y, z)

        pos = None
        if mask & _POS_IGNORE != _POS_IGNORE:
            pos = rotate(*(0.0 if mask & (1 << i) else sp.pos_m[i] for i in range(3)))
            if offset:
                pos = pos + truth.pos_ned_m
            # An ignored axis holds where the vehicle is.
            for i in range(3):
                if mask & (1 << i):
                    pos[i] = truth.pos_ned_m[i]
        vel = None
        if mask & _VEL_IGNORE != _VEL_IGNORE:
            vel = rotate(*(0.0 if mask & (1 << (3 + i)) else sp.vel_m_s[i] for i in range(3)))
        yaw = None if mask & _YAW_IGNORE else sp.yaw_rad
        if yaw is not None and body:
            yaw = wrap_pi(truth.yaw_rad + yaw)
        yaw_rate = None if mask & _YAW_RATE_IGNORE else sp.yaw_rate_rad_s
        if pos is None and vel is None:
            return None
        return ExternalTarget(pos, vel, yaw, yaw_rate, now_s)

    # -- the per-tick loop -------------------------------------------------------------------

    def demand(self, now_s: float, truth: BodyState) -> Demand:
        """Run the mode logic for one physics step and return what the airframe should do."""
        self._check_failsafes(now_s, truth)
        self._auto_disarm(now_s, truth)
        if not self.armed or self._motors_killed:
            return Demand.off()
        if not truth.on_ground:
            self._has_flown = True
        behaviour = self.mode.behaviour
        if behaviour is Behaviour.EXTERNAL:
            return self._external_demand(now_s, truth)
        if behaviour is Behaviour.TAKEOFF:
            return self._takeoff_demand(now_s, truth)
        if behaviour is Behaviour.LAND:
            return self._land_demand(now_s, truth)
        if behaviour is Behaviour.RTL:
            return self._rtl_demand(now_s, truth)
        if behaviour is Behaviour.PILOT:
            return self._pilot_demand(now_s, truth)
        return self._hold_demand(now_s, truth)

    def _check_failsafes(self, now_s: float, truth: BodyState) -> None:
        """Personality hook: setpoint-loss and similar failsafes."""

    def _auto_disarm_limit_s(self, truth: BodyState) -> float:
        raise NotImplementedError

    def _auto_disarm(self, now_s: float, truth: BodyState) -> None:
        if not self.armed or not truth.on_ground:
            self._ground_since_s = None
            return
        if self._ground_since_s is None:
            self._ground_since_s = now_s
        limit_s = self._auto_disarm_limit_s(truth)
        if limit_s > 0.0 and now_s - self._ground_since_s >= limit_s:
            self.texts.append((SEVERITY_INFO, "Disarmed by auto-disarm"))
            self._disarm(now_s, "auto-disarmed on the ground")

    def _yaw_rate_to(self, yaw_target_rad: float, truth: BodyState) -> float:
        return self.config.yaw_gain_per_s * wrap_pi(yaw_target_rad - truth.yaw_rad)

    def _goto(
        self, target_ned_m: FloatArray, truth: BodyState, speed_m_s: float, speed_z_m_s: float
    ) -> FloatArray:
        c = self.config
        v = truth.vel_ned_m_s
        lead = np.array((c.pos_lead_s * v[0], c.pos_lead_s * v[1], c.pos_lead_z_s * v[2]))
        err = target_ned_m - truth.pos_ned_m - lead
        vel = c.pos_gain_per_s * err
        vel_xy = clip_norm(vel[:2], speed_m_s)
        return vec3(vel_xy[0], vel_xy[1], float(np.clip(vel[2], -speed_z_m_s, speed_z_m_s)))

    def _hold_demand(self, now_s: float, truth: BodyState) -> Demand:
        """Brake to a stop, then hold that point and the heading."""
        if self._hold_pos is None:
            if float(np.linalg.norm(truth.vel_ned_m_s)) > 0.3 and not truth.on_ground:
                return Demand(np.zeros(3), 0.0, True)
            self._hold_pos = truth.pos_ned_m.copy()
        if truth.on_ground:
            # Landed in a hold mode: stay down, motors idle.
            return Demand(np.zeros(3), 0.0, True)
        vel = self._goto(self._hold_pos, truth, self.config.hold_speed_m_s, 1.0)
        return Demand(vel, self._yaw_rate_to(self._yaw_hold_rad, truth), True)

    def _takeoff_demand(self, now_s: float, truth: BodyState) -> Demand:
        if self._hold_pos is None:
            self._hold_pos = truth.pos_ned_m.copy()
        target = vec3(self._hold_pos[0], self._hold_pos[1], self._takeoff_alt_ned_m)
        vel = self._goto(target, truth, 1.0, self._climb_speed_m_s())
        if abs(truth.pos_ned_m[2] - self._takeoff_alt_ned_m) < 0.1:
            self._takeoff_done(now_s, truth)
        return Demand(vel, self._yaw_rate_to(self._yaw_hold_rad, truth), True)

    def _climb_speed_m_s(self) -> float:
        return 1.5

    def _takeoff_done(self, now_s: float, truth: BodyState) -> None:
        self.events.append((now_s, "takeoff complete"))

    def _land_speed_m_s(self, truth: BodyState) -> float:
        return 0.7

    def _land_demand(self, now_s: float, truth: BodyState) -> Demand:
        if self._hold_pos is None:
            self._hold_pos = truth.pos_ned_m.copy()
        vel = self._goto(self._hold_pos, truth, self.config.hold_speed_m_s, 0.0)
        vel[2] = self._land_speed_m_s(truth)
        return Demand(vel, self._yaw_rate_to(self._yaw_hold_rad, truth), True)

    def _rtl_alt_m(self) -> float:
        """Return altitude above home (RTL_RETURN_ALT / RTL_ALT)."""
        return 0.0

    def _rtl_demand(self, now_s: float, truth: BodyState) -> Demand:
        # Climb to the return altitude first (never descend for it), then fly home, then land.
        if self._rtl_cruise_z_m is None:
            self._rtl_cruise_z_m = min(truth.pos_ned_m[2], self.home_ned_m[2] - self._rtl_alt_m())
        far = float(np.linalg.norm((self.home_ned_m - truth.pos_ned_m)[:2])) > 0.3
        if far and truth.pos_ned_m[2] > self._rtl_cruise_z_m + 0.2:
            if self._hold_pos is None:
                self._hold_pos = truth.pos_ned_m.copy()
            target = vec3(self._hold_pos[0], self._hold_pos[1], self._rtl_cruise_z_m)
            return Demand(self._goto(target, truth, 1.0, self._climb_speed_m_s()), 0.0, True)
        home_above = vec3(self.home_ned_m[0], self.home_ned_m[1], self._rtl_cruise_z_m)
        if far:
            vel = self._goto(home_above, truth, self.config.cruise_speed_m_s, 1.0)
            return Demand(vel, 0.0, True)
        self._hold_pos = home_above
        return self._land_demand(now_s, truth)

    def _external_demand(self, now_s: float, truth: BodyState) -> Demand:
        target = self._target
        if target is None:
            return self._hold_demand(now_s, truth)
        vel = np.zeros(3)
        if target.vel_ned_m_s is not None:
            vel = target.vel_ned_m_s.copy()
        if target.pos_ned_m is not None:
            pos = self._position_target(target, now_s)
            if target.vel_ned_m_s is None:
                speed = self.config.cruise_speed_m_s
                vel = vel + self._goto(pos, truth, speed, speed)
            else:
                # Position + velocity: the velocity is feed-forward, the position error is
                # corrected by the position controller's P gain (no speed limit of its own).
                gain_xy, gain_z = self._position_gains()
                err = pos - truth.pos_ned_m
                vel = vel + np.array((gain_xy * err[0], gain_xy * err[1], gain_z * err[2]))
        if target.yaw_rate_rad_s is not None and target.yaw_rad is None:
            yaw_rate = target.yaw_rate_rad_s
        elif target.yaw_rad is not None:
            yaw_rate = self._yaw_rate_to(target.yaw_rad, truth)
        else:
            yaw_rate = self._free_yaw_rate(vel, truth)
        return Demand(vel, yaw_rate, True)

    def _position_target(self, target: ExternalTarget, now_s: float) -> FloatArray:
        """Where a position target is at ``now_s`` (PX4 holds it as sent)."""
        assert target.pos_ned_m is not None
        return target.pos_ned_m

    def _position_gains(self) -> tuple[float, float]:
        """P gains (horizontal, vertical) of the position controller, 1/s."""
        return self.config.pos_gain_per_s, self.config.pos_gain_per_s

    def _free_yaw_rate(self, vel_ned_m_s: FloatArray, truth: BodyState) -> float:
        """Heading behaviour when a setpoint carries neither yaw nor yaw rate."""
        return self._yaw_rate_to(self._yaw_hold_rad, truth)

    # -- what the heartbeat and EXTENDED_SYS_STATE report ------------------------------------

    def base_mode(self) -> int:
        """HEARTBEAT base_mode flags."""
        flags = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= 128  # SAFETY_ARMED
        flags |= 16  # STABILIZE_ENABLED
        if self.mode.manual:
            flags |= 64  # MANUAL_INPUT_ENABLED
        else:
            flags |= 8  # GUIDED_ENABLED
        return flags

    def system_status(self) -> int:
        """HEARTBEAT system_status: ACTIVE when armed, STANDBY otherwise."""
        return 4 if self.armed else 3

    def landed_state(self, truth: BodyState) -> LandedState:
        """EXTENDED_SYS_STATE landed_state."""
        if truth.on_ground:
            return LandedState.ON_GROUND
        if self.mode.behaviour is Behaviour.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode.behaviour is Behaviour.LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


PX4_MODES: tuple[ModeSpec, ...] = (
    ModeSpec("MANUAL", _px4_mode(1), Behaviour.PILOT, manual=True, sticks="thrust"),
    ModeSpec("ALTCTL", _px4_mode(2), Behaviour.PILOT, manual=True, sticks="altitude"),
    ModeSpec("POSCTL", _px4_mode(3), Behaviour.PILOT, manual=True, sticks="position"),
    ModeSpec("AUTO.TAKEOFF", _px4_mode(4, 2), Behaviour.TAKEOFF),
    ModeSpec("AUTO.LOITER", _px4_mode(4, 3), Behaviour.HOLD),
    ModeSpec("AUTO.RTL", _px4_mode(4, 5), Behaviour.RTL),
    ModeSpec("AUTO.LAND", _px4_mode(4, 6), Behaviour.LAND),
    ModeSpec("OFFBOARD", _px4_mode(6), Behaviour.EXTERNAL),
    ModeSpec("STABILIZED", _px4_mode(7), Behaviour.PILOT, manual=True, sticks="thrust"),
)


class Px4Stack(FlightStack):
    """PX4 multicopter behaviour (commander + mavlink_receiver as seen over MAVLink)."""

    autopilot_name = "px4"
    pilot_mode_name = "POSCTL"
    external_mode_name = "OFFBOARD"
    refusal = Result.TEMPORARILY_REJECTED

    def __init__(self, config: StackConfig | None = None, home_yaw_rad: float = 0.0) -> None:
        super().__init__(
            ParamStore(PX4_PARAMS, bytewise=True),
            PX4_MODES,
            "POSCTL",
            config or StackConfig(),
            home_yaw_rad,
        )

    def mode_from_px4(self, main: int, sub: int) -> ModeSpec | None:
        """Find the mode for a (main, sub) pair, as DO_SET_MODE and SET_MODE carry it."""
        for mode in self._modes.values():
            if mode.custom_mode == _px4_mode(main, sub):
                return mode
        return None

    def _stream_timeout_s(self) -> float:
        return self.params.get("COM_OF_LOSS_T")

    # -- sticks (Sticks, FlightTaskManualAltitude, FlightTaskManualPosition) ---------------

    def _rc_timeout_s(self) -> float:
        return self.params.get("COM_RC_LOSS_T")

    def _sticks(self, channels: tuple[int, ...] | None) -> tuple[float, float, float]:
        dz = self.params.get("MAN_DEADZONE")
        return tuple(  # type: ignore[return-value]
            rc.expo_deadzone(rc.px4_stick(self._channel(channels, i)), 0.6, dz)
            for i in (rc.ROLL, rc.PITCH, rc.YAW)
        )

    def _pilot_climb_rate_m_s(self, channels: tuple[int, ...] | None) -> float:
        return rc.px4_climb_rate_m_s(
            self._channel(channels, rc.THROTTLE),
            self.params.get("MAN_DEADZONE"),
            self.params.get("MPC_Z_VEL_MAX_UP"),
            self.params.get("MPC_Z_VEL_MAX_DN"),
        )

    def _pilot_thrust_ratio(self, channels: tuple[int, ...] | None) -> float:
        # MPC_THR_CURVE 0: the stick's middle is the hover thrust, its bottom the minimum (8 %).
        thr = rc.px4_stick(self._channel(channels, rc.THROTTLE))
        hover = self.params.get("MPC_THR_HOVER")
        out = hover + thr * (hover - 0.08) if thr < 0.0 else hover + thr * (1.0 - hover)
        return out / hover

    def _pilot_speed_m_s(self) -> float:
        return self.params.get("MPC_VEL_MANUAL")

    def _pilot_lean_max_rad(self) -> float:
        return math.radians(self.params.get("MPC_MAN_TILT_MAX"))

    def _pilot_yaw_rate_max_rad_s(self) -> float:
        return math.radians(self.params.get("MPC_MAN_Y_MAX"))

    def _position_gains(self) -> tuple[float, float]:
        return self.params.get("MPC_XY_P"), self.params.get("MPC_Z_P")

    def _throttle_stick(self, now_s: float) -> float | None:
        channels = self.rc_channels(now_s)
        pwm = self._channel(channels, rc.THROTTLE)
        return None if pwm is None else rc.px4_stick(pwm)

    def _offboard_available(self, now_s: float) -> bool:
        if self._last_sp_s is None or self._stream_start_s is None:
            return False
        if now_s - self._last_sp_s > self._stream_timeout_s():
            return False
        return now_s - self._stream_start_s >= self.config.offboard_min_stream_s

    def _mode_refusal(self, mode: ModeSpec, now_s: float, truth: BodyState) -> CommandResult | None:
        if mode.behaviour is Behaviour.EXTERNAL and not self._offboard_available(now_s):
            return CommandResult(
                Result.TEMPORARILY_REJECTED, "Switching to Offboard is currently not available"
            )
        if mode.sticks is not None and not self.rc_present(now_s):
            # mode_requirements: every stick mode needs manual control.
            return CommandResult(
                Result.TEMPORARILY_REJECTED, f"Switching to {mode.name} is not available: no RC"
            )
        if mode.behaviour is Behaviour.TAKEOFF and not self.armed:
            return CommandResult(Result.TEMPORARILY_REJECTED, "Takeoff denied: disarmed")
        return None

    def _arm_refusal(self, force: bool, now_s: float, truth: BodyState) -> CommandResult | None:
        base = super()._arm_refusal(force, now_s, truth)
        if base is not None:
            return base
        if self.in_external_mode and not self._offboard_available(now_s) and not force:
            return CommandResult(Result.TEMPORARILY_REJECTED, "Arming denied: offboard signal lost")
        thr = self._throttle_stick(now_s)
        if thr is not None and not force and self.mode.sticks is not None:
            # Commander::arm: climb-rate modes refuse a throttle above centre, the others
            # anything but a low throttle.
            if self.mode.sticks != "thrust" and thr > 0.2:
                return CommandResult(
                    Result.TEMPORARILY_REJECTED, "Arming denied: throttle above center"
                )
            if self.mode.sticks == "thrust" and thr >= -0.8:
                return CommandResult(Result.TEMPORARILY_REJECTED, "Arming denied: high throttle")
        return None

    def takeoff(self, params7: tuple[float, ...], now_s: float, truth: BodyState) -> CommandResult:
        """PX4: param7 is the AMSL altitude; NaN means MIS_TAKEOFF_ALT above home."""
        if not self.armed:
            return CommandResult(Result.TEMPORARILY_REJECTED, "Takeoff denied: disarmed")
        alt_amsl = params7[6]
        if math.isfinite(alt_amsl):
            rel_alt_m = alt_amsl - self.home_alt_amsl_m
        else:
            rel_alt_m = self.params.get("MIS_TAKEOFF_ALT")
        rel_alt_m = max(rel_alt_m, 1.0)
        self._takeoff_alt_ned_m = self.home_ned_m[2] - rel_alt_m
        result = self.request_mode(self._modes["AUTO.TAKEOFF"], now_s, truth)
        self._hold_pos = truth.pos_ned_m.copy()
        return result

    def _climb_speed_m_s(self) -> float:
        return self.params.get("MPC_TKO_SPEED")

    def _rtl_alt_m(self) -> float:
        return self.params.get("RTL_RETURN_ALT")

    def _land_speed_m_s(self, truth: BodyState) -> float:
        return self.params.get("MPC_LAND_SPEED")

    def _takeoff_done(self, now_s: float, truth: BodyState) -> None:
        super()._takeoff_done(now_s, truth)
        self._enter(self._modes["AUTO.LOITER"], now_s, truth, "takeoff complete")
        # Hold at the takeoff altitude (not where the climb happened to be when it ended).
        self._hold_pos = vec3(truth.pos_ned_m[0], truth.pos_ned_m[1], self._takeoff_alt_ned_m)

    def _land_mode(self) -> ModeSpec:
        return self._modes["AUTO.LAND"]

    def _rtl_mode(self) -> ModeSpec:
        return self._modes["AUTO.RTL"]

    def _hold_mode(self) -> ModeSpec:
        return self._modes["AUTO.LOITER"]

    def _setpoint(self, sp: SetpointMsg, now_s: float, truth: BodyState) -> bool:
        if sp.frame == Frame.LOCAL_NED:
            target = self._resolve(sp, truth, offset=False, body=False, now_s=now_s)
        elif sp.frame == Frame.BODY_NED:
            if sp.type_mask & _POS_IGNORE != _POS_IGNORE:
                return False  # PX4 takes only velocity/acceleration in BODY_NED.
            target = self._resolve(sp, truth, offset=False, body=True, now_s=now_s)
        else:
            return False  # Unsupported frame: not even proof of life.
        if target is None:
            return False
        self._note_stream(now_s)
        self._target = target
        return self.in_external_mode and self.armed

    def _check_failsafes(self, now_s: float, truth: BodyState) -> None:
        if self.mode.sticks is not None and self.armed:
            self._check_rc_loss(now_s, truth)
        if not self.in_external_mode:
            return
        if self._last_sp_s is not None and now_s - self._last_sp_s <= self._stream_timeout_s():
            return
        action = int(self.params.get("COM_OBL_RC_ACT"))
        self.texts.append((SEVERITY_CRITICAL, "Failsafe: offboard control lost"))
        self.events.append((now_s, "offboard loss failsafe"))
        # Failsafe::fromOffboardLossActParam: 0 Position, 1 Altitude, 2 Stabilized, 3 Return,
        # 4 Land, 5 Hold, 6 Terminate, 7 Disarm; the three stick modes need RC, without it
        # the manual-control-loss action NAV_RCL_ACT runs instead.
        if action in (0, 1, 2) and not self.rc_present(now_s):
            self._rc_loss_action(now_s, truth, "offboard loss without RC")
            return
        if action in (6, 7):
            self._terminate(now_s, truth, "offboard loss")
            return
        names = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "AUTO.RTL", 4: "AUTO.LAND"}
        self._enter(self._modes[names.get(action, "AUTO.LOITER")], now_s, truth, "offboard loss")

    def _terminate(self, now_s: float, truth: BodyState, why: str) -> None:
        self._enter(self._hold_mode(), now_s, truth, why)
        self._motors_killed = True
        self._disarm(now_s, f"{why}: terminated")

    def _rc_loss_action(self, now_s: float, truth: BodyState, why: str) -> None:
        """NAV_RCL_ACT: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm."""
        action = int(self.params.get("NAV_RCL_ACT"))
        if action in (5, 6):
            self._terminate(now_s, truth, why)
            return
        names = {1: "AUTO.LOITER", 2: "AUTO.RTL", 3: "AUTO.LAND"}
        self._enter(self._modes[names.get(action, "AUTO.RTL")], now_s, truth, why)

    def _check_rc_loss(self, now_s: float, truth: BodyState) -> None:
        """A stick mode that loses its RC for COM_RC_LOSS_T runs NAV_RCL_ACT."""
        if self.rc_present(now_s):
            self._rc_lost_since_s = None
            return
        if self._rc_lost_since_s is None:
            self._rc_lost_since_s = now_s
        if now_s - self._rc_lost_since_s >= self.params.get("COM_RC_LOSS_T"):
            self._rc_lost_since_s = None
            self.texts.append((SEVERITY_CRITICAL, "Failsafe: manual control lost"))
            self.events.append((now_s, "manual control loss failsafe"))
            self._rc_loss_action(now_s, truth, "manual control lost")

    def _auto_disarm_limit_s(self, truth: BodyState) -> float:
        if self.mode.behaviour is Behaviour.TAKEOFF:
            return 0.0
        name = "COM_DISARM_LAND" if self._has_flown else "COM_DISARM_PRFLT"
        return self.params.get(name)

    def base_mode(self) -> int:
        """PX4 also sets AUTO_ENABLED in AUTO modes and OFFBOARD."""
        flags = super().base_mode()
        if self.mode.name.startswith("AUTO") or self.mode.name == "OFFBOARD":
            flags |= 4
        return flags


ARDUCOPTER_MODES: tuple[ModeSpec, ...] = (
    ModeSpec("STABILIZE", 0, Behaviour.PILOT, manual=True, sticks="thrust"),
    ModeSpec("ALT_HOLD", 2, Behaviour.PILOT, manual=True, sticks="altitude"),
    ModeSpec("GUIDED", 4, Behaviour.EXTERNAL),
    ModeSpec("LOITER", 5, Behaviour.PILOT, manual=True, sticks="position"),
    ModeSpec("RTL", 6, Behaviour.RTL, armable=False),
    ModeSpec("LAND", 9, Behaviour.LAND, armable=False),
    ModeSpec("POSHOLD", 16, Behaviour.PILOT, manual=True, sticks="position"),
    # ModeBrake: stops with the position controller and holds a zero climb rate; it reads no
    # stick and leaves by itself only after a Solo pause-button timeout (not modelled).
    ModeSpec("BRAKE", 17, Behaviour.HOLD, armable=False),
)

# Modes in which MAV_CMD_NAV_TAKEOFF starts a climb (Mode::has_user_takeoff).
_ARDU_TAKEOFF_MODES = ("GUIDED", "LOITER", "POSHOLD")


class ArduCopterStack(FlightStack):
    """ArduCopter behaviour (GCS_MAVLink_Copter + ModeGuided as seen over MAVLink)."""

    autopilot_name = "ardupilot"
    pilot_mode_name = "LOITER"
    external_mode_name = "GUIDED"
    refusal = Result.FAILED

    def __init__(self, config: StackConfig | None = None, home_yaw_rad: float = 0.0) -> None:
        super().__init__(
            ParamStore(ARDUPILOT_PARAMS, bytewise=False),
            ARDUCOPTER_MODES,
            "STABILIZE",
            config or StackConfig(),
            home_yaw_rad,
        )
        # ArduCopter's ap.auto_armed: set by a takeoff; until then GUIDED keeps the vehicle down.
        self._auto_armed = False
        # The mode a user takeoff runs in (a mode change or a new GUIDED target ends it).
        self._taking_off_in: str | None = None
        self._guided_timed_out = False

    def mode_from_number(self, number: int) -> ModeSpec | None:
        """Find the mode for a custom_mode number."""
        for mode in self._modes.values():
            if mode.custom_mode == number:
                return mode
        return None

    def _prearm_text(self, reason: str) -> str:
        return f"PreArm: {reason}"

    def _disarm_denied_text(self) -> str:
        return "Disarm: vehicle is flying"

    def _arm_refusal(self, force: bool, now_s: float, truth: BodyState) -> CommandResult | None:
        base = super()._arm_refusal(force, now_s, truth)
        if base is not None:
            return base
        if not self.mode.armable:
            return CommandResult(Result.FAILED, "Arm: Mode not armable")
        channels = self.rc_channels(now_s)
        if channels is not None and not force:
            # AP_Arming::rc_arm_checks, in every mode: roll, pitch and yaw neutral and the
            # throttle at its bottom (control value 0).
            for name, index in (("Roll", rc.ROLL), ("Pitch", rc.PITCH), ("Yaw", rc.YAW)):
                if rc.ardu_angle_stick(self._channel(channels, index)) != 0.0:
                    return CommandResult(
                        Result.FAILED, f"Arm: {name} (RC{index + 1}) is not neutral"
                    )
            throttle = self._channel(channels, rc.THROTTLE)
            if throttle is not None and rc.ardu_throttle_control(throttle) > 0.0:
                return CommandResult(Result.FAILED, "Arm: Throttle (RC3) is not neutral")
        return None

    # -- sticks (Copter::get_pilot_desired_climb_rate, AC_Loiter) --------------------------

    def _rc_timeout_s(self) -> float:
        return self.params.get("RC_OVERRIDE_TIME")

    def _accepts_rc_override(self, source_system: int) -> bool:
        # GCS_MAVLINK::handle_rc_channels_override: only from our ground station.
        return source_system == int(self.params.get("SYSID_MYGCS"))

    def _sticks(self, channels: tuple[int, ...] | None) -> tuple[float, float, float]:
        return tuple(  # type: ignore[return-value]
            rc.ardu_angle_stick(self._channel(channels, i)) for i in (rc.ROLL, rc.PITCH, rc.YAW)
        )

    def _pilot_climb_rate_m_s(self, channels: tuple[int, ...] | None) -> float:
        return rc.ardu_climb_rate_m_s(
            self._channel(channels, rc.THROTTLE),
            self.params.get("THR_DZ"),
            self.params.get("PILOT_SPEED_UP"),
            self.params.get("PILOT_SPEED_DN"),
        )

    def _pilot_thrust_ratio(self, channels: tuple[int, ...] | None) -> float:
        # Mode::get_pilot_desired_throttle: mid-stick is the hover throttle, through an expo.
        control = rc.ardu_throttle_unit(self._channel(channels, rc.THROTTLE)) * 1000.0
        mid = rc.ardu_throttle_mid()
        if control < mid:
            thr_in = control * 0.5 / mid
        else:
            thr_in = 0.5 + (control - mid) * 0.5 / (1000.0 - mid)
        hover = self.params.get("MOT_THST_HOVER")
        expo = min(max(-(hover - 0.5) / 0.375, -0.5), 1.0)
        out = thr_in * (1.0 - expo) + expo * thr_in**3
        return out / hover

    def _pilot_speed_m_s(self) -> float:
        return self.params.get("LOIT_SPEED") / 100.0

    def _pilot_lean_max_rad(self) -> float:
        return math.radians(self.params.get("ANGLE_MAX") / 100.0)

    def _pilot_yaw_rate_max_rad_s(self) -> float:
        return math.radians(self.params.get("PILOT_Y_RATE"))

    def _position_gains(self) -> tuple[float, float]:
        return self.params.get("PSC_POSXY_P"), self.params.get("PSC_POSZ_P")

    def _position_target(self, target: ExternalTarget, now_s: float) -> FloatArray:
        # AC_PosControl::input_pos_vel_accel_NE_m advances the guided position target with the
        # velocity target every loop (update_pos_vel_accel_xy), until GUID_TIMEOUT zeroes it.
        assert target.pos_ned_m is not None
        if target.vel_ned_m_s is None:
            return target.pos_ned_m
        return target.pos_ned_m + target.vel_ned_m_s * (now_s - target.rx_s)

    def arm(self, force: bool, now_s: float, truth: BodyState) -> CommandResult:
        """Arming resets auto_armed: the vehicle waits for a takeoff command."""
        was_armed = self.armed
        result = super().arm(force, now_s, truth)
        if result.result is Result.ACCEPTED and not was_armed:
            self._auto_armed = not truth.on_ground
        return result

    def _on_enter_external(self, now_s: float, truth: BodyState) -> None:
        # Entering GUIDED starts position hold at the current point (no inherited target).
        self._target = None

    def takeoff(self, params7: tuple[float, ...], now_s: float, truth: BodyState) -> CommandResult:
        """ArduCopter: armed, landed, takeoff-capable mode; param7 is the altitude above home."""
        if not self.armed:
            return CommandResult(Result.FAILED, "Takeoff: not armed")
        if not truth.on_ground:
            return CommandResult(Result.FAILED, "Takeoff: already flying")
        if self.mode.name not in _ARDU_TAKEOFF_MODES:
            return CommandResult(Result.FAILED, f"Takeoff: not supported in {self.mode.name}")
        rel_alt_m = params7[6] if math.isfinite(params7[6]) else 0.0
        if rel_alt_m <= 0.0:
            return CommandResult(Result.FAILED, "Takeoff: altitude must be positive")
        self._takeoff_alt_ned_m = self.home_ned_m[2] - rel_alt_m
        self._auto_armed = True
        self._taking_off_in = self.mode.name
        self._target = None
        self._hold_pos = truth.pos_ned_m.copy()
        self.events.append((now_s, f"takeoff to {rel_alt_m:.1f} m"))
        return CommandResult(Result.ACCEPTED)

    def _climb_speed_m_s(self) -> float:
        return self.params.get("WPNAV_SPEED_UP") / 100.0

    def _rtl_alt_m(self) -> float:
        return self.params.get("RTL_ALT") / 100.0

    def _land_speed_m_s(self, truth: BodyState) -> float:
        height_m = self.home_ned_m[2] - truth.pos_ned_m[2]
        if height_m > self.params.get("LAND_ALT_LOW") / 100.0:
            return self.params.get("WPNAV_SPEED_DN") / 100.0
        return self.params.get("LAND_SPEED") / 100.0

    def _land_mode(self) -> ModeSpec:
        return self._modes["LAND"]

    def _rtl_mode(self) -> ModeSpec:
        return self._modes["RTL"]

    def _hold_mode(self) -> ModeSpec:
        return self._modes["LOITER"]

    def _hold_demand(self, now_s: float, truth: BodyState) -> Demand:
        """BRAKE: the velocity target decays to zero as ArduCopter shapes it; others: hold.

        ``ModeBrake::run`` (ArduCopter/mode_brake.cpp) calls
        ``AC_PosControl::input_vel_accel_NE_cm`` with a zero velocity, which shapes the target
        with ``shape_vel_accel_xy`` (AP_Math/control.cpp): a sqrt controller of gain
        KPa = jerk / accel = ``PSC_JERK_XY`` / ``BRAKE_MODE_DECEL_RATE`` (5 / 7.5 m/s^2 = 0.67 /s),
        linear below jerk / KPa^2 (11 m/s). So BRAKE's *high* acceleration limit makes its stop
        slow: the target decays as exp(-KPa t) and the vehicle goes about 1.5 s of its speed
        (measured on ArduCopter 4.7 SITL: 1.9 m/s halving each second). The airframe's 0.5 s
        response already stands for GUIDED's shaping (5 / ``WPNAV_ACCEL`` 2.5 = 2 /s), so the
        demand decays with the difference of the two time constants. Climb rate zero
        (``set_pos_target_U_from_climb_rate_cm(0)``), yaw rate zero.
        """
        if self.mode.name != "BRAKE" or truth.on_ground or self._hold_pos is not None:
            return super()._hold_demand(now_s, truth)
        if self._brake_from is None:
            self._brake_from = (now_s, truth.vel_ned_m_s[:2].copy())
        t0, v0 = self._brake_from
        shaping_tau_s = BRAKE_MODE_DECEL_RATE_M_S2 / self.params.get("PSC_JERK_XY")
        tau_s = max(shaping_tau_s - GUIDED_SHAPING_TAU_S, 0.05)
        vel_xy = v0 * math.exp(-(now_s - t0) / tau_s)
        if float(np.linalg.norm(vel_xy)) < 0.05 and float(np.linalg.norm(truth.vel_ned_m_s)) < 0.1:
            self._hold_pos = truth.pos_ned_m.copy()
            return super()._hold_demand(now_s, truth)
        return Demand(vec3(vel_xy[0], vel_xy[1], 0.0), 0.0, True)

    def _setpoint(self, sp: SetpointMsg, now_s: float, truth: BodyState) -> bool:
        if not self.in_external_mode:
            return False  # ArduCopter drops setpoints outside GUIDED.
        if sp.frame not in (
            Frame.LOCAL_NED,
            Frame.LOCAL_OFFSET_NED,
            Frame.BODY_NED,
            Frame.BODY_OFFSET_NED,
        ):
            self._stop_here(now_s, truth, "invalid frame")
            return False
        body = sp.frame in (Frame.BODY_NED, Frame.BODY_OFFSET_NED)
        offset = sp.frame != Frame.LOCAL_NED
        target = self._resolve(sp, truth, offset=offset, body=body, now_s=now_s)
        if target is None:
            self._stop_here(now_s, truth, "invalid type mask")
            return False
        self._target = target
        self._taking_off_in = None  # A new target replaces a takeoff in progress.
        self._guided_timed_out = False
        return self.armed and (self._auto_armed or not truth.on_ground)

    def _stop_here(self, now_s: float, truth: BodyState, why: str) -> None:
        """ModeGuided::init(true): hold position at the stopping point."""
        vel = truth.vel_ned_m_s
        speed = float(np.linalg.norm(vel))
        stop_at = truth.pos_ned_m + vel * (speed / (2.0 * self.config.stop_decel_m_s2))
        self._target = ExternalTarget(stop_at, None, None, None, now_s)
        self._taking_off_in = None
        self.events.append((now_s, f"guided stop: {why}"))

    def _check_failsafes(self, now_s: float, truth: BodyState) -> None:
        target = self._target
        if not self.in_external_mode or target is None or target.vel_ned_m_s is None:
            return
        timeout_s = self.params.get("GUID_TIMEOUT")
        if not self._guided_timed_out and now_s - target.rx_s > timeout_s:
            # Velocity and yaw rate go to zero; the vehicle stays in GUIDED and brakes. A
            # position target stays where the velocity had advanced it (ModeGuided::
            # posvelaccel_control_run), so the vehicle returns to that point.
            pos = None
            if target.pos_ned_m is not None:
                pos = target.pos_ned_m + target.vel_ned_m_s * timeout_s
            self._target = ExternalTarget(pos, np.zeros(3), None, 0.0, target.rx_s)
            self._guided_timed_out = True
            self.events.append((now_s, "guided timeout: velocity zeroed"))

    def _external_demand(self, now_s: float, truth: BodyState) -> Demand:
        if truth.on_ground:
            target = self._target
            climbing = (
                target is not None and target.vel_ned_m_s is not None and target.vel_ned_m_s[2] < 0
            )
            if not self._auto_armed or not climbing:
                return Demand(np.zeros(3), 0.0, True)  # Motors at idle on the ground.
        return super()._external_demand(now_s, truth)

    def _takeoff_done(self, now_s: float, truth: BodyState) -> None:
        super()._takeoff_done(now_s, truth)
        self._taking_off_in = None
        # Hold at the takeoff altitude, in GUIDED (as a position target) and in LOITER/POSHOLD.
        hold = vec3(truth.pos_ned_m[0], truth.pos_ned_m[1], self._takeoff_alt_ned_m)
        self._target = ExternalTarget(hold, None, None, None, now_s)
        self._hold_pos = hold.copy()

    def demand(self, now_s: float, truth: BodyState) -> Demand:
        """Run a user takeoff in the mode it started in (GUIDED, LOITER or POSHOLD)."""
        if self._taking_off_in is not None:
            if self.armed and self.mode.name == self._taking_off_in:
                if not truth.on_ground:
                    self._has_flown = True
                return self._takeoff_demand(now_s, truth)
            self._taking_off_in = None
        return super().demand(now_s, truth)

    def _free_yaw_rate(self, vel_ned_m_s: FloatArray, truth: BodyState) -> float:
        # WP_YAW_BEHAVIOR != 0 (default 2): look ahead along the velocity once faster than 1 m/s;
        # 0 never changes the heading.
        speed_xy = float(np.hypot(vel_ned_m_s[0], vel_ned_m_s[1]))
        if speed_xy > 1.0 and int(self.params.get("WP_YAW_BEHAVIOR")) != 0:
            self._yaw_hold_rad = math.atan2(vel_ned_m_s[1], vel_ned_m_s[0])
        return self._yaw_rate_to(self._yaw_hold_rad, truth)

    def _auto_disarm_limit_s(self, truth: BodyState) -> float:
        if self.mode.behaviour in (Behaviour.LAND, Behaviour.RTL) and self._has_flown:
            return self.config.land_detect_s  # LAND disarms at touchdown.
        return self.params.get("DISARM_DELAY")

    def base_mode(self) -> int:
        """ArduCopter: CUSTOM_MODE, STABILIZE, plus GUIDED_ENABLED in GUIDED/RTL/LAND."""
        flags = 1 | 16 | (128 if self.armed else 0)
        if self.mode.behaviour is not Behaviour.HOLD:
            flags |= 8
        if self.mode.manual:
            flags |= 64
        return flags


def make_stack(
    autopilot: str, config: StackConfig | None = None, home_yaw_rad: float = 0.0
) -> FlightStack:
    """Build the flight stack of ``autopilot`` (``px4`` or ``ardupilot``)."""
    if autopilot == "px4":
        return Px4Stack(config, home_yaw_rad)
    if autopilot == "ardupilot":
        return ArduCopterStack(config, home_yaw_rad)
    raise ValueError(f"unknown autopilot personality {autopilot!r} (expected px4 or ardupilot)")
