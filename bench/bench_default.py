"""Median microseconds per evaluation of the default law (holonomic BLF + lag-aware CBF filter).

For each obstacle count m the law (`companion/control/kernel.py`) is timed on both backends, side
by side in one run: ``compiled`` (numba) and ``python`` (the same functions, not compiled). The
time to load (or, in a fresh install, compile) the compiled kernel is printed once.

Obstacles are scattered 2-12 m around the vehicle for m <= 10 and at the same density for larger m
(shell radius 12 (m/10)^(1/3) m); the vehicle moves at 1.6 m/s. Time is process CPU time (the
machine is shared), median of 15 batches; with ``--repeat K`` every cell is measured K times and
keeps its lowest median. The ``target`` column is the budget of the compiled backend (10 us for
m <= 10, 100 us for m = 1000).

Usage: .venv/bin/python bench/bench_default.py [--m 1,3,10,100,1000] [--repeat K] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.control import kernel
from companion.control.safety import DefaultLaw
from companion.types import Goal, Obstacles, VehicleState, vec3


def _case(m: int, seed: int = 0) -> tuple[VehicleState, Obstacles, Goal]:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Constant obstacle density: the shell grows with m (1000 spheres within 12 m would fill
    # 16 % of the volume, which no airspace looks like).
    outer = 12.0 * max(1.0, (m / 10.0) ** (1.0 / 3.0))
    dist = rng.uniform(2.0, outer, size=m)
    obs = Obstacles(
        d * dist[:, None],
        rng.uniform(-0.6, 0.6, size=(m, 3)),
        rng.uniform(0.3, 1.0, size=m),
        tuple(f"o{i}" for i in range(m)),
    )
    state = VehicleState(vec3(0.0, 0.0, 0.0), vec3(1.5, 0.5, 0.0), 0.3)
    return state, obs, Goal(vec3(8.0, 3.0, -1.0), 0.0)


def _law(backend: str) -> DefaultLaw:
    law = DefaultLaw(backend=backend)
    if law.backend != backend:
        raise SystemExit(f"backend {backend} is not available here")
    return law


def median_us(law: DefaultLaw, m: int, batches: int = 15) -> float:
    state, obs, goal = _case(m)
    mem = law.initial_memory(state, goal)
    # At least 50 calls per batch: with 20 a batch at m = 1000 lasted 2 ms, short enough for a
    # single scheduler hiccup of a shared machine to move the median.
    reps = max(50, 20000 // (m + 10))
    for _ in range(reps):  # warm-up
        law.step(mem, state, obs, goal, 0.02)
    samples = []
    for _ in range(batches):
        t0 = time.process_time_ns()
        for _ in range(reps):
            law.step(mem, state, obs, goal, 0.02)
        samples.append((time.process_time_ns() - t0) / reps / 1e3)
    return statistics.median(samples)


def _target_us(m: int) -> float | None:
    """The issue's budget for one evaluation of the default law (none between 10 and 1000)."""
    if m <= 10:
        return 10.0
    return 100.0 if m == 1000 else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--m", default="1,3,10,100,1000")
    ap.add_argument("--repeat", type=int, default=1, help="measure K times, keep the lowest")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if kernel.load_compiled() is None:
        raise SystemExit("numba is not importable: install blf-companion[fast]")
    load_s = time.perf_counter() - t0
    rows = []
    for m in (int(x) for x in args.m.split(",")):
        best = {"compiled": float("inf"), "python": float("inf")}
        for _ in range(args.repeat):
            for backend in ("compiled", "python"):  # interleaved: a busy spell hits both
                best[backend] = min(best[backend], median_us(_law(backend), m))
        rows.append(
            {
                "m": m,
                "compiled_us": round(best["compiled"], 2),
                "python_us": round(best["python"], 2),
                "target_us": _target_us(m),
            }
        )
    if args.json:
        print(json.dumps({"kernel_load_s": round(load_s, 3), "rows": rows}, indent=2))
        return 0
    print("default law (holonomic + CBF filter), median us per evaluation")
    print(f"compiled kernel load/compile: {load_s:.2f} s")
    print(f"{'m':>6} {'compiled us':>12} {'target':>7} {'python us':>10} {'ratio':>6}")
    for r in rows:
        target = "" if r["target_us"] is None else f"{r['target_us']:.0f}"
        ratio = r["python_us"] / r["compiled_us"]
        print(
            f"{r['m']:>6} {r['compiled_us']:>12.2f} {target:>7} {r['python_us']:>10.2f}"
            f" {ratio:>6.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
