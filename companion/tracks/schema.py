"""The obstacle-track schema, version 1: the typed definition behind ``docs/tracks.schema.json``.

A track is one tracked object at one instant, modelled on ROS ``derived_object_msgs/Object``
(id, pose, twist, shape, classification) and MAVLink ``ADSB_VEHICLE`` (ICAO id, lat/lon/alt,
velocity, emitter type). On the wire it is a JSON object (see `companion.tracks.codec`)::

    {"v": 1, "id": "intruder-7", "source": "radar1", "stamp_utc_ns": 1765652400123456789,
     "frame": "local_ned", "origin": "home", "pos_ned_m": [12.0, -3.5, -20.0],
     "vel_ned_m_s": [1.0, 0.0, 0.0], "radius_m": 1.5,
     "pos_cov_ned_m2": [0.04, 0.04, 0.09], "class": "uav"}

or, geodetic (``frame: "wgs84"``), ``lat_deg``/``lon_deg``/``alt_m`` instead of
``origin``/``pos_ned_m``. Velocity is always NED (m/s); it may be omitted, the track table then
estimates it from successive positions. ``pos_cov_ned_m2`` is the position covariance, either its
diagonal (3 variances) or the full row-major 3x3 matrix (9 numbers), m^2; the table inflates the
radius by a configured number of standard deviations. Keys starting ``x_`` are extensions and are
ignored; any other unknown key is rejected (it is most likely a typo of a real one).

Everything here is pure data: no I/O, no clocks.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Final

__all__ = [
    "ID_PATTERN",
    "MAX_ABS_ALT_M",
    "MAX_ABS_POS_M",
    "MAX_PAYLOAD_BYTES",
    "MAX_RADIUS_M",
    "MAX_SPEED_M_S",
    "MAX_VARIANCE_M2",
    "SCHEMA_VERSION",
    "Frame",
    "LocalNed",
    "Position",
    "Reject",
    "Track",
    "Vec3",
    "Wgs84",
]

SCHEMA_VERSION: Final = 1
"""The ``v`` field of every payload; also the ``@v1`` chunk of every key expression."""

ID_PATTERN: Final = r"^[A-Za-z0-9_.-]{1,64}$"
"""Track ids, source names, vehicle ids and origin names: safe as a Zenoh key chunk."""

MAX_PAYLOAD_BYTES: Final = 4096
"""Default payload size limit; a v1 track is about 250 bytes."""

# "Absurd value" limits: generous for anything a multirotor companion meets, small enough that
# squaring them in the controller cannot overflow or lose all precision.
MAX_ABS_POS_M: Final = 100_000.0
MAX_ABS_ALT_M: Final = 100_000.0
MAX_SPEED_M_S: Final = 400.0
MAX_RADIUS_M: Final = 1_000.0
MAX_VARIANCE_M2: Final = 1.0e6

Vec3 = tuple[float, float, float]


class Frame(StrEnum):
    """The frame a track's position is given in."""

    LOCAL_NED = "local_ned"
    """North-East-Down metres relative to a named origin (``origin``)."""
    WGS84 = "wgs84"
    """Geodetic latitude/longitude (degrees) and altitude (metres, positive up)."""


@dataclass(frozen=True, slots=True)
class LocalNed:
    """A position in a local NED frame.

    Attributes:
        origin: Name of the frame's origin (e.g. ``home``); must match the receiver's.
        pos_ned_m: North, East, Down, metres.
    """

    origin: str
    pos_ned_m: Vec3


@dataclass(frozen=True, slots=True)
class Wgs84:
    """A geodetic position.

    Attributes:
        lat_deg: Geodetic latitude, degrees, [-90, 90].
        lon_deg: Longitude, degrees, [-180, 180].
        alt_m: Altitude, metres, positive up, in the same datum as the vehicle's origin
            (WGS84 ellipsoidal height recommended).
    """

    lat_deg: float
    lon_deg: float
    alt_m: float


Position = LocalNed | Wgs84


@dataclass(frozen=True, slots=True)
class Track:
    """One tracked object at one instant (schema v1), SI units.

    Attributes:
        id: Track id, unique within its source (``ID_PATTERN``).
        source: Producer name (a radar, a fleet member, a simulator), ``ID_PATTERN``.
        stamp_utc_ns: Measurement time, producer's UTC clock, nanoseconds since the Unix epoch.
        position: Where the object's centre is, in its frame.
        radius_m: Radius of a sphere enclosing the object, metres, > 0.
        vel_ned_m_s: Velocity in NED, m/s, or None (the table estimates it).
        pos_cov_ned_m2: Position covariance, row-major 3x3 (9 values), m^2, or None.
        object_class: Free classification label (``uav``, ``aircraft``, ``bird``...), or None.
    """

    id: str
    source: str
    stamp_utc_ns: int
    position: Position
    radius_m: float
    vel_ned_m_s: Vec3 | None = None
    pos_cov_ned_m2: tuple[float, ...] | None = None
    object_class: str | None = None

    @property
    def frame(self) -> Frame:
        """The frame of `position`."""
        return Frame.LOCAL_NED if isinstance(self.position, LocalNed) else Frame.WGS84


class Reject(StrEnum):
    """Why a payload or a track was dropped; each has its own counter (``rejected.<value>``)."""

    # Payload-level (decoder).
    OVERSIZE = "oversize"
    NOT_JSON = "not_json"
    NOT_OBJECT = "not_object"
    UNKNOWN_VERSION = "unknown_version"
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    WRONG_TYPE = "wrong_type"
    NOT_FINITE = "not_finite"
    OUT_OF_RANGE = "out_of_range"
    BAD_ID = "bad_id"
    BAD_COVARIANCE = "bad_covariance"
    # Transport-level (key expression vs payload).
    BAD_KEY = "bad_key"
    KEY_MISMATCH = "key_mismatch"
    # Table-level: who may publish.
    SOURCE_NOT_ALLOWED = "source_not_allowed"
    VEHICLE_NOT_ALLOWED = "vehicle_not_allowed"
    # Table-level: plausibility (values the schema allows but this deployment does not expect).
    IMPLAUSIBLE_RADIUS = "implausible_radius"
    IMPLAUSIBLE_SPEED = "implausible_speed"
    # Table-level.
    ORIGIN_MISMATCH = "origin_mismatch"
    NO_GEO_ORIGIN = "no_geo_origin"
    FUTURE = "future"
    STALE = "stale"
    OUT_OF_ORDER = "out_of_order"
    TABLE_FULL = "table_full"
    SOURCE_QUOTA = "source_quota"
