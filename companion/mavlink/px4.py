"""PX4: modes live in HEARTBEAT custom_mode, main mode in bits 16-23, sub mode in bits 24-31."""

from __future__ import annotations

from companion.mavlink.events import MAV_AUTOPILOT_PX4
from companion.mavlink.flavour import Flavour, ModeNumbers

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

AUTO_READY = 1
AUTO_TAKEOFF = 2
AUTO_LOITER = 3
AUTO_MISSION = 4
AUTO_RTL = 5
AUTO_LAND = 6

_MAIN_NAMES = {
    MAIN_MANUAL: "MANUAL",
    MAIN_ALTCTL: "ALTCTL",
    MAIN_POSCTL: "POSCTL",
    MAIN_AUTO: "AUTO",
    MAIN_ACRO: "ACRO",
    MAIN_OFFBOARD: "OFFBOARD",
    MAIN_STABILIZED: "STABILIZED",
}
_AUTO_NAMES = {
    AUTO_READY: "READY",
    AUTO_TAKEOFF: "TAKEOFF",
    AUTO_LOITER: "LOITER",
    AUTO_MISSION: "MISSION",
    AUTO_RTL: "RTL",
    AUTO_LAND: "LAND",
}


def custom_mode(main: int, sub: int = 0) -> int:
    """Encode a PX4 main/sub mode into HEARTBEAT custom_mode (OFFBOARD = 0x60000)."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def mode_of(custom: int) -> ModeNumbers:
    """Decode HEARTBEAT custom_mode; the sub mode only counts in AUTO."""
    main = (custom >> 16) & 0xFF
    sub = (custom >> 24) & 0xFF
    return ModeNumbers(main, sub if main == MAIN_AUTO else 0)


def mode_name(custom: int) -> str:
    """Human name of a custom_mode, e.g. ``OFFBOARD`` or ``AUTO.LOITER``."""
    m = mode_of(custom)
    main = _MAIN_NAMES.get(m.main, f"MAIN{m.main}")
    if m.main == MAIN_AUTO:
        return f"{main}.{_AUTO_NAMES.get(m.sub, f'SUB{m.sub}')}"
    return main


# Autonomous modes a safe action may command: Hold (AUTO.LOITER) brakes to a stop point and
# holds it whatever the sticks do (navigator Loiter::set_loiter_position).
SAFE_MODES = {
    "AUTO.LOITER": ModeNumbers(MAIN_AUTO, AUTO_LOITER),
    "AUTO.LAND": ModeNumbers(MAIN_AUTO, AUTO_LAND),
    "AUTO.RTL": ModeNumbers(MAIN_AUTO, AUTO_RTL),
}
STICK_MODES = frozenset({"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED"})

PX4 = Flavour(
    name="px4",
    mav_autopilot=MAV_AUTOPILOT_PX4,
    guided=ModeNumbers(MAIN_OFFBOARD),
    actions={
        "hold": SAFE_MODES["AUTO.LOITER"],
        "land": SAFE_MODES["AUTO.LAND"],
        "rtl": SAFE_MODES["AUTO.RTL"],
    },
    # PX4 refuses OFFBOARD without a setpoint stream; > 1 s of it in practice (MAVLINK.md).
    prestream_s=1.2,
    takeoff_by_command=False,
    mode_of=mode_of,
    mode_name=mode_name,
    safe_modes=SAFE_MODES,
    stick_modes=STICK_MODES,
)
