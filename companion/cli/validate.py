"""``companion validate CONFIG...``: check mission, scenario and Zenoh files without flying.

Each file is validated as the daemon would load it: the schema (every bad field with its path),
then the checks the schema cannot express (`companion.config.checks`). The kind of a YAML file
is read from its keys (a scenario has ``goal:``, a mission never does) unless ``--kind`` says;
``.json5`` / ``.json`` files are Zenoh configs, checked by Zenoh itself. Missions get the same
``$BLF_*`` and command-line overrides as ``companion run``.

Exit code 0 and one summary line per file on stdout, or exit code 2 with every error of every
bad file on stderr (the good files still get their line). Nothing is started.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from companion.cli.run import add_override_options, field_overrides
from companion.config import read_yaml, validate
from companion.config.checks import check_mission, scenario_problems
from companion.config.mission import Mission
from companion.config.overrides import collect_overrides, load_mission_with
from companion.config.scenario import ScenarioConfig
from companion.errors import CompanionError, ConfigError


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def mission_line(m: Mission) -> str:
    """One line saying what a valid mission will do."""
    c = m.config
    scripted = len(c.obstacles) + (
        len(m.scenario.obstacles) if m.scenario is not None and c.obstacles_from != "tracks" else 0
    )
    obstacles = {
        "scripted": _plural(scripted, "scripted obstacle"),
        "tracks": "obstacles from Zenoh tracks",
        "both": f"{_plural(scripted, 'scripted obstacle')} + Zenoh tracks",
    }[c.obstacles_from]
    fence = c.geofence.type if c.geofence is not None else "none"
    return (
        f"mission {c.name}: {c.autopilot} over {c.connection.url}, {_plural(len(m.goals), 'goal')}"
        f", {obstacles}, engagement {c.engagement}, end {c.end_action}, "
        f"{c.control.rate_hz:g} Hz, geofence {fence}, "
        f"signing {'on' if c.connection.signing is not None else 'off'}"
    )


def scenario_line(s: ScenarioConfig) -> str:
    """One line saying what a valid scenario holds."""
    goal = ", ".join(f"{v:g}" for v in s.goal.pos_ned_m)
    return (
        f"scenario {s.name}: {_plural(len(s.obstacles), 'obstacle')}, goal ({goal}) m NED, "
        f"law {s.controller.law}, sim {s.sim.duration_s:g} s {s.sim.plant}"
    )


def check_file(path: Path, kind: str, args: argparse.Namespace) -> str:
    """Validate one file; return its summary line.

    Raises:
        CompanionError: it is not valid (a `ConfigError` lists every field).
    """
    if kind == "auto" and path.suffix in (".json5", ".json"):
        kind = "zenoh"
    if kind == "zenoh":
        from companion.config.tracks import ZenohConfig
        from companion.tracks.zenoh_io import build_zenoh_config

        conf = build_zenoh_config(ZenohConfig.model_validate({"config_file": str(path)}))
        return f"zenoh config: mode {conf.get_json('mode')}"
    if kind == "auto":
        kind = "scenario" if "goal" in read_yaml(path) else "mission"
    if kind == "scenario":
        scenario = validate(ScenarioConfig, read_yaml(path), str(path))
        problems = scenario_problems(scenario)
        if problems:
            raise ConfigError(str(path), problems)
        return scenario_line(scenario)
    mission = load_mission_with(path, collect_overrides(field_overrides(args)))
    return mission_line(check_mission(mission))


def handler(args: argparse.Namespace) -> int:
    """Validate every file; 0 if all are good, 2 otherwise."""
    bad = 0
    for name in args.configs:
        path = Path(name)
        try:
            line = check_file(path, args.kind, args)
        except CompanionError as exc:
            bad += 1
            print(f"companion: {exc}", file=sys.stderr)
            continue
        print(f"{path}: ok: {line}")
    return 2 if bad else 0


def register(subparsers: Any) -> None:
    """Add the ``validate`` subcommand."""
    p = subparsers.add_parser(
        "validate",
        help="check mission / scenario / Zenoh config files (exit 2 naming every bad field)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("configs", nargs="+", metavar="CONFIG", help="files to check")
    p.add_argument("--kind", choices=("auto", "mission", "scenario", "zenoh"), default="auto",
                   help="what the files are (auto: from the extension and keys)")  # fmt: skip
    add_override_options(p)
    p.set_defaults(handler=handler)
