"""A hostile Zenoh track publisher: floods random sources and ids (for tests and the bench).

``python -m sitl_mock.hostile --connect tcp/127.0.0.1:7447 --rate 100000 --duration 60``

Every sample goes to ``<prefix>/@v1/obstacles/<source>/<id>`` with a fresh random source and id
(``h<n>`` / ``t<n>``, seeded), so nothing coalesces and every sample is new to the receiver.
The payloads are schema-v1 tracks written by hand (like `sitl_mock.obstacle_publisher`, never
with companion's codec), placed ``--distance`` (3 to 8 m) from ``--near`` (where the victim
flies) in a random horizontal direction, to compete for its table's nearest places without
sitting on the vehicle (one on it would trip its safety-zone failsafe: that needs no flood), in
a seeded mix: 70 % plausible tracks, 10 % with a 999 m radius, 10 % flying at 350 m/s, 10 %
with a covariance of (316 m)^2. Stamps are the current UTC time.

It is a separate process by design: the attacker must not share the victim's GIL. The puts are
paced in 1 ms slices (``--rate 0``: as fast as it can) and never block (congestion DROP).
At the end it prints one JSON line: ``{"sent": N, "duration_s": T, "rate_hz": N / T}``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["flood", "main"]

_PLAUSIBLE = (
    '{"v":1,"id":"%s","source":"%s","stamp_utc_ns":%d,"frame":"local_ned","origin":"home",'
    '"pos_ned_m":[%.3f,%.3f,%.3f],"vel_ned_m_s":[%.2f,0.0,0.0],"radius_m":%.1f}'
)
_COVARIANCE = (
    '{"v":1,"id":"%s","source":"%s","stamp_utc_ns":%d,"frame":"local_ned","origin":"home",'
    '"pos_ned_m":[%.3f,%.3f,%.3f],"vel_ned_m_s":[%.2f,0.0,0.0],"radius_m":%.1f,'
    '"pos_cov_ned_m2":[1e5,1e5,1e5]}'
)


def flood(
    connect: Sequence[str],
    *,
    rate_hz: float,
    duration_s: float,
    prefix: str = "blf",
    near_ned_m: Sequence[float] = (0.0, 0.0, -5.0),
    distance_m: tuple[float, float] = (3.0, 8.0),
    seed: int = 0,
    config_file: Path | None = None,
) -> dict[str, float]:
    """Flood tracks at ``rate_hz`` (0: flat out) for ``duration_s``; return what was sent."""
    import zenoh

    conf = zenoh.Config() if config_file is None else zenoh.Config.from_file(config_file)
    if config_file is None:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    session = zenoh.open(conf)
    rng = random.Random(seed)
    n0, e0, d0 = (float(v) for v in near_ned_m)
    root = f"{prefix}/@v1/obstacles"
    drop = zenoh.CongestionControl.DROP
    sent = 0
    start = time.monotonic()
    try:
        while True:
            now = time.monotonic()
            if now - start >= duration_s:
                break
            due = 2000 if rate_hz <= 0 else int((now - start) * rate_hz) - sent
            stamp = time.time_ns()
            for _ in range(max(due, 0)):
                source, track_id = f"h{rng.randrange(100_000)}", f"t{rng.randrange(1_000_000)}"
                kind = rng.random()
                bearing, dist = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(*distance_m)
                pos = (n0 + dist * math.cos(bearing), e0 + dist * math.sin(bearing), d0)
                speed, radius, template = 1.0, 0.5, _PLAUSIBLE
                if kind < 0.1:
                    radius = 999.0
                elif kind < 0.2:
                    speed = 350.0
                elif kind < 0.3:
                    template = _COVARIANCE
                payload = template % (track_id, source, stamp, *pos, speed, radius)
                session.put(f"{root}/{source}/{track_id}", payload, congestion_control=drop)
                sent += 1
            if rate_hz > 0:
                time.sleep(0.001)
    finally:
        session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
    elapsed = time.monotonic() - start
    return {"sent": sent, "duration_s": round(elapsed, 3), "rate_hz": round(sent / elapsed, 1)}


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry: flood, then print what was sent as one JSON line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--connect", action="append", required=True, help="a Zenoh endpoint")
    p.add_argument("--rate", type=float, default=100_000.0, help="tracks/s (0: flat out)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds")
    p.add_argument("--prefix", default="blf")
    p.add_argument("--near", type=float, nargs=3, default=(0.0, 0.0, -5.0), metavar=("N", "E", "D"))
    p.add_argument("--distance", type=float, nargs=2, default=(3.0, 8.0), metavar=("MIN", "MAX"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--zenoh-config", type=Path, default=None, help="a full Zenoh JSON5 config")
    args = p.parse_args(argv)
    result = flood(
        args.connect,
        rate_hz=args.rate,
        duration_s=args.duration,
        prefix=args.prefix,
        near_ned_m=args.near,
        distance_m=(args.distance[0], args.distance[1]),
        seed=args.seed,
        config_file=args.zenoh_config,
    )
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
