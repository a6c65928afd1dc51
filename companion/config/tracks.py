"""The ``zenoh:`` and ``tracks:`` config sections (obstacle tracks over Zenoh, issue 5).

Example (every key optional; these are the defaults unless marked)::

    zenoh:
      mode: peer                 # peer (no router needed) | client (to a router) | router
      listen_endpoints: []       # e.g. ["tcp/127.0.0.1:7447"]
      connect_endpoints: []      # e.g. ["tcp/192.168.1.10:7447"]
      multicast_scouting: true   # discover peers on the LAN; turn off with explicit endpoints
      config_file: null          # full Zenoh JSON5 config (TLS, auth, ACL); keys set above win
      max_message_bytes: 65536   # Zenoh's reassembly limit (its default is 1 GiB); always applied
      shared_memory: false       # Zenoh shared memory would bypass that limit on one host
    tracks:
      key_prefix: blf            # keys: <prefix>/@v1/obstacles/<source>/<id>
      local_origin: home         # local_ned tracks must name this origin
      geo_origin: null           # {lat_deg, lon_deg, alt_m} for wgs84 tracks, else from vehicle
      max_age_s: 1.0             # expiry, receiver monotonic time
      future_tolerance_s: 0.5
      max_latency_s: 2.0
      max_tracks: 64
      covariance_sigmas: 3.0
      required_sources: []       # e.g. [radar1]: the daemon treats silence as stale input
      source_timeout_s: 1.0
      max_payload_bytes: 4096    # also enforced inside Zenoh (a low-pass filter on our keys)
      max_pending: 4096          # bounded hand-over Zenoh thread -> asyncio (distinct keys)
      max_pending_bytes: 1048576 # ... and its bytes
      allowed_sources: []        # obstacle sources accepted (empty: any), e.g. [radar1, sim]
      allowed_vehicles: []       # vehicle ids whose state tracks are accepted (empty: any)
      max_tracks_per_source: 32  # a source beyond it displaces only its own farthest track
      max_radius_m: 100.0        # plausibility, after covariance inflation
      max_speed_m_s: 100.0       # plausibility of a reported velocity
      max_sources: 256           # last-heard sources remembered (required ones always)
      source_forget_s: 60.0      # a source silent this long is forgotten
      log_interval_s: 5.0        # rate limit of bad-payload warnings, per reason
      publish:
        vehicle_id: uav1
        radius_m: 0.5
        state_rate_hz: 10.0
        telemetry_rate_hz: 1.0
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, FilePath, model_validator

from companion.config import Strict
from companion.geodesy import GeoOrigin
from companion.tracks.keys import PREFIX_PATTERN, KeySpace
from companion.tracks.schema import ID_PATTERN, MAX_RADIUS_M, MAX_SPEED_M_S
from companion.tracks.table import TableParams

__all__ = ["GeoOriginConfig", "PublishConfig", "TracksConfig", "ZenohConfig"]

# A Zenoh locator: <protocol>/<address>[#metadata], e.g. tcp/127.0.0.1:7447, tls/host:7447.
Endpoint = Annotated[str, Field(pattern=r"^[a-z][a-z0-9-]*/\S+$", max_length=256)]
Ident = Annotated[str, Field(pattern=ID_PATTERN)]


class ZenohConfig(Strict):
    """How to open the Zenoh session.

    Attributes:
        mode: ``peer`` (default; talks to other peers directly, needs no router), ``client``
            (through a router given in ``connect_endpoints``) or ``router``.
        listen_endpoints: Locators to listen on (``tcp/127.0.0.1:7447``); empty (default): no
            listener at all, rather than Zenoh's default of every interface.
        connect_endpoints: Locators to connect to.
        multicast_scouting: Discover peers/routers by UDP multicast.
        config_file: A full Zenoh JSON5 config (TLS, authentication, access control, as Zenoh
            documents them). Fields of this section that are set explicitly override it.
        max_message_bytes: Largest message Zenoh reassembles
            (``transport/link/rx/max_message_size``; Zenoh's default is 1 GiB): bigger ones are
            dropped by Zenoh before anything is handed to us. Always applied.
        shared_memory: Zenoh's shared-memory transport (``transport/shared_memory/enabled``).
            Off by default and always applied: on one host it carries large payloads around
            the message-size limit, and tracks are small.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen_endpoints: tuple[Endpoint, ...] = ()
    connect_endpoints: tuple[Endpoint, ...] = ()
    multicast_scouting: bool = True
    config_file: FilePath | None = None
    max_message_bytes: int = Field(default=65_536, ge=4096, le=2**30)
    shared_memory: bool = False

    def overrides(self) -> dict[str, object]:
        """Zenoh config keys (``a/b/c`` paths) to apply on top of ``config_file``.

        Without a config file every key is applied; with one, only the fields set explicitly
        in our YAML, so the file keeps control of everything we leave unsaid.
        """
        explicit = self.model_fields_set
        base = self.config_file is None
        out: dict[str, object] = {}
        if base or "mode" in explicit:
            out["mode"] = self.mode
        if base or "listen_endpoints" in explicit:
            # Always explicit: an empty list means no listener. Zenoh's own default for a peer
            # is tcp/[::]:0, every interface, which flight software must not open unasked.
            out["listen/endpoints"] = list(self.listen_endpoints)
        if (base and self.connect_endpoints) or "connect_endpoints" in explicit:
            out["connect/endpoints"] = list(self.connect_endpoints)
        if base or "multicast_scouting" in explicit:
            out["scouting/multicast/enabled"] = self.multicast_scouting
        # Resource limits, whatever the file says: measured, a 1 GiB reassembly limit and
        # shared memory let one peer make us buffer payloads of any size.
        out["transport/link/rx/max_message_size"] = self.max_message_bytes
        out["transport/shared_memory/enabled"] = self.shared_memory
        return out


class GeoOriginConfig(Strict):
    """A fixed geodetic origin of the local NED frame (else the daemon takes the vehicle's)."""

    lat_deg: float = Field(ge=-90, le=90)
    lon_deg: float = Field(ge=-180, le=180)
    alt_m: float = Field(ge=-1000, le=100_000)

    def build(self) -> GeoOrigin:
        """Return the pure value."""
        return GeoOrigin(self.lat_deg, self.lon_deg, self.alt_m)


class PublishConfig(Strict):
    """What we publish about ourselves.

    Attributes:
        vehicle_id: Our id in ``<prefix>/@v1/vehicles/<vehicle_id>/...``.
        radius_m: Our own safety radius in the state track (what others should avoid).
        state_rate_hz: Own state track rate (0 disables).
        telemetry_rate_hz: Telemetry summary rate (0 disables).
    """

    vehicle_id: Ident = "uav1"
    radius_m: float = Field(default=0.5, gt=0, le=MAX_RADIUS_M)
    state_rate_hz: float = Field(default=10.0, ge=0, le=100)
    telemetry_rate_hz: float = Field(default=1.0, ge=0, le=100)


class TracksConfig(Strict):
    """The obstacle-track layer: key space, table parameters, freshness, publishing."""

    key_prefix: Annotated[str, Field(pattern=PREFIX_PATTERN, max_length=128)] = "blf"
    local_origin: Ident = "home"
    geo_origin: GeoOriginConfig | None = None
    max_age_s: float = Field(default=1.0, gt=0, le=60)
    future_tolerance_s: float = Field(default=0.5, ge=0, le=60)
    max_latency_s: float = Field(default=2.0, ge=0, le=3600)
    max_tracks: int = Field(default=64, ge=1, le=10_000)
    covariance_sigmas: float = Field(default=3.0, ge=0, le=10)
    min_velocity_dt_s: float = Field(default=0.05, gt=0, le=10)
    max_estimated_speed_m_s: float = Field(default=100.0, gt=0, le=400)
    required_sources: tuple[Ident, ...] = ()
    source_timeout_s: float = Field(default=1.0, gt=0, le=60)
    max_payload_bytes: int = Field(default=4096, ge=256, le=1_048_576)
    max_pending: int = Field(default=4096, ge=1, le=1_000_000)
    max_pending_bytes: int = Field(default=1_048_576, ge=4096, le=1 << 30)
    log_interval_s: float = Field(default=5.0, ge=0, le=3600)
    allowed_sources: tuple[Ident, ...] = ()
    allowed_vehicles: tuple[Ident, ...] = ()
    max_tracks_per_source: int = Field(default=32, ge=1, le=10_000)
    max_radius_m: float = Field(default=100.0, gt=0, le=MAX_RADIUS_M)
    max_speed_m_s: float = Field(default=100.0, gt=0, le=MAX_SPEED_M_S)
    max_sources: int = Field(default=256, ge=1, le=100_000)
    source_forget_s: float = Field(default=60.0, gt=0, le=86_400)
    publish: PublishConfig = PublishConfig()

    @model_validator(mode="after")
    def _required_are_allowed(self) -> TracksConfig:
        refused = sorted(set(self.required_sources) - set(self.allowed_sources))
        if self.allowed_sources and refused:
            raise ValueError(
                f"required_sources {refused} are not in allowed_sources: they could never deliver"
            )
        return self

    def table_params(self) -> TableParams:
        """The pure table's parameters."""
        return TableParams(
            max_age_s=self.max_age_s,
            future_tolerance_s=self.future_tolerance_s,
            max_latency_s=self.max_latency_s,
            max_tracks=self.max_tracks,
            covariance_sigmas=self.covariance_sigmas,
            local_origin=self.local_origin,
            min_velocity_dt_s=self.min_velocity_dt_s,
            max_estimated_speed_m_s=self.max_estimated_speed_m_s,
            max_payload_bytes=self.max_payload_bytes,
            allowed_sources=frozenset(self.allowed_sources),
            allowed_vehicles=frozenset(self.allowed_vehicles),
            required_sources=frozenset(self.required_sources),
            max_tracks_per_source=self.max_tracks_per_source,
            max_radius_m=self.max_radius_m,
            max_speed_m_s=self.max_speed_m_s,
            max_sources=self.max_sources,
            source_forget_s=self.source_forget_s,
        )

    def key_space(self) -> KeySpace:
        """The key expressions under ``key_prefix``."""
        return KeySpace(self.key_prefix)

    def geo_origin_value(self) -> GeoOrigin | None:
        """The configured geodetic origin, if any."""
        return None if self.geo_origin is None else self.geo_origin.build()
