"""Step compute of the default law's obstacle predictions, side by side in one process.

The default (second-order prediction with the turn factor on each obstacle's time to contact,
and the evasion backup), ``default_no_evade`` (the same without the backup: the previous
default), ``default_fixed_t`` (the turn factor on a fixed 1.3 s), ``default_raw`` (the
estimate without the turn factor) and ``default_cv`` (constant-velocity obstacles, the
default when the issue was filed) fly the same stress scenarios, interleaved scenario
by scenario on each plant, so that a change of load on the machine falls on all of them alike.
Every control step is timed (``perf_counter`` around the law's ``step``, as in the campaign);
the table gives the median, mean and p99 per step and the ratios of the medians and of the
means to ``default_cv`` (the backup runs on few ticks: it moves the mean and the tail, not
the median). The variants other than the default fly without the backup.

Usage: .venv/bin/python bench/bench_prediction.py [--n 40] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion import campaign

LAWS = ("default", "default_no_evade", "default_fixed_t", "default_raw", "default_cv")
PLANTS = ("kinematic", "lagged")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="stress scenarios (default 40)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    steps: dict[tuple[str, str], list[np.ndarray[tuple[int], np.dtype[np.float32]]]] = {
        (law, plant): [] for law in LAWS for plant in PLANTS
    }
    for i in range(args.n):
        sc = campaign.generate_stress_scenario(args.seed, i)
        for plant in PLANTS:
            for law in LAWS:
                out = campaign.run_one(sc, law, plant, clock=time.perf_counter)
                steps[(law, plant)].append(out.step_seconds())
    rows = []
    for plant in PLANTS:
        cv = np.concatenate(steps[("default_cv", plant)])
        ref, ref_mean = float(np.median(cv)), float(np.mean(cv))
        for law in LAWS:
            s = np.concatenate(steps[(law, plant)])
            med = float(np.median(s))
            rows.append(
                {
                    "law": law,
                    "plant": plant,
                    "steps": int(s.size),
                    "median_us": round(med * 1e6, 1),
                    "mean_us": round(float(np.mean(s)) * 1e6, 1),
                    "p99_us": round(float(np.quantile(s, 0.99)) * 1e6, 1),
                    "ratio_to_cv": round(med / ref, 2),
                    "mean_ratio_to_cv": round(float(np.mean(s)) / ref_mean, 2),
                }
            )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"stress seed {args.seed}, {args.n} scenarios, interleaved in one process")
    print(
        f"{'law':<16} {'plant':<10} {'steps':>7} {'median us':>10} {'mean us':>8} {'p99 us':>8}"
        f" {'median / cv':>12} {'mean / cv':>10}"
    )
    for r in rows:
        print(
            f"{r['law']:<16} {r['plant']:<10} {r['steps']:>7} {r['median_us']:>10.1f}"
            f" {r['mean_us']:>8.1f} {r['p99_us']:>8.1f} {r['ratio_to_cv']:>12.2f}"
            f" {r['mean_ratio_to_cv']:>10.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
