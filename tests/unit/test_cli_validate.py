"""`companion validate`, the semantic checks, and the overrides from the command line and env.

Every shipped config validates; a table of broken configs each fails with its field path and
exit code 2, and `companion run` refuses each without sending a single packet.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.cli import main
from companion.config.overrides import collect_overrides, load_mission_with
from companion.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "configs").rglob("*.yaml")) + sorted((ROOT / "configs").rglob("*.json5"))
SCENARIO = ROOT / "configs" / "paper_exp1.yaml"


@pytest.fixture(autouse=True)
def _no_operator_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("BLF_MISSION", "BLF_CONNECTION_URL", "BLF_LOG_LEVEL", "BLF_LOG_FORMAT"):
        monkeypatch.delenv(name, raising=False)


def test_every_config_in_configs_validates(capsys: pytest.CaptureFixture[str]) -> None:
    assert len(CONFIGS) >= 7
    assert main(["validate", *map(str, CONFIGS)]) == 0
    out = capsys.readouterr()
    lines = out.out.splitlines()
    assert len(lines) == len(CONFIGS), out
    for path, line in zip(CONFIGS, lines, strict=True):
        assert line.startswith(f"{path}: ok: ")
    assert "mission sec41-px4: px4 over udpin:127.0.0.1:14540, 1 goal, 3 scripted obstacles" in (
        out.out
    )
    assert "scenario paper-exp1: 2 obstacles" in out.out


def mission(**fields: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "name": "broken", "scenario": str(SCENARIO),
        "connection": {"url": "udpout:127.0.0.1:{port}", "connect_timeout_s": 1.0},
    }  # fmt: skip
    base.update(fields)
    return base


STATIC = {"id": "pole", "radius_m": 1.0, "motion": {"type": "static", "pos_ned_m": [4, 0, -2]}}
BROKEN: list[tuple[str, dict[str, Any], str, str]] = [
    # (name, mission, field path in the error, words of the reason)
    ("loop rate of 0", mission(control={"rate_hz": 0}), "control.rate_hz", "greater than 0"),
    ("pose rate of 0", mission(control={"pose_rate_hz": 0}), "control.pose_rate_hz",
     "greater than 0"),
    ("unknown key", mission(engagment="auto"), "engagment", "Extra inputs"),
    ("bad url", mission(connection={"url": "udp:localhost"}), "connection.url", "udpin"),
    ("negative timeout", mission(failsafe={"pose_timeout_s": -1}), "failsafe.pose_timeout_s",
     "greater than 0"),
    ("goal in a static zone",
     mission(obstacles=[STATIC], goals=[{"pos_ned_m": [4.5, 0, -2]}]), "goals[0].pos_ned_m",
     "inside the safety zone of static obstacle 'pole'"),
    ("goal outside the fence",
     mission(goals=[{"pos_ned_m": [40, 0, -2]}],
             geofence={"type": "cylinder", "radius_m": 30, "max_height_m": 10}),
     "goals[0].pos_ned_m", "outside the geofence"),
    ("takeoff above the fence",
     mission(takeoff_height_m=12, goals=[{"pos_ned_m": [1, 0, -2]}],
             geofence={"type": "box", "min_ned_m": [-9, -9, -10], "max_ned_m": [9, 9, 1]}),
     "takeoff_height_m", "above the geofence's ceiling (10 m"),
    ("pose timeout under two pose periods",
     mission(control={"pose_rate_hz": 5}, failsafe={"pose_timeout_s": 0.3}),
     "failsafe.pose_timeout_s", "shorter than two pose periods"),
    ("no goal", {**mission(), "scenario": None}, "goals", "at least one goal"),
]  # fmt: skip


def write(tmp_path: Path, name: str, data: dict[str, Any], port: int) -> Path:
    text = yaml.safe_dump(data).replace("{port}", str(port))
    path = tmp_path / (name.replace(" ", "_") + ".yaml")
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def listener() -> Any:
    """A UDP socket where the broken missions point their link: it must hear nothing."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    yield sock
    sock.close()


@pytest.mark.parametrize(("name", "data", "field", "reason"), BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_config_fails_with_its_field_path_and_nothing_starts(
    name: str, data: dict[str, Any], field: str, reason: str, tmp_path: Path,
    listener: socket.socket, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    path = write(tmp_path, name, data, listener.getsockname()[1])
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"  {field}: " in err and reason in err, err
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"  {field}: " in err and reason in err, err
    with pytest.raises(BlockingIOError):
        listener.recv(4096)  # no heartbeat, no packet: the daemon never started


def test_validate_reports_every_bad_file_and_still_summarises_the_good_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = write(tmp_path, "two errors", mission(engagement="sometimes",
                                                failsafe={"overrun_streak": 0}), 9)  # fmt: skip
    good = ROOT / "configs" / "missions" / "sec41_px4.yaml"
    assert main(["validate", str(bad), str(good)]) == 2
    out = capsys.readouterr()
    assert "  engagement: " in out.err and "  failsafe.overrun_streak: " in out.err
    assert out.out.startswith(f"{good}: ok: mission sec41-px4")


def test_a_scenario_with_its_goal_inside_a_static_obstacle_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scen = yaml.safe_load(SCENARIO.read_text())
    at_goal = {"type": "static", "pos_ned_m": scen["goal"]["pos_ned_m"]}
    scen["obstacles"].append({**STATIC, "motion": at_goal})
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(scen))
    assert main(["validate", str(path)]) == 2
    assert "  goal.pos_ned_m: the goal is inside the safety zone" in capsys.readouterr().err


def test_overrides_win_over_the_file_and_the_command_line_over_the_environment(
    tmp_path: Path,
) -> None:
    path = write(tmp_path, "m", mission(log={"level": "warning"}), 9)
    env = {"BLF_CONNECTION_URL": "tcp:127.0.0.1:5760", "BLF_LOG_LEVEL": "DEBUG"}
    m = load_mission_with(path, collect_overrides(env=env))
    assert m.config.connection.url == "tcp:127.0.0.1:5760"
    assert m.config.log.level == "debug"
    cli = {("connection", "url"): ("--url", "udpin:127.0.0.1:14550")}
    m = load_mission_with(path, collect_overrides(cli, env))
    assert m.config.connection.url == "udpin:127.0.0.1:14550"
    assert m.config.connection.connect_timeout_s == 1.0  # the rest of the section stays


def test_a_bad_override_names_the_field_and_where_it_came_from(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, "m", mission(), 9)
    with pytest.raises(ConfigError) as err:
        load_mission_with(path, collect_overrides(env={"BLF_CONNECTION_URL": "serial:"}))
    assert err.value.problems[0][0] == "connection.url (from BLF_CONNECTION_URL)"
    monkeypatch.setenv("BLF_LOG_FORMAT", "xml")
    monkeypatch.setenv("BLF_MISSION", str(path))
    assert main(["run"]) == 2  # the mission comes from $BLF_MISSION
    assert "log.format (from BLF_LOG_FORMAT): Input should be 'text' or 'json'" in (
        capsys.readouterr().err
    )


def test_run_without_a_mission_says_how_to_give_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run"]) == 2
    assert "BLF_MISSION" in capsys.readouterr().err
