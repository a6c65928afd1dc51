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
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "sitl"))

import sitl_harness as h  # noqa: E402


def main() -> int:
    """CLI."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ardupilot", type=Path, help="arducopter SITL binary")
    src.add_argument("--px4", type=Path, help="px4_sitl_default/rootfs directory")
    p.add_argument("--defaults", type=Path, help="ArduCopter defaults (copter.parm)")
    args = p.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="blf-sitl-"))
    if args.ardupilot is not None:
        binary = args.ardupilot.resolve()
        defaults = args.defaults or (
            binary.parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"
        )
        sitl: h.Sitl = h.ArduCopterSitl(binary, defaults, workdir)
    else:
        sitl = h.Px4Sitl(args.px4.resolve(), workdir)
    f = h.Flight(sitl)
    try:
        f.boot(sticks=None)
        print(f"{sitl.name} {sitl.version} armable after {f.armable_after_s:.1f} s in {workdir}")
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
