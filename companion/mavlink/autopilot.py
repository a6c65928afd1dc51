"""The autopilots we support, and which one a vehicle is.

`flavour_for` picks the flavour (`companion.mavlink.flavour`) of the autopilot id in the
vehicle's heartbeat: `companion.mavlink.px4` or `companion.mavlink.ardupilot`.
"""

from __future__ import annotations

from companion.errors import LinkError
from companion.mavlink.ardupilot import ARDUPILOT
from companion.mavlink.events import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4
from companion.mavlink.flavour import AutopilotName, Flavour
from companion.mavlink.px4 import PX4


def flavour_for(mav_autopilot: int) -> Flavour:
    """Return the flavour of an autopilot id (12 = PX4, 3 = ArduPilot).

    Raises:
        LinkError: the autopilot is neither.
    """
    if mav_autopilot == MAV_AUTOPILOT_PX4:
        return PX4
    if mav_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    raise LinkError(f"unsupported autopilot id {mav_autopilot} (expected 12 PX4 or 3 ArduPilot)")


def flavour_by_name(name: AutopilotName) -> Flavour:
    """Return the flavour called ``name``."""
    return flavour_for(MAV_AUTOPILOT_PX4 if name == "px4" else MAV_AUTOPILOT_ARDUPILOTMEGA)
