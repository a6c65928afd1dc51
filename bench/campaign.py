"""Safety campaign: collisions / reached / clearance per law and plant over seeded scenarios.

``--suite standard`` (default) flies `companion.campaign.generate_scenario`; ``--suite stress``
the fast-obstacle family (`generate_stress_scenario`, obstacles up to the vehicle's 3 m/s);
``--suite keep_in`` flies the keep-in family (a floor and a fence, obstacles pushing toward both)
with the default law and the default law without its keep-in terms (``default_no_keep_in``),
and reports the scenarios in which the vehicle went below the minimum height or outside the
fence.

``--all`` is the methods comparison: the default law and the baselines (``apf``, ``nmpc``) on
the standard and stress suites, both plants, every control step timed, every collision
classified by the escape oracle; NMPC flies only the first ``--nmpc-n`` scenarios of each
suite (it is ~1000x slower). It writes ``--out`` (default out/campaign): results.md,
results.csv, runs.csv, the plots, and the collided scenarios as JSON (``--replay`` flies them
again, bit for bit).

Usage: .venv/bin/python bench/campaign.py [--suite standard|stress|keep_in] [--n N] [--seed S]
           [--laws a,b] [--plants a,b] [--workers W] [--json] [--time] [--classify]
           [--out DIR] [--all [--nmpc-n N]] [--replay FILE]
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
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import campaign_report as report_cols
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from companion import campaign
from companion.control.registry import available_laws

GENERATORS = {
    "standard": campaign.generate_scenario,
    "stress": campaign.generate_stress_scenario,
    "keep_in": campaign.generate_keep_in_scenario,
}
METHODS = ("default", "apf", "nmpc")  # --all: our default and the baselines


def _chunk(
    suite: str,
    seed: int,
    indices: list[int],
    law: str,
    plant: str,
    timed: bool = False,
    classify: bool = False,
) -> list[tuple[str, campaign.Outcome]]:
    generate = GENERATORS[suite]
    clock = time.perf_counter if timed else None
    return [
        (suite, campaign.run_one(generate(seed, i), law, plant, clock=clock, classify=classify))
        for i in indices
    ]


def _chunk_saved(
    scenarios: list[campaign.Scenario], law: str, plant: str, timed: bool, classify: bool
) -> list[tuple[str, campaign.Outcome]]:
    clock = time.perf_counter if timed else None
    return [
        ("replay", campaign.run_one(sc, law, plant, clock=clock, classify=classify))
        for sc in scenarios
    ]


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
    ap.add_argument("--time", action="store_true", help="time every control step")
    ap.add_argument("--classify", action="store_true", help="escape oracle on each collision")
    ap.add_argument("--out", type=Path, help="write tables, runs, plots and collided scenarios")
    ap.add_argument("--all", action="store_true", help="default + baselines, standard + stress")
    ap.add_argument("--nmpc-n", type=int, default=50, help="scenarios per suite for nmpc")
    ap.add_argument("--replay", type=Path, help="fly the scenarios saved in this JSON file")
    args = ap.parse_args()
    suites = ["standard", "stress"] if args.all else [args.suite]
    if args.all:
        args.laws = args.laws or ",".join(METHODS)
        args.out = args.out or Path("out/campaign")
        args.time = args.classify = True
    report = args.out is not None or args.time
    if args.laws is None:
        keep_in_laws = f"default,{campaign.NO_KEEP_IN}"
        args.laws = keep_in_laws if args.suite == "keep_in" else ",".join(available_laws())
    laws = [s for s in args.laws.split(",") if s]
    plants = [s for s in args.plants.split(",") if s]
    cells = [(law, plant) for law in laws for plant in plants]
    saved: list[campaign.Scenario] = []
    if args.replay is not None:
        saved = [campaign.scenario_from_dict(d) for d in json.loads(args.replay.read_text())]
        suites = ["replay"]
    jobs: list[tuple[Any, ...]] = []
    for suite in suites:
        for law, plant in cells:
            n = len(saved) if saved else (min(args.n, args.nmpc_n) if law == "nmpc" else args.n)
            chunk = 2 if law == "nmpc" else 25
            for a in range(0, n, chunk):
                idx = list(range(a, min(a + chunk, n)))
                jobs.append((suite, law, plant, idx))
    jobs.sort(key=lambda j: j[1] != "nmpc")  # the slowest first: no long tail at the end
    total = sum(len(j[3]) for j in jobs)
    err = Console(stderr=True)
    runs: list[tuple[str, campaign.Outcome]] = []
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
        task = bar.add_task("campaign", total=total)
        futures = []
        for suite, law, plant, idx in jobs:
            if saved:
                subset = [saved[i] for i in idx]
                futures.append(
                    pool.submit(_chunk_saved, subset, law, plant, args.time, args.classify)
                )
            else:
                futures.append(
                    pool.submit(_chunk, suite, args.seed, idx, law, plant, args.time, args.classify)
                )
        step = max(1, total // 10)
        for fut in as_completed(futures):
            res = fut.result()
            before = len(runs)
            runs.extend(res)
            bar.advance(task, len(res))
            if not err.is_terminal and not args.json and len(runs) // step > before // step:
                # rich draws no live bar without a terminal: a plain line every 10 %.
                print(f"{len(runs)}/{total} runs", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    order = {cell: k for k, cell in enumerate(cells)}
    suite_order = {s: k for k, s in enumerate(suites)}
    runs.sort(key=lambda r: (suite_order[r[0]], order[(r[1].law, r[1].plant)], r[1].index))
    if report:
        return _report(args, suites, runs, wall, saved)
    outcomes = [o for _, o in runs]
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


def _report(
    args: argparse.Namespace,
    suites: list[str],
    runs: list[tuple[str, campaign.Outcome]],
    wall: float,
    saved: list[campaign.Scenario],
) -> int:
    """The methods table (rich on stdout, or JSON) and, with --out, the files."""
    rows = [
        (suite, s)
        for suite in suites
        for s in campaign.method_stats([o for su, o in runs if su == suite])
    ]
    nmpc = any(s.law == "nmpc" for _, s in rows)
    header = (
        f"Campaign {', '.join(suites)}: seed {args.seed}, N = {args.n} per suite"
        + (f" (nmpc: the first {min(args.n, args.nmpc_n)})" if nmpc and not saved else "")
        + f", {args.workers} workers, {wall:.0f} s wall. Step compute measured in the same run"
        " (perf_counter around each law evaluation, all workers busy)."
    )
    if args.json:
        print(json.dumps({"wall_s": round(wall, 1), "header": header,
                          "rows": [{"suite": su, **dataclasses.asdict(s)} for su, s in rows]},
                         indent=2))  # fmt: skip
    else:
        table = Table(title=header)
        for col in report_cols.COLUMNS:
            table.add_column(col, justify="left" if col in ("suite", "law", "plant") else "right")
        for su, s in rows:
            table.add_row(*report_cols.row_cells(su, s))
        Console(width=200).print(table)
    if args.out is not None:
        out: Path = args.out
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.md").write_text(report_cols.markdown(rows, header))
        report_cols.write_csv(out / "results.csv", rows)
        report_cols.write_runs_csv(out / "runs.csv", runs)
        written = report_cols.plot(out, runs)
        for suite in suites:
            if suite == "keep_in":
                continue
            hit = sorted({o.index for su, o in runs if su == suite and o.summary.collisions})
            if suite == "replay" or not hit:
                continue
            generate = GENERATORS[suite]
            dumped = [campaign.scenario_to_dict(generate(args.seed, i)) for i in hit]
            (out / f"collided_{suite}.json").write_text(json.dumps(dumped))
        print(f"wrote {out}/results.md, results.csv, runs.csv, "
              + ", ".join(p.name for p in written), file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
