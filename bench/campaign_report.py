"""Tables (markdown, CSV) and plots of a campaign with baselines (bench/campaign.py --out)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from companion.campaign import MethodStats, Outcome

COLUMNS = (
    "suite", "law", "plant", "n", "reached %", "collided %", "avoidable", "stuck %",
    "median t s", "p95 t s", "min clear m", "p05 clear m", "median step us", "p99 step us",
    "step / default",
)  # fmt: skip


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f}" if n else "-"


def _num(x: float, fmt: str) -> str:
    return "-" if not math.isfinite(x) else format(x, fmt)


def row_cells(suite: str, s: MethodStats) -> list[str]:
    """One table row as strings (in `COLUMNS` order)."""
    return [
        suite,
        s.law,
        s.plant,
        str(s.n),
        _pct(s.reached, s.n),
        f"{_pct(s.collided, s.n)} ({s.collided})",
        "-" if s.avoidable is None else f"{s.avoidable}/{s.collided}",
        _pct(s.stuck, s.n),
        _num(s.median_time_s, ".1f"),
        _num(s.p95_time_s, ".1f"),
        _num(s.min_clearance_m, ".3f"),
        _num(s.p05_clearance_m, ".3f"),
        _num(1e6 * s.step_median_s, ".1f"),
        _num(1e6 * s.step_p99_s, ".0f"),
        _num(s.step_ratio, ".1f"),
    ]


def markdown(rows: Sequence[tuple[str, MethodStats]], header: str) -> str:
    """A markdown table of the rows, after a header paragraph."""
    lines = [header, "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for suite, s in rows:
        lines.append("| " + " | ".join(row_cells(suite, s)) + " |")
    return "\n".join(lines) + "\n"


def write_csv(path: Path, rows: Sequence[tuple[str, MethodStats]]) -> None:
    """The table as CSV, raw numbers (seconds, metres, counts)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["suite", "law", "plant", "n", "reached", "collided", "avoidable", "stuck",
             "median_time_s", "p95_time_s", "min_clearance_m", "p05_clearance_m",
             "step_median_s", "step_p99_s", "step_ratio"]
        )  # fmt: skip
        for suite, s in rows:
            w.writerow(
                [suite, s.law, s.plant, s.n, s.reached, s.collided,
                 "" if s.avoidable is None else s.avoidable, s.stuck, s.median_time_s,
                 s.p95_time_s, s.min_clearance_m, s.p05_clearance_m, s.step_median_s,
                 s.step_p99_s, s.step_ratio]
            )  # fmt: skip


def write_runs_csv(path: Path, runs: Sequence[tuple[str, Outcome]]) -> None:
    """One line per run."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["suite", "law", "plant", "index", "reached", "time_to_goal_s", "collisions",
             "min_clearance_m", "max_obstacle_speed_m_s", "avoidable", "step_median_s"]
        )  # fmt: skip
        for suite, o in runs:
            steps = o.step_seconds()
            w.writerow(
                [suite, o.law, o.plant, o.index, int(o.summary.reached),
                 "" if o.summary.time_to_goal_s is None else o.summary.time_to_goal_s,
                 o.summary.collisions, o.summary.min_clearance_m, o.max_obstacle_speed_m_s,
                 "" if o.avoidable is None else int(o.avoidable),
                 float(np.median(steps)) if steps.size else ""]
            )  # fmt: skip


def _cells(runs: Sequence[tuple[str, Outcome]]) -> dict[tuple[str, str, str], list[Outcome]]:
    cells: dict[tuple[str, str, str], list[Outcome]] = {}
    for suite, o in runs:
        cells.setdefault((suite, o.plant, o.law), []).append(o)
    return cells


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot(out: Path, runs: Sequence[tuple[str, Outcome]]) -> list[Path]:
    """Clearance histograms, rates against obstacle speed, time-to-goal distributions."""
    cells = _cells(runs)
    panels = sorted({(s, p) for s, p, _ in cells})
    laws = list(dict.fromkeys(law for _, _, law in cells))
    paths = []

    def grid(title: str) -> tuple[plt.Figure, np.ndarray]:
        fig, axes = plt.subplots(
            1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False, sharey=False
        )
        fig.suptitle(title)
        return fig, axes[0]

    fig, axes = grid("Minimum clearance per scenario (negative: a zone was entered)")
    bins = np.linspace(-1.0, 2.0, 61)
    for ax, (suite, plant) in zip(axes, panels, strict=True):
        for law in laws:
            outs = cells.get((suite, plant, law))
            if outs:
                c = np.clip([o.summary.min_clearance_m for o in outs], -1.0, 2.0)
                ax.hist(c, bins=bins, histtype="step", label=f"{law} ({len(outs)})")
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_title(f"{suite}, {plant}")
        ax.set_xlabel("min clearance (m), clipped to [-1, 2]")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("scenarios")
    paths.append(_save(fig, out / "clearance_hist.png"))

    fig, axes = grid("Reached (solid) and collided (dashed) against the fastest obstacle")
    for ax, (suite, plant) in zip(axes, panels, strict=True):
        top = max(o.max_obstacle_speed_m_s for (su, _, _), outs in cells.items() if su == suite
                  for o in outs)  # fmt: skip
        edges = np.linspace(0.0, max(top, 1e-3) * (1.0 + 1e-9), 7)
        mids = 0.5 * (edges[1:] + edges[:-1])
        for k, law in enumerate(laws):
            outs = cells.get((suite, plant, law))
            if not outs:
                continue
            speed = np.array([o.max_obstacle_speed_m_s for o in outs])
            which = np.clip(np.digitize(speed, edges) - 1, 0, len(mids) - 1)
            reached = np.array([o.summary.reached for o in outs], dtype=float)
            hit = np.array([o.summary.collisions > 0 for o in outs], dtype=float)
            color = f"C{k}"
            for values, style in ((reached, "-"), (hit, "--")):
                rate = [
                    100.0 * values[which == b].mean() if (which == b).any() else np.nan
                    for b in range(len(mids))
                ]
                ax.plot(mids, rate, style, color=color, marker="o", ms=3,
                        label=law if style == "-" else None)  # fmt: skip
        ax.set_title(f"{suite}, {plant}")
        ax.set_xlabel("fastest obstacle (m/s)")
        ax.set_ylim(-2, 102)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("% of scenarios")
    paths.append(_save(fig, out / "rates_vs_speed.png"))

    fig, axes = grid("Time to goal (reached scenarios)")
    bins = np.linspace(0.0, 30.0, 61)
    for ax, (suite, plant) in zip(axes, panels, strict=True):
        for law in laws:
            outs = cells.get((suite, plant, law))
            if outs:
                t = [o.summary.time_to_goal_s for o in outs if o.summary.time_to_goal_s]
                ax.hist(t, bins=bins, histtype="step", density=True, label=law)
        ax.set_title(f"{suite}, {plant}")
        ax.set_xlabel("time to goal (s)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("density")
    paths.append(_save(fig, out / "time_to_goal.png"))
    return paths
