"""The track table: latest track per id, prediction to the control tick, expiry (pure).

State / inputs / outputs / parameters:

* **State**: one entry per ``(source, id)`` (position in local NED, velocity, inflated radius,
  producer stamp, receiver-monotonic receive time); the last receive time of every source;
  counters; the vehicle's last known position; the geodetic origin (if known).
* **Inputs**: decoded tracks (or raw payloads) with their receive time, the control tick's
  ``now`` and the vehicle position. The caller owns every clock: nothing here reads one.
* **Outputs**: `companion.types.Obstacles` (predicted centres, velocities, inflated radii, ids),
  per-source freshness, counters.
* **Parameters**: `TableParams`.

Clock domains. ``stamp_utc_ns`` is the *producer's* UTC clock; the table runs on the *receiver's
monotonic* clock. Age, expiry and prediction use only the monotonic receive time (``recv_mono_s``),
so a producer with a wrong clock can never keep a track alive or make it look fresh. The producer
stamp is used only (a) to order samples of one track (an older or equal stamp than the stored one
is ``out_of_order``), (b) to estimate velocity from successive positions (differences within one
producer clock are valid even if its offset is not), and (c) against the receiver's UTC at receive
time (``recv_utc_ns``): a stamp more than ``future_tolerance_s`` ahead is ``future``, more than
``max_latency_s`` behind is ``stale``. (c) assumes both clocks are synchronised (NTP/PTP/GNSS) to
well within those tolerances; a step of the receiver's own UTC clock is detected against its
monotonic clock and settled by the tracks themselves (`companion.tracks.utcref`), so it never
rejects every track for good.

Who may take a place (defence in depth behind Zenoh's access control): only ``allowed_sources``
and ``allowed_vehicles`` (empty: any); at most ``max_tracks_per_source`` tracks per source; a
track of a required source is never evicted by another source's, and a new one evicts the
farthest track of a source that is not required; radii (after covariance inflation) above
``max_radius_m`` and speeds above ``max_speed_m_s`` are rejected with their own reasons. The
table of last-heard sources is bounded (``max_sources``, oldest forgotten first, required
sources kept apart) and forgets a source silent for ``source_forget_s``.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from companion.geodesy import GeoOrigin, LocalFrame, to_local_ned
from companion.tracks.codec import DecodeError, decode_track
from companion.tracks.keys import KeyKind, KeySpace
from companion.tracks.schema import (
    MAX_PAYLOAD_BYTES,
    MAX_RADIUS_M,
    MAX_SPEED_M_S,
    LocalNed,
    Reject,
    Track,
    Vec3,
)
from companion.tracks.utcref import UtcReference
from companion.types import FloatArray, Obstacles

__all__ = ["TableParams", "TrackTable", "covariance_sigma_max_m"]

_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class TableParams:
    """Parameters of the track table.

    Attributes:
        max_age_s: A track not updated for longer than this (receiver monotonic time) expires.
        future_tolerance_s: Reject stamps further ahead of the receiver's UTC than this.
        max_latency_s: Reject stamps further behind the receiver's UTC than this.
        max_tracks: At most this many tracks are kept; when full, the nearest to the vehicle
            win (a new track evicts the farthest one if it is nearer, else it is rejected).
        covariance_sigmas: Radius inflation: ``radius + k * sigma_max`` where ``sigma_max`` is
            the square root of the covariance's largest eigenvalue (0 disables).
        local_origin: Name of our local NED origin; ``local_ned`` tracks must name it.
        min_velocity_dt_s: Shortest producer-time baseline for a finite-difference velocity.
        max_estimated_speed_m_s: A finite-difference velocity faster than this is a jump (a
            re-association), not a motion: it is discarded (velocity zero) and counted.
        max_payload_bytes: Larger payloads are rejected as ``oversize``.
        allowed_sources: Obstacle sources accepted (empty: any); others are
            ``source_not_allowed``.
        allowed_vehicles: Vehicle ids whose state tracks are accepted (empty: any); others are
            ``vehicle_not_allowed``.
        required_sources: Sources whose tracks no other source's track may evict (the daemon's
            ``required_sources``).
        max_tracks_per_source: At most this many tracks per source; beyond it a new track
            evicts the farthest of its own source if it is nearer, else ``source_quota``.
        max_radius_m: Largest plausible radius after covariance inflation, m
            (``implausible_radius``).
        max_speed_m_s: Largest plausible reported speed, m/s (``implausible_speed``).
        max_sources: Sources (not required) whose last receipt is remembered; the one heard
            longest ago is forgotten first.
        source_forget_s: A source (not required) silent this long is forgotten.
        utc_step_s: A change of the receiver's UTC minus monotonic clock larger than this is a
            step of its UTC clock (`companion.tracks.utcref`).
    """

    max_age_s: float = 1.0
    future_tolerance_s: float = 0.5
    max_latency_s: float = 2.0
    max_tracks: int = 64
    covariance_sigmas: float = 3.0
    local_origin: str = "home"
    min_velocity_dt_s: float = 0.05
    max_estimated_speed_m_s: float = 100.0
    max_payload_bytes: int = MAX_PAYLOAD_BYTES
    allowed_sources: frozenset[str] = field(default_factory=frozenset)
    allowed_vehicles: frozenset[str] = field(default_factory=frozenset)
    required_sources: frozenset[str] = field(default_factory=frozenset)
    max_tracks_per_source: int = 32
    max_radius_m: float = 100.0
    max_speed_m_s: float = 100.0
    max_sources: int = 256
    source_forget_s: float = 60.0
    utc_step_s: float = 0.5

    def __post_init__(self) -> None:
        positive = (
            "max_age_s",
            "min_velocity_dt_s",
            "max_estimated_speed_m_s",
            "source_forget_s",
            "utc_step_s",
        )
        non_negative = ("future_tolerance_s", "max_latency_s", "covariance_sigmas")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"TableParams.{name} must be > 0")
        for name in non_negative:
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"TableParams.{name} must be >= 0")
        for name in ("max_tracks", "max_payload_bytes", "max_tracks_per_source", "max_sources"):
            if getattr(self, name) < 1:
                raise ValueError(f"TableParams.{name} must be >= 1")
        if not 0.0 < self.max_radius_m <= MAX_RADIUS_M:
            raise ValueError(f"TableParams.max_radius_m must be in (0, {MAX_RADIUS_M:g}]")
        if not 0.0 < self.max_speed_m_s <= MAX_SPEED_M_S:
            raise ValueError(f"TableParams.max_speed_m_s must be in (0, {MAX_SPEED_M_S:g}]")


def covariance_sigma_max_m(cov_ned_m2: tuple[float, ...]) -> float:
    """Largest standard deviation of a 3x3 position covariance (sqrt of its top eigenvalue), m."""
    if all(cov_ned_m2[i] == 0.0 for i in (1, 2, 3, 5, 6, 7)):
        top = max(cov_ned_m2[0], cov_ned_m2[4], cov_ned_m2[8])
    else:
        matrix = np.array(cov_ned_m2, dtype=np.float64).reshape(3, 3)
        top = float(np.linalg.eigvalsh(matrix)[-1])
    return math.sqrt(max(top, 0.0))


@dataclass(slots=True)
class _Entry:
    source: str
    id: str
    stamp_utc_ns: int
    recv_mono_s: float
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    radius_m: float
    object_class: str | None
    # Finite-difference reference: advances only when a velocity is estimated, so a fast
    # producer still gets a baseline of at least `min_velocity_dt_s`.
    ref_pos_ned_m: Vec3
    ref_stamp_utc_ns: int
    dist_m: float


class TrackTable:
    """Latest track per ``(source, id)``, predicted to the control tick; pure and single-threaded.

    Args:
        params: Table parameters.
        geo_origin: Geodetic origin of our local NED frame, needed for ``wgs84`` tracks; may be
            set later with `set_geo_origin` (until then such tracks are ``no_geo_origin``).
        geo_frame: Whose projection converts ``wgs84`` tracks (`companion.geodesy`): the
            connected autopilot's, so that tracks sit in the frame of its LOCAL_POSITION_NED.
    """

    def __init__(
        self,
        params: TableParams | None = None,
        geo_origin: GeoOrigin | None = None,
        geo_frame: LocalFrame = "tangent",
    ):
        self.params = params or TableParams()
        self._geo_origin = geo_origin
        self.geo_frame: LocalFrame = geo_frame
        self._entries: dict[tuple[str, str], _Entry] = {}
        self._per_source: Counter[str] = Counter()
        # Last receipt per source: required ones apart (never forgotten, never crowded out),
        # the rest least recently heard first, bounded by `max_sources`.
        self._required_recv_mono_s: dict[str, float] = {}
        self._source_recv_mono_s: OrderedDict[str, float] = OrderedDict()
        self._counters: Counter[str] = Counter()
        self._vehicle_pos_ned_m: Vec3 | None = None
        self._utc = UtcReference(step_s=self.params.utc_step_s)

    # ----------------------------------------------------------------- inputs

    def set_geo_origin(self, origin: GeoOrigin | None, frame: LocalFrame | None = None) -> None:
        """Set (or clear) the geodetic origin, and optionally the frame, of ``wgs84`` tracks."""
        self._geo_origin = origin
        if frame is not None:
            self.geo_frame = frame

    def set_vehicle_position(self, pos_ned_m: Iterable[float]) -> None:
        """Tell the table where the vehicle is (used to keep the nearest tracks when full)."""
        x, y, z = (float(v) for v in pos_ned_m)
        self._vehicle_pos_ned_m = (x, y, z)

    def count(self, reason: Reject | str) -> None:
        """Count one rejection that happened outside the table (e.g. in the transport)."""
        self._counters[f"rejected.{reason}"] += 1

    def ingest_payload(
        self,
        keys: KeySpace,
        key_expr: str,
        payload: bytes,
        recv_mono_s: float,
        recv_utc_ns: int,
    ) -> tuple[Reject, str] | None:
        """Decode a raw payload received on ``key_expr`` and ingest it.

        The key's source and id (for vehicle-state keys: the vehicle id) must match the
        payload's.

        Args:
            keys: The key space the subscription belongs to.
            key_expr: The concrete key the sample arrived on.
            payload: Raw bytes.
            recv_mono_s: Receiver monotonic time of arrival, seconds.
            recv_utc_ns: Receiver UTC time of arrival, ns (for the future/stale checks).

        Returns:
            None if accepted, else ``(reason, detail)``; the reason is already counted.
        """
        parsed = keys.parse(key_expr)
        if parsed is None or parsed.kind is KeyKind.VEHICLE_TELEMETRY:
            self.count(Reject.BAD_KEY)
            return Reject.BAD_KEY, f"not a track key: {key_expr[:96]!r}"
        refused = self._admission(parsed.kind, parsed.source)
        if refused is not None:  # before decoding: a refused publisher costs no JSON parse
            self.count(refused)
            return refused, parsed.source
        try:
            track = decode_track(payload, max_bytes=self.params.max_payload_bytes)
        except DecodeError as exc:
            self.count(exc.reason)
            return exc.reason, exc.detail
        if track.source != parsed.source or track.id != parsed.id:
            self.count(Reject.KEY_MISMATCH)
            return Reject.KEY_MISMATCH, f"payload {track.source}/{track.id} on {key_expr!r}"
        reason = self.ingest(track, recv_mono_s, recv_utc_ns, parsed.kind)
        return None if reason is None else (reason, f"{track.source}/{track.id}")

    def ingest(
        self,
        track: Track,
        recv_mono_s: float,
        recv_utc_ns: int,
        kind: KeyKind = KeyKind.OBSTACLE,
    ) -> Reject | None:
        """Insert or update a decoded track.

        Args:
            track: A decoded (valid) track.
            recv_mono_s: Receiver monotonic time of arrival, seconds.
            recv_utc_ns: Receiver UTC time of arrival, ns.
            kind: What the track arrived as: an obstacle, or a vehicle's own state (its
                source is then the vehicle id, checked against ``allowed_vehicles``).

        Returns:
            None if accepted, else the (counted) rejection reason.
        """
        p = self.params
        reason = self._admission(kind, track.source)
        if reason is None:
            reason = self._check_time(track.stamp_utc_ns, recv_mono_s, recv_utc_ns)
        vel = track.vel_ned_m_s
        if reason is None and vel is not None and math.hypot(*vel) > p.max_speed_m_s:
            reason = Reject.IMPLAUSIBLE_SPEED
        if reason is not None:
            self.count(reason)
            return reason
        pos = self._local_position(track)
        if isinstance(pos, Reject):
            self.count(pos)
            return pos
        key = (track.source, track.id)
        old = self._entries.get(key)
        if old is not None and recv_mono_s - old.recv_mono_s > p.max_age_s:
            # The stored one has expired: treat this as a new track (a producer restart may
            # have moved its clock backwards).
            self._remove(key)
            self._counters["expired"] += 1
            old = None
        if old is not None and track.stamp_utc_ns <= old.stamp_utc_ns:
            self.count(Reject.OUT_OF_ORDER)
            return Reject.OUT_OF_ORDER
        radius_m = track.radius_m
        if track.pos_cov_ned_m2 is not None and p.covariance_sigmas > 0.0:
            radius_m += p.covariance_sigmas * covariance_sigma_max_m(track.pos_cov_ned_m2)
        if radius_m > p.max_radius_m:
            # Also after inflation: a huge covariance is as good as a huge radius for tripping
            # the safety-zone failsafe.
            self.count(Reject.IMPLAUSIBLE_RADIUS)
            return Reject.IMPLAUSIBLE_RADIUS
        # A valid, timely, new measurement: the source is alive (even if the table is full). A
        # replayed or reordered sample does not count, so a stuck producer goes silent.
        self._heard(track.source, recv_mono_s)

        ref_pos, ref_stamp = pos, track.stamp_utc_ns
        if track.vel_ned_m_s is not None:
            vel = track.vel_ned_m_s
        elif old is None:
            vel = _ZERO3
            self._counters["velocity_unknown"] += 1
        else:
            dt_s = (track.stamp_utc_ns - old.ref_stamp_utc_ns) * 1e-9
            if dt_s >= p.min_velocity_dt_s:
                r = old.ref_pos_ned_m
                vel = ((pos[0] - r[0]) / dt_s, (pos[1] - r[1]) / dt_s, (pos[2] - r[2]) / dt_s)
                if math.hypot(*vel) > p.max_estimated_speed_m_s:
                    vel = _ZERO3
                    self._counters["velocity_jump"] += 1
                else:
                    self._counters["velocity_estimated"] += 1
            else:
                vel = old.vel_ned_m_s
                ref_pos, ref_stamp = old.ref_pos_ned_m, old.ref_stamp_utc_ns

        dist_m = self._distance_m(pos, radius_m)
        if old is None:
            refused = self._make_room(track.source, dist_m, recv_mono_s)
            if refused is not None:
                self.count(refused)
                return refused
            self._per_source[track.source] += 1

        self._entries[key] = _Entry(
            track.source,
            track.id,
            track.stamp_utc_ns,
            recv_mono_s,
            pos,
            vel,
            radius_m,
            track.object_class,
            ref_pos,
            ref_stamp,
            dist_m,
        )
        self._counters["accepted"] += 1
        return None

    # ---------------------------------------------------------------- outputs

    def obstacles(
        self, now_mono_s: float, vehicle_pos_ned_m: Iterable[float] | None = None
    ) -> Obstacles:
        """The live tracks predicted to ``now_mono_s``, nearest first, for the controller.

        Expired tracks are removed first. Each centre is extrapolated with its velocity over
        ``now - recv_mono_s`` (clipped to ``[0, max_age_s]``).

        Args:
            now_mono_s: The control tick's time, receiver monotonic seconds.
            vehicle_pos_ned_m: Current vehicle position (also remembered for eviction); without
                one the last known position (or the NED origin) is used for the ordering.

        Returns:
            Predicted centres, velocities, inflated radii and ``source/id`` ids.
        """
        if vehicle_pos_ned_m is not None:
            self.set_vehicle_position(vehicle_pos_ned_m)
        self._drop_expired(now_mono_s)
        self._forget_sources(now_mono_s)
        entries = list(self._entries.values())
        if not entries:
            return Obstacles.empty()
        m = len(entries)
        pos = np.array([e.pos_ned_m for e in entries], dtype=np.float64).reshape(m, 3)
        vel = np.array([e.vel_ned_m_s for e in entries], dtype=np.float64).reshape(m, 3)
        radius = np.array([e.radius_m for e in entries], dtype=np.float64)
        dt_s = np.clip(
            now_mono_s - np.array([e.recv_mono_s for e in entries]), 0.0, self.params.max_age_s
        )
        pos = pos + vel * dt_s[:, None]
        ref = np.array(self._vehicle_pos_ned_m or _ZERO3, dtype=np.float64)
        dist = np.linalg.norm(pos - ref, axis=1) - radius
        for e, d in zip(entries, dist.tolist(), strict=True):
            e.dist_m = d
        order = np.argsort(dist, kind="stable")
        ids = tuple(f"{entries[i].source}/{entries[i].id}" for i in order.tolist())
        out_pos: FloatArray = np.ascontiguousarray(pos[order])
        out_vel: FloatArray = np.ascontiguousarray(vel[order])
        out_radius: FloatArray = np.ascontiguousarray(radius[order])
        return Obstacles(out_pos, out_vel, out_radius, ids)

    def expire(self, now_mono_s: float) -> int:
        """Remove tracks older than ``max_age_s`` at ``now_mono_s``; return how many."""
        return self._drop_expired(now_mono_s)

    def __len__(self) -> int:
        """Number of stored tracks (some may have expired since the last tick)."""
        return len(self._entries)

    def track_ids(self) -> tuple[str, ...]:
        """``source/id`` of every stored track, sorted."""
        return tuple(sorted(f"{s}/{i}" for s, i in self._entries))

    @property
    def counters(self) -> Mapping[str, int]:
        """A copy of the counters.

        Keys: ``accepted``, ``rejected.<reason>`` (one per `Reject` value seen), ``expired``,
        ``evicted``, ``velocity_estimated``, ``velocity_unknown``, ``velocity_jump``,
        ``sources_forgotten``, and, once the receiver's UTC clock stepped, ``utc_steps``,
        ``utc_steps_followed``, ``utc_steps_ignored``.
        """
        out = dict(self._counters)
        utc = self._utc
        if utc.steps:
            out |= {
                "utc_steps": utc.steps,
                "utc_steps_followed": utc.followed,
                "utc_steps_ignored": utc.ignored,
            }
        return out

    def rejected_total(self) -> int:
        """Sum of all ``rejected.*`` counters."""
        return sum(v for k, v in self._counters.items() if k.startswith("rejected."))

    def source_last_recv_mono_s(self) -> Mapping[str, float]:
        """When each remembered source last delivered a valid, timely track (monotonic s)."""
        return {**self._source_recv_mono_s, **self._required_recv_mono_s}

    def source_age_s(self, source: str, now_mono_s: float) -> float | None:
        """Seconds since ``source`` last delivered, or None if it never did (or was forgotten)."""
        last = self._required_recv_mono_s.get(source)
        if last is None:
            last = self._source_recv_mono_s.get(source)
        return None if last is None else now_mono_s - last

    def silent_sources(
        self, required: Iterable[str], now_mono_s: float, timeout_s: float
    ) -> tuple[str, ...]:
        """The required sources that never delivered or not within ``timeout_s`` (sorted)."""
        silent = []
        for source in required:
            age = self.source_age_s(source, now_mono_s)
            if age is None or age > timeout_s:
                silent.append(source)
        return tuple(sorted(silent))

    # -------------------------------------------------------------- internals

    def _admission(self, kind: KeyKind, source: str) -> Reject | None:
        p = self.params
        if kind is KeyKind.VEHICLE_STATE:
            if p.allowed_vehicles and source not in p.allowed_vehicles:
                return Reject.VEHICLE_NOT_ALLOWED
        elif p.allowed_sources and source not in p.allowed_sources:
            return Reject.SOURCE_NOT_ALLOWED
        return None

    def _check_time(self, stamp_utc_ns: int, recv_mono_s: float, recv_utc_ns: int) -> Reject | None:
        reference, alternative = self._utc.references(recv_mono_s, recv_utc_ns)
        verdict = self._timeliness(stamp_utc_ns, reference)
        if alternative is None:
            return verdict
        other = self._timeliness(stamp_utc_ns, alternative)
        self._utc.vote(verdict is None, other is None)
        return None if other is None else verdict

    def _timeliness(self, stamp_utc_ns: int, reference_utc_ns: int) -> Reject | None:
        lead_s = (stamp_utc_ns - reference_utc_ns) * 1e-9
        if lead_s > self.params.future_tolerance_s:
            return Reject.FUTURE
        if -lead_s > self.params.max_latency_s:
            return Reject.STALE
        return None

    def _heard(self, source: str, recv_mono_s: float) -> None:
        if source in self.params.required_sources:
            self._required_recv_mono_s[source] = recv_mono_s
            return
        heard = self._source_recv_mono_s
        heard[source] = recv_mono_s
        heard.move_to_end(source)
        while len(heard) > self.params.max_sources:
            heard.popitem(last=False)
            self._counters["sources_forgotten"] += 1

    def _forget_sources(self, now_mono_s: float) -> None:
        heard, horizon_s = self._source_recv_mono_s, self.params.source_forget_s
        while heard:
            source, last = next(iter(heard.items()))
            if now_mono_s - last <= horizon_s:
                break
            del heard[source]
            self._counters["sources_forgotten"] += 1

    def _make_room(self, source: str, dist_m: float, recv_mono_s: float) -> Reject | None:
        """Free a place for a new track of ``source`` at ``dist_m``, or say why not."""
        p = self.params
        # A quota of the whole table is no quota: the table's own bound says it (table_full).
        quota = p.max_tracks_per_source if p.max_tracks_per_source < p.max_tracks else math.inf
        if self._per_source[source] >= quota or len(self._entries) >= p.max_tracks:
            self._drop_expired(recv_mono_s)
        if self._per_source[source] >= quota:
            own = self._farthest(lambda e: e.source == source)
            if own is None or dist_m >= own.dist_m:
                return Reject.SOURCE_QUOTA
            self._evict(own)
            return None
        if len(self._entries) < p.max_tracks:
            return None
        required = p.required_sources
        if source in required:
            # A required source's track takes the farthest place of a source that is not
            # required, however near the others are: fakes cannot crowd out a real obstacle.
            victim = self._farthest(lambda e: e.source not in required)
            if victim is not None:
                self._evict(victim)
                return None
        # Otherwise the farthest track that this source may displace (never a required
        # source's track, unless it is its own), if the new one is nearer.
        victim = self._farthest(lambda e: e.source == source or e.source not in required)
        if victim is None or dist_m >= victim.dist_m:
            return Reject.TABLE_FULL
        self._evict(victim)
        return None

    def _farthest(self, admit: Callable[[_Entry], bool]) -> _Entry | None:
        candidates = [e for e in self._entries.values() if admit(e)]
        return max(candidates, key=lambda e: e.dist_m) if candidates else None

    def _evict(self, entry: _Entry) -> None:
        self._remove((entry.source, entry.id))
        self._counters["evicted"] += 1

    def _remove(self, key: tuple[str, str]) -> None:
        del self._entries[key]
        source = key[0]
        self._per_source[source] -= 1
        if self._per_source[source] <= 0:
            del self._per_source[source]

    def _local_position(self, track: Track) -> Vec3 | Reject:
        position = track.position
        if isinstance(position, LocalNed):
            if position.origin != self.params.local_origin:
                return Reject.ORIGIN_MISMATCH
            return position.pos_ned_m
        if self._geo_origin is None:
            return Reject.NO_GEO_ORIGIN
        return to_local_ned(
            position.lat_deg, position.lon_deg, position.alt_m, self._geo_origin, self.geo_frame
        )

    def _distance_m(self, pos: Vec3, radius_m: float) -> float:
        ref = self._vehicle_pos_ned_m or _ZERO3
        return math.dist(pos, ref) - radius_m

    def _drop_expired(self, now_mono_s: float) -> int:
        max_age_s = self.params.max_age_s
        dead = [k for k, e in self._entries.items() if now_mono_s - e.recv_mono_s > max_age_s]
        for k in dead:
            self._remove(k)
        if dead:
            self._counters["expired"] += len(dead)
        return len(dead)
