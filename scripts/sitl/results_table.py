#!/usr/bin/env python3
"""The README's results table of the real-autopilot tier, from a ``SITL_RESULTS`` file.

Each case of ``tests/sitl`` appends one JSON line (its outcome and what it measured on the
ground link) to ``$SITL_RESULTS``; the newest line per case and autopilot wins.

    SITL_RESULTS=out/sitl.jsonl ARDUPILOT_SITL_BIN=... .venv/bin/pytest tests/sitl -m sitl
    python scripts/sitl/results_table.py out/sitl.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any


def _m(row: dict[str, Any], key: str) -> str:
    value = row.get(key)
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "" if value is None else "never"
    return f"{value:.2f}"


def main() -> int:
    """CLI."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("results", type=Path)
    args = p.parse_args()
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for line in args.results.read_text(encoding="utf-8").splitlines():
        if line.strip():
            row = json.loads(line)
            rows[(row["case"], row.get("autopilot", ""))] = row
    print("| case | autopilot | result | min clearance (m) | stopping distance (m) "
          "| hold error max (m) | other |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    # The other numbers worth a column's glance; the JSON lines keep everything.
    other_keys = ("time_to_goal_s", "speed_at_kill_m_s", "speed_at_term_m_s",
                  "left_guided_after_s", "height_drop_m", "final_speed_m_s", "yaw_rate_max_rad_s",
                  "modes_after_pilot", "modes_after_kill", "max_north_m", "min_height_m",
                  "reconnect_after_s", "flown_while_disconnected_m", "drift_in_hold_m")  # fmt: skip
    for (case, _), row in sorted(rows.items()):
        other = ", ".join(
            f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
            for k, v in row.items()
            if k in other_keys and v is not None
        )
        print(
            f"| `{case.removeprefix('test_')}` | {row.get('autopilot', '')} "
            f"{row.get('version', '')} | {row['outcome']} | {_m(row, 'min_clearance_m')} "
            f"| {_m(row, 'stopping_distance_m')} | {_m(row, 'hold_error_max_m')} | {other} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
