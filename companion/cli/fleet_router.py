"""``python -m companion.cli.fleet_router --router FILE``: the fleet demo's Zenoh router process.

Started by `companion.harness.world.RouterProcess`; prints ``{"ready": true}`` once the session
is open and runs until SIGTERM (or ``--max-s``).
"""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m companion.cli.fleet_router --router FILE``: run a router until SIGTERM."""
    import argparse
    import threading

    import zenoh

    p = argparse.ArgumentParser(prog="python -m companion.cli.fleet_router")
    p.add_argument("--router", type=Path, required=True, help="the router's Zenoh config")
    p.add_argument("--max-s", type=float, default=3600.0, help="stop after this long anyway")
    args = p.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(zenoh.Config.from_file(args.router))
    except Exception as exc:  # zenoh.ZError
        print(f"fleet router: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"ready": True}), flush=True)
    stop.wait(args.max_s)
    session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
    return 0


if __name__ == "__main__":
    sys.exit(main())
