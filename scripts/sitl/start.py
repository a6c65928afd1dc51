#!/usr/bin/env python3
"""Start an EXISTING autopilot SITL build headless, for `companion run` (it builds nothing).

ArduCopter (``--ardupilot BIN``, built-in ``+`` quad physics) or PX4 SIH (``--px4 ROOTFS``,
quadrotor, no external simulator), in a fresh temporary directory (parameters wiped) on free
loopback ports, the same way the real-autopilot tier does (``tests/sitl/sitl_harness.py``).
Prints the URL for the mission's ``connection.url`` and the ground link's, waits until the
vehicle is armable and runs until Ctrl-C. How to build a SITL: the autopilots' own guides
(README, "Real-autopilot tier").

    python scripts/sitl/start.py --ardupilot ~/ardupilot/build/sitl/bin/arducopter
    python scripts/sitl/start.py --px4 ~/PX4-Autopilot/build/px4_sitl_default/rootfs
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "sitl"))

import sitl_harness as h  # noqa: E402


def main() -> int:
    """CLI."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    h.add_sitl_arguments(p)
    args = p.parse_args()
    sitl = h.sitl_from_arguments(args, "blf-sitl-")
    f = h.Flight(sitl)
    try:
        f.boot(sticks=None)
        print(f"{sitl.name} {sitl.version}: armable after {f.armable_after_s:.1f} s")
        print(f"  directory:              {sitl.workdir}")
        print(f"  mission connection.url: {sitl.daemon_url}")
        print(f"  ground station link:    {sitl.ground_url} (in use by this script)")
        while sitl.alive():
            time.sleep(1.0)
        print(sitl.log_tail(), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        f.close()


if __name__ == "__main__":
    raise SystemExit(main())
