"""ArduCopter: HEARTBEAT custom_mode is the flight-mode number itself."""

from __future__ import annotations

from companion.mavlink.events import MAV_AUTOPILOT_ARDUPILOTMEGA
from companion.mavlink.flavour import Flavour, ModeNumbers

STABILIZE = 0
ALT_HOLD = 2
AUTO = 3
GUIDED = 4
LOITER = 5
RTL = 6
LAND = 9
POSHOLD = 16
BRAKE = 17
AVOID_ADSB = 19

_NAMES = {
    STABILIZE: "STABILIZE",
    ALT_HOLD: "ALT_HOLD",
    AUTO: "AUTO",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    LAND: "LAND",
    POSHOLD: "POSHOLD",
    BRAKE: "BRAKE",
    AVOID_ADSB: "AVOID_ADSB",
}


def mode_of(custom: int) -> ModeNumbers:
    """Decode HEARTBEAT custom_mode."""
    return ModeNumbers(custom)


def mode_name(custom: int) -> str:
    """Human name of a custom_mode, e.g. ``GUIDED``."""
    return _NAMES.get(custom, f"MODE{custom}")


# Autonomous modes a safe action may command. BRAKE (ModeBrake) stops with the position
# controller and holds a zero climb rate; it reads no stick and leaves by itself only on a Solo
# pause-button timeout. LOITER is NOT one: it flies the sticks, and an idle throttle stick put a
# real ArduCopter SITL into the ground from 2.7 m.
SAFE_MODES = {"BRAKE": ModeNumbers(BRAKE), "LAND": ModeNumbers(LAND), "RTL": ModeNumbers(RTL)}
STICK_MODES = frozenset({"STABILIZE", "ACRO", "ALT_HOLD", "LOITER", "POSHOLD", "DRIFT", "SPORT"})

ARDUPILOT = Flavour(
    name="ardupilot",
    mav_autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    guided=ModeNumbers(GUIDED),
    actions={"hold": SAFE_MODES["BRAKE"], "land": SAFE_MODES["LAND"], "rtl": SAFE_MODES["RTL"]},
    prestream_s=0.0,
    takeoff_by_command=True,
    mode_of=mode_of,
    mode_name=mode_name,
    safe_modes=SAFE_MODES,
    stick_modes=STICK_MODES,
)
