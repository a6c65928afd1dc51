"""Zenoh adapter of the track layer: the only module that imports zenoh.

* `open_session` opens a session from `ZenohConfig` (mode, endpoints, multicast scouting, an
  optional full Zenoh JSON5 file for TLS / authentication / access control).
* `TrackSubscriber` subscribes to ``<prefix>/@v1/obstacles/**`` and feeds a `TrackTable` on the
  asyncio loop.
* `TrackPublisher` publishes tracks (producers, the mock, tests); `VehicleStatePublisher`
  publishes our own state track and a telemetry summary at configured rates.

Threading. Zenoh runs subscriber callbacks on its own threads. The callback does O(1) work under
a lock held for one dict store: it copies the payload, stamps the receive time and stores it in a
bounded latest-value map keyed by key expression (the newest sample of a key replaces an
undecoded older one, like Zenoh's RingChannel). Only the first sample after a drain schedules
the drain with ``loop.call_soon_threadsafe``, so a burst costs one loop wake-up, not one per
sample. Decoding happens on the asyncio side, in slices of at most ``budget_s`` (2 ms) that yield
to the loop between them, so a flood of tracks cannot starve the control tick, for three
reasons (measured in ``bench/bench_tracks.py``): under a burst, superseded samples are never
decoded at all; the table, counters and rate-limited log stay single-threaded; and decoding on
the Zenoh thread would buy no parallelism anyway (it needs the GIL).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from companion.config import ConfigError
from companion.config.tracks import TracksConfig, ZenohConfig
from companion.errors import LinkError
from companion.ratelimit import RateLimitedLogger
from companion.tracks.codec import encode_track
from companion.tracks.keys import KeySpace
from companion.tracks.schema import SCHEMA_VERSION, LocalNed, Track
from companion.tracks.source import TrackSource
from companion.tracks.table import TrackTable

__all__ = [
    "TelemetryReader",
    "TelemetryValue",
    "TrackLayer",
    "TrackPublisher",
    "TrackSubscriber",
    "VehicleStatePublisher",
    "build_zenoh_config",
    "open_session",
    "open_track_layer",
    "status_session_config",
]

_log = logging.getLogger(__name__)

TelemetryValue = float | int | str | bool | None


def build_zenoh_config(
    cfg: ZenohConfig, size_limits: Mapping[str, int] | None = None
) -> zenoh.Config:
    """Translate our config section into a `zenoh.Config`.

    Args:
        cfg: The ``zenoh:`` section.
        size_limits: Largest payload accepted per key expression: Zenoh itself drops bigger
            ones on arrival (a ``low_pass_filter``, added to any the config file has), so they
            are never copied into Python.

    Raises:
        ConfigError: Zenoh rejects the config file or one of our values.
    """
    try:
        if cfg.config_file is None:
            conf = zenoh.Config()
        else:
            conf = zenoh.Config.from_file(cfg.config_file)
    except Exception as exc:  # zenoh raises ZError (not exported for typing) on a bad file
        raise ConfigError(str(cfg.config_file), [("zenoh.config_file", str(exc))]) from exc
    overrides = cfg.overrides()
    if size_limits:
        filters = json.loads(conf.get_json("low_pass_filter") or "null") or []
        filters += [
            {
                "id": f"blf-size-{i}",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": [key_expr],
                "size_limit": limit,
            }
            for i, (key_expr, limit) in enumerate(sorted(size_limits.items()))
        ]
        overrides["low_pass_filter"] = filters
    for key, value in overrides.items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ConfigError("<zenoh>", [(f"zenoh.{key}", str(exc))]) from exc
    return conf


def open_session(cfg: ZenohConfig, size_limits: Mapping[str, int] | None = None) -> zenoh.Session:
    """Open a Zenoh session as configured (``size_limits``: see `build_zenoh_config`).

    Raises:
        ConfigError: the configuration is invalid.
        LinkError: Zenoh could not open the session (e.g. a listen port is taken).
    """
    conf = build_zenoh_config(cfg, size_limits)
    try:
        return zenoh.open(conf)
    except Exception as exc:
        mode = json.loads(conf.get_json("mode"))
        raise LinkError(f"cannot open zenoh session (mode {mode}): {exc}") from exc


class TrackSubscriber:
    """Subscribes to every obstacle track and ingests it into a `TrackTable` on the asyncio loop.

    Create it on the loop thread, then `start` it (or use it as a context manager). All table
    access happens on the loop thread, so the daemon reads the table from its tick freely.

    Args:
        session: An open Zenoh session.
        table: The table to feed (owned by the caller).
        keys: Key space; the subscription is ``keys.obstacles_wildcard()``.
        loop: The asyncio loop that owns ``table``.
        max_pending: Bound on distinct keys waiting for the loop; beyond it new keys are dropped
            and counted (``overflow``), while known keys keep being overwritten (newest wins).
        max_pending_bytes: Bound on the payload bytes waiting for the loop (``overflow`` too).
        batch: Payloads taken from the hand-over map per lock acquisition.
        budget_s: Time one drain callback may spend ingesting before it yields to the loop
            (then it reschedules itself), so a flood of tracks delays the control tick by at
            most about this much.
        log_interval_s: Rate limit of bad-payload warnings, per rejection reason.
        mono_clock: Receiver monotonic clock, seconds (the table's time base).
        utc_clock_ns: Receiver UTC clock, ns (only for the future/stale checks).
        key_exprs: The obstacle subscriptions (default ``keys.obstacles_wildcard()``); e.g.
            one per allowed source, so Zenoh drops every other source's samples before they
            reach Python.
        priority_key_exprs: Subscriptions with a hand-over lane of their own, drained first
            (the daemon's required sources and allowed vehicles, e.g.
            ``keys.obstacles_of("sim")``): a flood on the other keys can fill its own lane
            but never crowd these out. Samples they match are skipped on the other lane.
        extra_key_exprs: More subscriptions feeding the same table, e.g.
            ``keys.vehicles_state_wildcard()`` to avoid other fleet members.
        ignore_key_exprs: Concrete keys dropped unseen (counted as ``ignored``), e.g. our own
            ``keys.vehicle_state(vehicle_id)`` so we never avoid ourselves.
    """

    def __init__(
        self,
        session: zenoh.Session,
        table: TrackTable,
        keys: KeySpace,
        loop: asyncio.AbstractEventLoop,
        *,
        max_pending: int = 4096,
        max_pending_bytes: int = 1 << 20,
        batch: int = 32,
        budget_s: float = 0.002,
        log_interval_s: float = 5.0,
        mono_clock: Callable[[], float] = time.monotonic,
        utc_clock_ns: Callable[[], int] = time.time_ns,
        key_exprs: tuple[str, ...] | None = None,
        priority_key_exprs: tuple[str, ...] = (),
        extra_key_exprs: tuple[str, ...] = (),
        ignore_key_exprs: frozenset[str] = frozenset(),
    ) -> None:
        if max_pending < 1 or max_pending_bytes < 1 or batch < 1 or not budget_s >= 0.0:
            raise ValueError("max_pending, max_pending_bytes and batch must be >= 1, budget_s >= 0")
        self._session = session
        self._table = table
        self._keys = keys
        self._loop = loop
        self._max_pending = max_pending
        self._max_pending_bytes = max_pending_bytes
        self._batch = batch
        self._budget_s = budget_s
        self._mono = mono_clock
        self._utc = utc_clock_ns
        obstacle_keys = (keys.obstacles_wildcard(),) if key_exprs is None else key_exprs
        self._key_exprs = (*obstacle_keys, *extra_key_exprs)
        self._priority_key_exprs = priority_key_exprs
        # Concrete keys a priority subscription matches start with these (a trailing `*`
        # chunk, or the whole key): the other lane skips them with one C-level startswith.
        self._priority_prefixes = tuple(k.removesuffix("*") for k in priority_key_exprs)
        self._ignore = ignore_key_exprs
        self._ignored = 0
        self._log = RateLimitedLogger(_log, log_interval_s, mono_clock)
        # Shared with the Zenoh threads, guarded by _lock.
        self._lock = threading.Lock()
        # Two lanes (priority, then the rest), each FIFO by first arrival since the last
        # drain; a newer sample of a waiting key replaces its value in place (newest wins,
        # keeps its turn). Each lane has the bounds in keys and bytes.
        self._lanes = (_Lane(), _Lane())
        self._wakeup_scheduled = False
        self._received = 0
        self._overflow = 0
        self._callback_errors = 0
        # Loop-thread only.
        self._ingested = 0
        self._subscribers: list[Any] = []
        self.updated = asyncio.Event()
        """Set after each drain slice (clear it, then await it, to wait for new data)."""

    # ----------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Declare the subscription(s)."""
        if self._subscribers:
            return
        declare = self._session.declare_subscriber
        for key_expr in self._priority_key_exprs:
            self._subscribers.append(declare(key_expr, self._on_priority_sample))
        for key_expr in self._key_exprs:
            self._subscribers.append(declare(key_expr, self._on_sample))

    def close(self) -> None:
        """Undeclare the subscription(s); pending payloads are discarded."""
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception:  # the session may already be closed: nothing left to release
                _log.debug("undeclare after session close", exc_info=True)
        self._subscribers.clear()

    def __enter__(self) -> TrackSubscriber:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ---------------------------------------------------------- statistics

    @property
    def stats(self) -> Mapping[str, int]:
        """Transport counters.

        ``received`` (samples from Zenoh), ``ingested`` (handed to the table, after newest-wins
        coalescing), ``overflow`` (dropped: too many distinct pending keys or bytes),
        ``callback_errors``, ``ignored`` (on ``ignore_key_exprs``), ``pending`` and
        ``pending_bytes`` (waiting now), and of those ``priority_received`` and
        ``priority_overflow`` (the priority lane's share).
        """
        with self._lock:
            priority, bulk = self._lanes
            return {
                "received": priority.received + bulk.received,
                "overflow": priority.overflow + bulk.overflow,
                "callback_errors": self._callback_errors,
                "ignored": self._ignored,
                "pending": len(priority.pending) + len(bulk.pending),
                "pending_bytes": priority.bytes + bulk.bytes,
                "ingested": self._ingested,
                "priority_received": priority.received,
                "priority_overflow": priority.overflow,
            }

    # ------------------------------------------------------- Zenoh thread

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._hand_over(sample, self._lanes[1], self._priority_prefixes)

    def _on_priority_sample(self, sample: zenoh.Sample) -> None:
        self._hand_over(sample, self._lanes[0], ())

    def _hand_over(self, sample: zenoh.Sample, lane: _Lane, skip: tuple[str, ...]) -> None:
        # Runs on a Zenoh thread: never block, never raise.
        try:
            key = str(sample.key_expr)
            if skip and key.startswith(skip):
                return  # the priority lane has it
            if len(lane.pending) >= self._max_pending and key not in lane.pending:
                # Full (read without the lock: at worst one sample more or less is refused):
                # under a flood most samples end here, so refuse them before copying anything.
                with self._lock:
                    lane.overflow += 1
                return
            data = sample.payload.to_bytes()
            item = (data, self._mono(), self._utc())
            with self._lock:
                pending = lane.pending
                waiting = pending.get(key)
                size = len(data) - (0 if waiting is None else len(waiting[0]))
                if (waiting is None and len(pending) >= self._max_pending) or (
                    lane.bytes + size > self._max_pending_bytes
                ):
                    lane.overflow += 1
                    return
                pending[key] = item
                lane.bytes += size
                lane.received += 1
                if self._wakeup_scheduled:
                    return
                self._wakeup_scheduled = True
            self._loop.call_soon_threadsafe(self._drain)
        except Exception:  # e.g. RuntimeError: the loop is closed during shutdown
            with self._lock:
                self._callback_errors += 1

    # -------------------------------------------------------- loop thread

    def _drain(self) -> None:
        # Invariant: while `_wakeup_scheduled` is True a drain is queued or running and will
        # look at the lanes again; it is cleared only after seeing both empty under the lock,
        # so no sample is ever stranded. The priority lane goes first, batch by batch.
        deadline = time.perf_counter() + self._budget_s
        table, keys, log = self._table, self._keys, self._log
        priority, bulk = self._lanes
        while True:
            with self._lock:
                lane = priority if priority.pending else bulk
                pending = lane.pending
                n = min(self._batch, len(pending))
                if n == 0:
                    self._wakeup_scheduled = False
                    break
                batch = [pending.popitem(last=False) for _ in range(n)]
                lane.bytes -= sum(len(item[0]) for _, item in batch)
            for key, (payload, recv_mono_s, recv_utc_ns) in batch:
                if key in self._ignore:
                    self._ignored += 1
                    continue
                self._ingested += 1
                verdict = table.ingest_payload(keys, key, payload, recv_mono_s, recv_utc_ns)
                if verdict is not None:
                    reason, detail = verdict
                    log.warning_for(
                        str(reason), "dropped track on %s: %s (%s)", key, reason.value, detail
                    )
            if time.perf_counter() >= deadline:
                # Yield to the tick; the flag stays set. Waiting tracks of the priority lane
                # are taken again at once; the rest only after a pause as long as the slice,
                # so a flood of them gets at most half of the loop (and of the GIL).
                if priority.pending:
                    self._loop.call_soon(self._drain)
                else:
                    self._loop.call_later(self._budget_s, self._drain)
                break
        self.updated.set()


@dataclass(slots=True)
class _Lane:
    """One hand-over lane: payloads waiting for the loop, and its counters (under the lock)."""

    pending: OrderedDict[str, tuple[bytes, float, int]] = field(default_factory=OrderedDict)
    bytes: int = 0
    received: int = 0
    overflow: int = 0


def _plain(value: object) -> object:
    """JSON fallback for telemetry values: numpy scalars become Python ones, the rest strings."""
    item = getattr(value, "item", None)
    if callable(item):
        plain = item()
        if isinstance(plain, float) and not math.isfinite(plain):
            return None
        return plain
    return str(value)


class TrackPublisher:
    """Publishes tracks on their obstacle keys (for producers, the mock vehicle, tests, bench).

    Puts use congestion control DROP by default, so publishing never blocks the caller.

    Args:
        session: An open Zenoh session.
        keys: Key space.
        block: Wait for queue space instead of dropping (BLOCK): for replays and tests that
            count every sample; never from a control loop.
    """

    def __init__(self, session: zenoh.Session, keys: KeySpace, *, block: bool = False) -> None:
        self._session = session
        self._keys = keys
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP

    def publish(self, track: Track) -> None:
        """Encode and publish ``track`` on ``<prefix>/@v1/obstacles/<source>/<id>``.

        Raises:
            EncodeError: the track is invalid (it would be dropped by every receiver).
        """
        self.publish_raw(self._keys.obstacle(track.source, track.id), encode_track(track))

    def publish_raw(self, key_expr: str, payload: bytes) -> None:
        """Publish raw bytes on any key (fuzzing, foreign producers)."""
        pub = self._publishers.get(key_expr)
        if pub is None:
            pub = self._session.declare_publisher(
                key_expr,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=self._congestion,
            )
            self._publishers[key_expr] = pub
        pub.put(payload)

    def close(self) -> None:
        """Undeclare every publisher."""
        for pub in self._publishers.values():
            try:
                pub.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
            except Exception:
                _log.debug("undeclare after session close", exc_info=True)
        self._publishers.clear()


class VehicleStatePublisher:
    """Publishes our own state (as a v1 track) and a telemetry summary, each at its own rate.

    Call `publish_state` / `publish_telemetry` from the control tick or a timer task as often
    as you like with plain values; each publishes only when its period has elapsed since its
    last publication, and never blocks (congestion control DROP).

    Args:
        session: An open Zenoh session.
        keys: Key space.
        vehicle_id: Our id (key chunk and the track's ``id`` and ``source``).
        radius_m: Our safety radius, as others should see it.
        state_rate_hz: State publications per second (0 disables).
        telemetry_rate_hz: Telemetry publications per second (0 disables).
        local_origin: Name of our local NED origin, written into the state track.
        utc_clock_ns: Source of ``stamp_utc_ns``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        vehicle_id: str,
        *,
        radius_m: float = 0.5,
        state_rate_hz: float = 10.0,
        telemetry_rate_hz: float = 1.0,
        local_origin: str = "home",
        utc_clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self._vehicle_id = vehicle_id
        self._radius_m = radius_m
        self._origin = local_origin
        self._utc = utc_clock_ns
        self._state_period_s = 1.0 / state_rate_hz if state_rate_hz > 0 else math.inf
        self._telemetry_period_s = 1.0 / telemetry_rate_hz if telemetry_rate_hz > 0 else math.inf
        self._last_state_s = -math.inf
        self._last_telemetry_s = -math.inf
        opts: dict[str, Any] = {
            "encoding": zenoh.Encoding.APPLICATION_JSON,
            "congestion_control": zenoh.CongestionControl.DROP,
        }
        self._state_pub = session.declare_publisher(keys.vehicle_state(vehicle_id), **opts)
        self._telemetry_pub = session.declare_publisher(keys.vehicle_telemetry(vehicle_id), **opts)
        self.skipped_invalid = 0
        """State samples not published because a value was NaN/inf/out of range."""
        self.publish_errors = 0
        """Puts that Zenoh refused (e.g. after the session closed)."""
        self._log = RateLimitedLogger(_log, 5.0)

    def publish_state(
        self,
        now_mono_s: float,
        pos_ned_m: tuple[float, float, float] | Any,
        vel_ned_m_s: tuple[float, float, float] | Any,
        *,
        force: bool = False,
    ) -> bool:
        """Publish our state if the state period has elapsed (or ``force``).

        Args:
            now_mono_s: Caller's monotonic time, seconds (rate limiting only).
            pos_ned_m: Our position in local NED, metres (any 3-sequence).
            vel_ned_m_s: Our velocity in NED, m/s.
            force: Publish regardless of the rate.

        Returns:
            True if a sample was published.
        """
        if not force and now_mono_s - self._last_state_s < self._state_period_s:
            return False
        px, py, pz = (float(v) for v in pos_ned_m)
        vx, vy, vz = (float(v) for v in vel_ned_m_s)
        track = Track(
            id=self._vehicle_id,
            source=self._vehicle_id,
            stamp_utc_ns=self._utc(),
            position=LocalNed(self._origin, (px, py, pz)),
            radius_m=self._radius_m,
            vel_ned_m_s=(vx, vy, vz),
            object_class="uav",
        )
        try:
            payload = encode_track(track)
        except ValueError:
            self.skipped_invalid += 1
            return False
        self._last_state_s = now_mono_s
        return self._put(self._state_pub, payload)

    def telemetry_due(self, now_mono_s: float) -> bool:
        """True if `publish_telemetry` would publish at ``now_mono_s`` (build the summary then)."""
        return now_mono_s - self._last_telemetry_s >= self._telemetry_period_s

    def publish_telemetry(
        self, now_mono_s: float, summary: Mapping[str, TelemetryValue], *, force: bool = False
    ) -> bool:
        """Publish a telemetry summary if the telemetry period has elapsed (or ``force``).

        The payload is ``{"v": 1, "vehicle_id": ..., "stamp_utc_ns": ..., "summary": {...}}``;
        non-finite floats become ``null`` (JSON has no NaN).

        Args:
            now_mono_s: Caller's monotonic time, seconds (rate limiting only).
            summary: Flat mapping of plain values (``mode``, ``dist_to_goal_m``...).
            force: Publish regardless of the rate.

        Returns:
            True if a sample was published.
        """
        if not force and now_mono_s - self._last_telemetry_s < self._telemetry_period_s:
            return False
        clean = {
            str(k): (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in summary.items()
        }
        payload = json.dumps(
            {
                "v": SCHEMA_VERSION,
                "vehicle_id": self._vehicle_id,
                "stamp_utc_ns": self._utc(),
                "summary": clean,
            },
            separators=(",", ":"),
            allow_nan=False,
            default=_plain,
        ).encode()
        self._last_telemetry_s = now_mono_s
        return self._put(self._telemetry_pub, payload)

    def _put(self, pub: zenoh.Publisher, payload: bytes) -> bool:
        # Called from the control tick: a closed session or a Zenoh error must not stop it.
        try:
            pub.put(payload)
        except Exception:
            self.publish_errors += 1
            self._log.warning_for("put", "publishing on %s failed", pub.key_expr, exc_info=True)
            return False
        return True

    def close(self) -> None:
        """Undeclare both publishers."""
        for pub in (self._state_pub, self._telemetry_pub):
            try:
                pub.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
            except Exception:
                _log.debug("undeclare after session close", exc_info=True)


@dataclass
class TrackLayer:
    """Everything the daemon needs from the track layer, built from config by `open_track_layer`.

    Attributes:
        session: The Zenoh session (owned: `close` closes it).
        table: The track table (read it from the loop thread only).
        subscriber: Feeds ``table`` from ``<prefix>/@v1/obstacles/**`` (and other vehicles).
        own: Publishes our state and telemetry.
        source: ``table`` as the daemon's ``ObstacleSource`` (``snapshot(now_s)``).
        keys: The key space.
    """

    session: zenoh.Session
    table: TrackTable
    subscriber: TrackSubscriber
    own: VehicleStatePublisher
    source: TrackSource
    keys: KeySpace

    def close(self) -> None:
        """Undeclare everything and close the session."""
        self.subscriber.close()
        self.own.close()
        self.session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub


def open_track_layer(
    zenoh_cfg: ZenohConfig,
    tracks_cfg: TracksConfig,
    loop: asyncio.AbstractEventLoop,
    *,
    vehicle_position: Callable[[], Iterable[float] | None] = lambda: None,
    vehicle_radius_m: float = 0.0,
    avoid_other_vehicles: bool = True,
    mono_clock: Callable[[], float] = time.monotonic,
) -> TrackLayer:
    """Open the session and build table, subscriber (started), publisher and obstacle source.

    Args:
        zenoh_cfg: The ``zenoh:`` section.
        tracks_cfg: The ``tracks:`` section.
        loop: The running asyncio loop (the one that ticks the controller).
        vehicle_position: Our NED position or None, for nearest-first bounding and ordering.
        vehicle_radius_m: Our radius, added to every obstacle radius by the source.
        avoid_other_vehicles: Also ingest ``<prefix>/@v1/vehicles/*/state`` (never our own).
        mono_clock: The receive-stamp clock; must be the clock of the ``now_s`` given to
            ``source.snapshot`` (the daemon passes its own).

    Raises:
        ConfigError: the Zenoh configuration is invalid.
        LinkError: the session cannot be opened.
    """
    keys = tracks_cfg.key_space()
    # Payloads above the table's limit are dropped by Zenoh on arrival, never copied.
    limit = tracks_cfg.max_payload_bytes
    session = open_session(
        zenoh_cfg,
        {f"{keys.root}/obstacles/**": limit, f"{keys.root}/vehicles/**": limit},
    )
    try:
        table = TrackTable(tracks_cfg.table_params(), tracks_cfg.geo_origin_value())
        pub = tracks_cfg.publish
        # Required sources and allowed vehicles get the priority lane: a flood on other keys
        # can never crowd them out of the hand-over. With allow lists, subscribe to exactly
        # those keys: Zenoh then drops everyone else's samples in its routing, before Python
        # (and the GIL) see them.
        required = tracks_cfg.required_sources
        priority = [keys.obstacles_of(s) for s in required]
        obstacle_keys: tuple[str, ...] | None = None
        if tracks_cfg.allowed_sources:
            obstacle_keys = tuple(
                keys.obstacles_of(s) for s in tracks_cfg.allowed_sources if s not in required
            )
        vehicle_keys: tuple[str, ...] = ()
        if avoid_other_vehicles:
            others = [v for v in tracks_cfg.allowed_vehicles if v != pub.vehicle_id]
            priority += [keys.vehicle_state(v) for v in others]
            if not tracks_cfg.allowed_vehicles:
                vehicle_keys = (keys.vehicles_state_wildcard(),)
        subscriber = TrackSubscriber(
            session,
            table,
            keys,
            loop,
            max_pending=tracks_cfg.max_pending,
            max_pending_bytes=tracks_cfg.max_pending_bytes,
            log_interval_s=tracks_cfg.log_interval_s,
            mono_clock=mono_clock,
            key_exprs=obstacle_keys,
            priority_key_exprs=tuple(priority),
            extra_key_exprs=vehicle_keys,
            ignore_key_exprs=frozenset({keys.vehicle_state(pub.vehicle_id)}),
        )
        own = VehicleStatePublisher(
            session,
            keys,
            pub.vehicle_id,
            radius_m=pub.radius_m,
            state_rate_hz=pub.state_rate_hz,
            telemetry_rate_hz=pub.telemetry_rate_hz,
            local_origin=tracks_cfg.local_origin,
        )
        source = TrackSource(
            table,
            required_sources=tracks_cfg.required_sources,
            source_timeout_s=tracks_cfg.source_timeout_s,
            vehicle_position=vehicle_position,
            vehicle_radius_m=vehicle_radius_m,
        )
        subscriber.start()
    except BaseException:
        session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
        raise
    return TrackLayer(session, table, subscriber, own, source, keys)


class TelemetryReader:
    """Receives a vehicle's telemetry summaries (``companion status`` over Zenoh).

    Opens its own session, subscribes to ``<prefix>/@v1/vehicles/<vehicle_id>/telemetry`` and
    keeps the newest payload; `wait_newer` blocks the calling thread (not an event loop).

    Args:
        cfg: How to open the session (no listener: see `status_session_config`).
        keys: The key space.
        vehicle_id: Whose telemetry.

    Raises:
        ConfigError: the configuration is invalid.
        LinkError: the session cannot be opened.
    """

    def __init__(self, cfg: ZenohConfig, keys: KeySpace, vehicle_id: str) -> None:
        self.key_expr = keys.vehicle_telemetry(vehicle_id)
        self._cond = threading.Condition()
        self._payload: bytes | None = None
        self._count = 0
        self._session = open_session(cfg)
        try:
            self._sub = self._session.declare_subscriber(self.key_expr, self._on_sample)
        except BaseException:
            self._session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
            raise

    def _on_sample(self, sample: zenoh.Sample) -> None:  # on a Zenoh thread
        payload = sample.payload.to_bytes()
        with self._cond:
            self._payload = payload
            self._count += 1
            self._cond.notify_all()

    def wait_newer(self, seen: int, timeout_s: float) -> tuple[int, bytes] | None:
        """The newest payload once more than ``seen`` arrived, or None after ``timeout_s``."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._count > seen, timeout_s):
                return None
            assert self._payload is not None
            return self._count, self._payload

    def close(self) -> None:
        """Undeclare and close the session."""
        try:
            self._sub.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
        finally:
            self._session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub


def status_session_config(daemon: ZenohConfig, config_file: str | None = None) -> ZenohConfig:
    """A session that reaches a daemon configured with ``daemon``, without listening itself.

    It connects to the daemon's listen endpoints (a wildcard address becomes loopback: the
    daemon runs on this board) and to the daemon's own connect endpoints (its router or
    peers), as a client if the daemon is one, else as a peer. With a Zenoh config file (the
    daemon's, or ``config_file``: e.g. a ground-station certificate the router lets read
    telemetry), the file keeps everything the mission's section leaves unsaid; the session
    never listens either way.
    """
    wildcard = ("0.0.0.0", "[::]")
    endpoints: list[str] = []
    for given in (*daemon.listen_endpoints, *daemon.connect_endpoints):
        proto, _, rest = given.partition("/")
        host, sep, port = rest.rpartition(":")
        ep = f"{proto}/127.0.0.1:{port}" if host in wildcard and sep else given
        if ep not in endpoints:
            endpoints.append(ep)
    file = config_file if config_file is not None else daemon.config_file
    explicit = daemon.model_fields_set
    data: dict[str, Any] = {"listen_endpoints": []}
    if file is not None:
        data["config_file"] = str(file)
    if file is None or "mode" in explicit:
        data["mode"] = "client" if daemon.mode == "client" else "peer"
    if file is None or endpoints:
        data["connect_endpoints"] = endpoints
    if file is None or "multicast_scouting" in explicit:
        data["multicast_scouting"] = daemon.multicast_scouting
    return ZenohConfig.model_validate(data)
