"""Safety campaign: collisions / reached / clearance per law and plant over seeded scenarios.

``--suite standard`` (default) flies `companion.campaign.generate_scenario`; ``--suite keep_in``
flies the keep-in family (a floor and a fence, obstacles pushing toward both) with the default
law and the default law without its keep-in terms (``default_no_keep_in``), and reports the
scenarios in which the vehicle went below the minimum height or outside the fence.

Usage: .venv/bin/python bench/campaign.py [--suite standard|keep_in] [--n N] [--seed S]
                                          [--laws a,b] [--plants a,b] [--workers W] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from companion import campaign
from companion.control.registry import available_laws

GENERATORS = {
    "standard": campaign.generate_scenario,
    "keep_in": campaign.generate_keep_in_scenario,
}


def _chunk(
    suite: str, seed: int, indices: list[int], law: str, plant: str
) -> list[campaign.Outcome]:
    generate = GENERATORS[suite]
    return [campaign.run_one(generate(seed, i), law, plant) for i in indices]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", choices=tuple(GENERATORS), default="standard")
    ap.add_argument("--n", type=int, default=500, help="scenarios (default 500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--laws", help=f"default: all laws; with --suite keep_in: default,{campaign.NO_KEEP_IN}"
    )
    ap.add_argument("--plants", default="kinematic,lagged")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", action="store_true", help="machine-readable output")
    args = ap.parse_args()
    if args.laws is None:
        keep_in_laws = f"default,{campaign.NO_KEEP_IN}"
        args.laws = keep_in_laws if args.suite == "keep_in" else ",".join(available_laws())
    laws = [s for s in args.laws.split(",") if s]
    plants = [s for s in args.plants.split(",") if s]
    cells = [(law, plant) for law in laws for plant in plants]
    chunk = 25
    jobs = [
        (law, plant, list(range(a, min(a + chunk, args.n))))
        for law, plant in cells
        for a in range(0, args.n, chunk)
    ]
    err = Console(stderr=True)
    outcomes: list[campaign.Outcome] = []
    t0 = time.perf_counter()
    with (
        Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total}"),
            TimeRemainingColumn(),
            console=err,
            disable=args.json and not err.is_terminal,
        ) as bar,
        ProcessPoolExecutor(max_workers=args.workers) as pool,
    ):
        task = bar.add_task("campaign", total=args.n * len(cells))
        futures = [
            pool.submit(_chunk, args.suite, args.seed, idx, law, plant) for law, plant, idx in jobs
        ]
        total = args.n * len(cells)
        step = max(1, total // 10)
        for fut in as_completed(futures):
            res = fut.result()
            before = len(outcomes)
            outcomes.extend(res)
            bar.advance(task, len(res))
            if not err.is_terminal and not args.json and len(outcomes) // step > before // step:
                # rich draws no live bar without a terminal: a plain line every 10 %.
                print(f"{len(outcomes)}/{total} runs", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    order = {cell: k for k, cell in enumerate(cells)}
    outcomes.sort(key=lambda o: (order[(o.law, o.plant)], o.index))
    stats = campaign.aggregate(outcomes)
    if args.json:
        print(
            json.dumps(
                {
                    "suite": args.suite,
                    "n": args.n,
                    "seed": args.seed,
                    "wall_s": round(wall, 1),
                    "cells": [dataclasses.asdict(s) for s in stats],
                },
                indent=2,
            )
        )
        return 0
    title = f"Safety campaign ({args.suite}): N = {args.n}, seed = {args.seed}, {wall:.0f} s wall"
    table = Table(title=title)
    columns = [
        "law", "plant", "collided", "contacts", "reached", "min clear m", "p05 clear m",
        "median t s",
    ]  # fmt: skip
    keep_in = args.suite == "keep_in"
    if keep_in:
        columns += ["below floor", "outside fence", "min floor m", "min fence m"]
    for col in columns:
        table.add_column(col, justify="left" if col in ("law", "plant") else "right")
    for s in stats:
        row = [
            s.law,
            s.plant,
            f"{s.collided}/{s.n}",
            str(s.contacts),
            f"{s.reached}/{s.n}",
            f"{s.min_clearance_m:.3f}",
            f"{s.p05_clearance_m:.3f}",
            f"{s.median_time_to_goal_s:.1f}",
        ]
        if keep_in:
            row += [
                f"{s.floor_violations}/{s.n}",
                f"{s.fence_violations}/{s.n}",
                f"{s.min_floor_margin_m:.3f}",
                f"{s.min_fence_margin_m:.3f}",
            ]
        table.add_row(*row)
    Console(width=180).print(table)
    for s in stats:
        if s.failed_indices:
            shown = ", ".join(map(str, s.failed_indices[:20]))
            more = " ..." if len(s.failed_indices) > 20 else ""
            print(f"{s.law}/{s.plant} failed scenarios: {shown}{more}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
