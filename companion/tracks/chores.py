"""The daemon's track-layer chores: opened with the mission, run after each tick's setpoint.

`TrackChores` owns the Zenoh track layer (`companion.tracks.zenoh_io.TrackLayer`) for the daemon:
it publishes our own state (only from a fresh pose: other vehicles trust it as current) and the
telemetry summary when due, hands the vehicle's geodetic origin and the autopilot's projection
to the table for ``wgs84`` tracks, logs when required sources fall silent or come back, and logs
the counters every `LOG_PERIOD_S`. It runs after the setpoint went out; the caller counts what
it raises as a side error.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Iterable
from typing import Any

from companion.config.tracks import TracksConfig, ZenohConfig
from companion.geodesy import GeoOrigin, frame_of_autopilot
from companion.tracks.zenoh_io import TelemetryValue, TrackLayer, open_track_layer
from companion.types import VehicleState

logger = logging.getLogger(__name__)

#: How often the counters are logged, seconds.
LOG_PERIOD_S = 10.0


class TrackChores:
    """The track layer of one daemon and what the daemon does with it each tick.

    Args:
        layer: The open track layer (owned: `close` closes it).
        origin_configured: The mission gives the geodetic origin itself (the vehicle's is not
            handed over).
    """

    def __init__(self, layer: TrackLayer, *, origin_configured: bool) -> None:
        self.layer = layer
        self._origin_set = origin_configured
        self._silent: tuple[str, ...] = ()
        self._next_log_s = -math.inf

    @classmethod
    def open(
        cls,
        zenoh_cfg: ZenohConfig,
        tracks_cfg: TracksConfig,
        loop: asyncio.AbstractEventLoop,
        *,
        vehicle_position: Callable[[], Iterable[float] | None],
        vehicle_radius_m: float,
        mono_clock: Callable[[], float],
    ) -> TrackChores:
        """Open the Zenoh track layer of the mission's ``zenoh:`` and ``tracks:`` sections.

        Raises:
            ConfigError: the ``zenoh:`` section is invalid for Zenoh.
            LinkError: the session cannot be opened (e.g. the listen port is taken).
        """
        layer = open_track_layer(
            zenoh_cfg,
            tracks_cfg,
            loop,
            vehicle_position=vehicle_position,
            vehicle_radius_m=vehicle_radius_m,
            mono_clock=mono_clock,
        )
        z, t = zenoh_cfg, tracks_cfg
        logger.info(
            "tracks: zenoh %s (listen %s, connect %s, multicast %s); %s as %s; required %s",
            z.mode, ",".join(z.listen_endpoints) or "-", ",".join(z.connect_endpoints) or "-",
            "on" if z.multicast_scouting else "off", layer.keys.obstacles_wildcard(),
            t.publish.vehicle_id, ",".join(t.required_sources) or "none",
        )  # fmt: skip
        if not t.required_sources:
            logger.warning(
                "tracks: no required_sources, so a dead track link looks like an empty sky; "
                "the obstacles_stale failsafe cannot fire"
            )
        return cls(layer, origin_configured=t.geo_origin is not None)

    def after_tick(
        self,
        now_s: float,
        fresh_state: VehicleState | None,
        telemetry: Callable[[], dict[str, TelemetryValue]],
        origin: GeoOrigin | None,
        autopilot: str | None,
    ) -> None:
        """The chores of one tick.

        Args:
            now_s: The tick's monotonic time.
            fresh_state: Our vehicle's state if this tick's pose is fresh, else None.
            telemetry: Builds the telemetry summary (called only when one is due).
            origin: The vehicle's geodetic origin, None while unknown.
            autopilot: The detected autopilot's name, None until detected.
        """
        layer = self.layer
        if fresh_state is not None:
            layer.own.publish_state(now_s, fresh_state.pos_ned_m, fresh_state.vel_ned_m_s)
        if layer.own.telemetry_due(now_s):
            layer.own.publish_telemetry(now_s, telemetry())
        if autopilot is not None and layer.table.geo_frame == "tangent":
            # wgs84 tracks in the autopilot's projection, the frame of its local pose.
            layer.table.geo_frame = frame_of_autopilot(autopilot)
        if not self._origin_set and origin is not None:
            self._origin_set = True
            layer.table.set_geo_origin(origin)
            logger.info(
                "tracks: geodetic origin from the vehicle (%.7f, %.7f, %.1f m)",
                origin.lat_deg, origin.lon_deg, origin.alt_m,
            )  # fmt: skip
        silent = layer.source.silent
        if silent != self._silent:
            if silent:
                logger.warning(
                    "tracks: required source(s) silent for over %.2f s: %s",
                    layer.source.source_timeout_s, ", ".join(silent),
                )  # fmt: skip
            else:
                logger.info("tracks: every required source is delivering again")
            self._silent = silent
        if now_s >= self._next_log_s:
            self._next_log_s = now_s + LOG_PERIOD_S
            logger.info("tracks: %s", format_counters(self.counters()))

    def counters(self) -> dict[str, Any]:
        """Live track-layer counters.

        Keys: ``live`` (tracks in the table), ``table`` (`TrackTable.counters`: accepted,
        rejected.<reason>, expired...), ``rejected`` (their sum), ``transport``
        (`TrackSubscriber.stats`), ``silent`` (required sources silent at the last tick),
        ``publish_errors`` and ``skipped_invalid`` of our own state publisher.
        """
        layer = self.layer
        return {
            "live": len(layer.table),
            "table": dict(layer.table.counters),
            "rejected": layer.table.rejected_total(),
            "transport": dict(layer.subscriber.stats),
            "silent": list(layer.source.silent),
            "publish_errors": layer.own.publish_errors,
            "skipped_invalid": layer.own.skipped_invalid,
        }

    def close(self) -> None:
        """Close the layer (a failure is logged, never raised: this runs on the way out)."""
        try:
            self.layer.close()
        except Exception:
            logger.warning("closing the zenoh session failed", exc_info=True)


def format_counters(c: dict[str, Any] | None) -> str:
    """The counters of `TrackChores.counters` in one line."""
    if c is None:
        return "-"
    table = c["table"]
    rejected = ", ".join(
        f"{k.removeprefix('rejected.')} {v}"
        for k, v in sorted(table.items())
        if k.startswith("rejected.")
    )
    t = c["transport"]
    return (
        f"{c['live']} live, accepted {table.get('accepted', 0)}, rejected {c['rejected']}"
        f"{f' ({rejected})' if rejected else ''}, expired {table.get('expired', 0)}; received "
        f"{t['received']}, ignored {t['ignored']}, overflow {t['overflow']}; silent "
        f"{','.join(c['silent']) or 'none'}"
    )
