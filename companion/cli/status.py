"""``companion status [--json]``: what the running daemon is doing.

State, autopilot mode, goal, distance to it and the closest obstacle, from the daemon's own
telemetry. Where it comes from:

* ``--socket PATH``: the daemon's local status socket;
* the local status socket if it exists: the mission's ``status_socket`` (mission from ``-c``,
  ``$BLF_MISSION``, else ``/etc/blf-companion/mission.yaml`` if present), else
  ``$BLF_STATUS_SOCKET``, else ``/run/blf-companion/status.sock`` (the unit's runtime dir);
* ``--zenoh``, or else a mission whose obstacles come over Zenoh: the daemon's telemetry on
  ``<prefix>/@v1/vehicles/<id>/telemetry``, read through a session that connects to the
  daemon's endpoints or router (from another machine on the vehicle's network too;
  ``--zenoh-config`` gives this session its own Zenoh file, e.g. its TLS certificate).

``--watch`` prints a line per new status until interrupted. Exit code 0 with a status, 2 when
there is none (no daemon, or it does not answer: a stalled daemon answers nothing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from companion.config.mission import Mission
from companion.config.overrides import MISSION_ENV, load_mission_with
from companion.config.service import status_socket_path
from companion.errors import CompanionError
from companion.service.status import read_status_socket

DEFAULT_MISSION = Path("/etc/blf-companion/mission.yaml")
DEFAULT_SOCKET = Path("/run/blf-companion/status.sock")
SOCKET_ENV = "BLF_STATUS_SOCKET"


def _mission(args: argparse.Namespace) -> Mission | None:
    path = args.config or os.environ.get(MISSION_ENV)
    if path is None and DEFAULT_MISSION.is_file():
        path = str(DEFAULT_MISSION)
    return load_mission_with(path) if path else None


def _num(value: Any, fmt: str = ".2f") -> str:
    return format(value, fmt) if isinstance(value, int | float) and math.isfinite(value) else "-"


def format_status(status: dict[str, Any], source: str) -> str:
    """The human-readable lines of a status."""
    s = status.get("summary", {})
    head = f"{status.get('vehicle_id', '?')}"
    extra = [f"mission {status['mission']}" if status.get("mission") else "",
             f"pid {status['pid']}" if status.get("pid") else ""]  # fmt: skip
    if any(extra):
        head += f" ({', '.join(e for e in extra if e)})"
    state = s.get("state", "?") + (f" ({s['reason']})" if s.get("reason") else "")
    lines = [f"{head}: {state}, mode {s.get('mode') or '-'}"
             + (", armed" if s.get("armed") else (", disarmed" if "armed" in s else ""))]
    if s.get("goal_count"):
        goal = (s.get("goal_n_m"), s.get("goal_e_m"), s.get("goal_d_m"))
        where = (" at (" + ", ".join(_num(v, ".1f") for v in goal) + ") m NED"
                 if all(isinstance(v, int | float) for v in goal) else "")
        lines.append(f"  goal {int(s.get('goal_index', 0)) + 1}/{s['goal_count']}{where}, "
                     f"{_num(s.get('dist_to_goal_m'))} m away")  # fmt: skip
    if s.get("closest_id"):
        lines.append(f"  closest obstacle {s['closest_id']}: "
                     f"{_num(s.get('closest_clearance_m'))} m clearance "
                     f"({s.get('obstacles', '?')} obstacles, "
                     f"{'fresh' if s.get('obstacles_fresh') else 'STALE'})")  # fmt: skip
    elif "obstacles" in s:
        lines.append(f"  no obstacles ({'fresh' if s.get('obstacles_fresh') else 'STALE'})")
    if "filter_tau_s" in s:
        ident = (s.get("ident_tau_h_s"), s.get("ident_tau_v_s"), s.get("ident_delay_s"))
        fitted = (
            f"identified tau {_num(ident[0])} s horizontal, {_num(ident[1])} s vertical, "
            f"delay {_num(ident[2])} s"
            if any(v is not None for v in ident)
            else "not identified yet"
        )
        lines.append(f"  filter tau {_num(s['filter_tau_s'])} s ({fitted})")
    age = status.get("age_s")
    lines.append(f"  (via {source}" + (f", {_num(age)} s old)" if age is not None else ")"))
    return "\n".join(lines)


def _socket_source(path: Path, timeout_s: float, watch: bool) -> Iterator[dict[str, Any]]:
    yield read_status_socket(path, timeout_s)
    while watch:
        time.sleep(1.0)
        yield read_status_socket(path, timeout_s)


def _zenoh_source(
    mission: Mission, args: argparse.Namespace
) -> tuple[Iterator[dict[str, Any]], str]:
    from companion.tracks.zenoh_io import TelemetryReader, status_session_config

    cfg = mission.config
    vid = args.vehicle_id or cfg.tracks.publish.vehicle_id
    timeout_s, watch = args.timeout, args.watch
    rate = cfg.tracks.publish.telemetry_rate_hz
    if rate <= 0:
        raise CompanionError(
            f"{mission.path}: tracks.publish.telemetry_rate_hz is 0, the daemon publishes no "
            "telemetry; use its status socket (--socket)"
        )
    wait = timeout_s if timeout_s is not None else max(2.0, 2.5 / rate)
    session = status_session_config(cfg.zenoh, args.zenoh_config)
    reader = TelemetryReader(session, cfg.tracks.key_space(), vid)

    def items() -> Iterator[dict[str, Any]]:
        seen = 0
        try:
            while True:
                got = reader.wait_newer(seen, wait)
                if got is None:
                    raise CompanionError(
                        f"no telemetry from {vid} on {reader.key_expr} within {wait:g} s "
                        "(is the daemon running and reachable?)"
                    )
                seen, payload = got
                data = json.loads(payload)
                if not isinstance(data, dict) or not isinstance(data.get("summary"), dict):
                    raise CompanionError(f"{reader.key_expr}: not a telemetry summary")
                data.setdefault("mission", None)
                yield data
                if not watch:
                    return
        finally:
            reader.close()

    return items(), f"zenoh {reader.key_expr}"


def handler(args: argparse.Namespace) -> int:
    """Print the daemon's status; 0 if there is one."""
    source: str
    items: Iterator[dict[str, Any]]
    if args.socket:
        path = Path(args.socket)
        items, source = _socket_source(path, args.timeout or 2.0, args.watch), str(path)
    else:
        mission = _mission(args)
        configured = (
            status_socket_path(mission.config.status_socket, Path(mission.path).parent)
            if mission is not None
            else None
        )
        env = os.environ.get(SOCKET_ENV)
        path = configured or (Path(env) if env else DEFAULT_SOCKET)
        zenoh_on = mission is not None and mission.config.obstacles_from != "scripted"
        if args.zenoh or (zenoh_on and not path.exists()):
            if mission is None:
                raise CompanionError("--zenoh needs the daemon's mission (-c or $BLF_MISSION)")
            items, source = _zenoh_source(mission, args)
        else:
            items, source = _socket_source(path, args.timeout or 2.0, args.watch), str(path)
    show: Callable[[dict[str, Any]], str] = (
        (lambda st: json.dumps({**st, "source": source}))
        if args.json
        else (lambda st: format_status(st, source))
    )
    for status in items:
        print(show(status), flush=True)
    return 0


def register(subparsers: Any) -> None:
    """Add the ``status`` subcommand."""
    p = subparsers.add_parser(
        "status",
        help="show the running daemon's state, mode, goal and closest obstacle",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("-c", "--config", help="the daemon's mission file (default $BLF_MISSION)")
    p.add_argument("--socket", help="read the daemon's status socket at this path")
    p.add_argument("--zenoh", action="store_true", help="read its telemetry over Zenoh")
    p.add_argument("--zenoh-config", metavar="JSON5",
                   help="Zenoh config of this session (e.g. a ground-station certificate)")
    p.add_argument("--vehicle-id", help="whose telemetry (default: tracks.publish.vehicle_id)")
    p.add_argument("--timeout", type=float, help="seconds to wait for an answer")
    p.add_argument("--json", action="store_true", help="one JSON object per status")
    p.add_argument("--watch", action="store_true", help="keep printing new statuses")
    p.set_defaults(handler=handler)
