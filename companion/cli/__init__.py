"""Command-line interface: the only place that prints or exits.

Each subcommand lives in its own module exposing ``register(subparsers)``, which adds an
argparse sub-parser whose ``handler`` default is a function ``(args) -> int`` (the exit code).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from companion import __version__
from companion.cli.logs import configure_logging
from companion.errors import CompanionError


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every subcommand registered."""
    # Imported here so `companion --help` stays cheap and each command owns its imports.
    import companion.cli.demo as demo_cmd
    import companion.cli.identify as identify_cmd
    import companion.cli.plot as plot_cmd
    import companion.cli.run as run_cmd
    import companion.cli.sim as sim_cmd
    import companion.cli.status as status_cmd
    import companion.cli.validate as validate_cmd

    parser = argparse.ArgumentParser(
        prog="companion",
        description="BLF moving-obstacle avoidance for drones (PX4 OFFBOARD / ArduPilot GUIDED).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (sim_cmd, run_cmd, demo_cmd, plot_cmd, identify_cmd, validate_cmd, status_cmd):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``companion`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # Commands that read a mission (run) reconfigure this with its log level and format.
    configure_logging(verbose=int(args.verbose))
    try:
        code: int = args.handler(args)
    except CompanionError as exc:
        # Expected failures (bad config, unreachable vehicle): a clear message, no traceback.
        print(f"companion: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
