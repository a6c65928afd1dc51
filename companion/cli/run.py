"""``companion run [MISSION]``: the daemon. Flies a mission file over MAVLink until stopped.

The mission file is the argument, else ``-c``, else ``$BLF_MISSION``. A few fields can be set
from outside the file (the command line wins over the environment, which wins over the file;
each passes the same validation): ``--url`` / ``$BLF_CONNECTION_URL`` (``connection.url``),
``--log-level`` / ``$BLF_LOG_LEVEL`` (``log.level``), ``--log-format`` / ``$BLF_LOG_FORMAT``
(``log.format``). A mission that validates but cannot be flown (a goal inside a static
obstacle or outside the geofence, ...) is refused like a bad one: exit code 2, nothing started.

SIGINT / SIGTERM stop it cleanly (the configured ``failsafe.on_stop`` action is commanded if it
was in control, the flight log is flushed, exit code 0). SIGUSR1 asks it to re-engage after a
failsafe or a pilot override (only with a fresh pose and a live link). Under systemd it reports
readiness, status and watchdog keep-alives (``Type=notify``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
from typing import Any

from companion.app import run_daemon
from companion.cli.logs import configure_logging
from companion.config.checks import check_mission
from companion.config.overrides import MISSION_ENV, collect_overrides, load_mission_with
from companion.errors import ConfigError


def mission_path(args: argparse.Namespace) -> str:
    """The mission file: the argument, ``-c``, or ``$BLF_MISSION``.

    Raises:
        ConfigError: none was given.
    """
    path = getattr(args, "mission", None) or getattr(args, "config", None)
    path = path or os.environ.get(MISSION_ENV)
    if not path:
        raise ConfigError("<command line>", [(
            "mission", f"give a mission file (companion run MISSION.yaml) or set ${MISSION_ENV}"
        )])  # fmt: skip
    return str(path)


def field_overrides(args: argparse.Namespace) -> dict[tuple[str, ...], tuple[str, str | None]]:
    """The command line's field overrides (`collect_overrides`)."""
    return {
        ("connection", "url"): ("--url", getattr(args, "url", None)),
        ("log", "level"): ("--log-level", getattr(args, "log_level", None)),
        ("log", "format"): ("--log-format", getattr(args, "log_format", None)),
    }


def handler(args: argparse.Namespace) -> int:
    """Run the daemon; 0 after a clean stop."""
    mission = check_mission(
        load_mission_with(mission_path(args), collect_overrides(field_overrides(args)))
    )
    log = mission.config.log
    configure_logging(log.level, log.format, int(getattr(args, "verbose", 0)))
    if args.log is not None:
        mission.config = mission.config.model_copy(update={"flight_log": args.log})
    report = asyncio.run(run_daemon(mission))
    summary = {
        "final_state": report.final_state.value,
        "reason": report.reason,
        "ticks": report.ticks,
        "overruns": report.overruns,
        "setpoints_sent": report.setpoints_sent,
        "bad_messages": report.bad_messages,
        "stop_action_sent": report.stop_action_sent,
        "flight_log": report.log_path,
        "log_rows": report.log_rows,
        "log_error": report.log_error,
        "link": report.link,
        "side_errors": report.side_errors,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"companion: stopped in {summary['final_state']} after {report.ticks} ticks "
            f"({report.overruns} overruns); flight log: {report.log_path or 'none'}"
        )
    return 0


def add_override_options(p: argparse.ArgumentParser) -> None:
    """The field-override options shared by ``run`` and ``validate``."""
    p.add_argument("--url", help="MAVLink URL (overrides connection.url; $BLF_CONNECTION_URL)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                   help="overrides log.level ($BLF_LOG_LEVEL)")  # fmt: skip
    p.add_argument("--log-format", choices=("text", "json"),
                   help="overrides log.format ($BLF_LOG_FORMAT)")  # fmt: skip


def register(subparsers: Any) -> None:
    """Add the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run",
        help="run the daemon: fly a mission over MAVLink",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("mission", nargs="?", help="mission YAML (see configs/missions/)")
    p.add_argument("-c", "--config", help="mission YAML (same as the positional argument)")
    p.add_argument("--log", metavar="CSV", help="flight log path (overrides flight_log)")
    p.add_argument("--json", action="store_true", help="print a JSON summary at exit")
    add_override_options(p)
    p.set_defaults(handler=handler)
