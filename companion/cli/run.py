"""``companion run MISSION``: the daemon. Flies a mission file over MAVLink until stopped.

SIGINT / SIGTERM stop it cleanly (the configured ``failsafe.on_stop`` action is commanded if it
was in control, the flight log is flushed, exit code 0). SIGUSR1 asks it to re-engage after a
failsafe or a pilot override (only with a fresh pose and a live link).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
from typing import Any

from companion.app import run_daemon
from companion.config.mission import load_mission


def handler(args: argparse.Namespace) -> int:
    """Run the daemon; 0 after a clean stop."""
    path = args.config or args.mission
    if path is None:
        raise SystemExit("companion run: give a mission file (companion run MISSION.yaml)")
    if int(getattr(args, "verbose", 0)) == 0:
        # A daemon's state changes and failsafe reasons belong in the journal by default.
        logging.getLogger("companion").setLevel(logging.INFO)
    mission = load_mission(path)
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
    p.set_defaults(handler=handler)
