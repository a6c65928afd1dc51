"""Per-flight logs with rotation, the status socket, and the daemon's log format."""

from __future__ import annotations

import asyncio
import io
import json
import logging
import math
import os
import socket
from pathlib import Path

import numpy as np
import pytest

from companion.cli.logs import JournalFormatter, configure_logging, stream_is_journal
from companion.errors import CompanionError
from companion.flightlog import TickRecord, read_trace, sidecar_path
from companion.flights import FlightRecorder, flight_files
from companion.service.status import StatusServer, encode_status, read_status_socket
from companion.types import Obstacles


def record(t_s: float, armed: bool, state: str = "navigating", x: float = 0.0) -> TickRecord:
    return TickRecord(
        t_s=t_s, state=state, goal_index=0, mode="OFFBOARD", armed=armed,
        pos_ned_m=np.array([x, 0.0, -2.0]), vel_ned_m_s=np.array([1.0, 0.0, 0.0]), yaw_rad=0.0,
        pose_age_s=0.01, goal_ned_m=np.array([10.0, 0.0, -2.0]), setpoint="control",
        command=None, v1=math.nan, h_min_m2=math.nan, phase="", limits_active=(),
        obstacles=Obstacles(np.array([[x, 3.0, -2.0]]), np.zeros((1, 3)), np.array([1.0]),
                            ids=("pole",)),
        late_s=0.0, compute_s=0.0005, overruns=0,
    )  # fmt: skip


def fly(rec: FlightRecorder, t0: float, seconds: float = 1.0) -> None:
    """Arm, fly ``seconds`` at 50 Hz along north at 1 m/s, disarm."""
    n = int(seconds * 50)
    rec.write(record(t0 - 0.02, False, "ready"))
    for k in range(n):
        rec.write(record(t0 + k * 0.02, True, "failsafe" if k == n // 2 else "navigating",
                         x=k * 0.02))  # fmt: skip
    rec.write(record(t0 + n * 0.02, False, "arrived", x=n * 0.02))


def test_one_file_per_flight_from_arming_to_disarming_with_a_summary_line(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = FlightRecorder(tmp_path / "logs", ["pole"], max_flights=10, max_total_bytes=10**9,
                         utc_clock=lambda: 1_750_000_000.0)  # fmt: skip
    with caplog.at_level(logging.INFO, logger="companion.flights"):
        rec.write(record(0.0, False, "ready"))  # on the ground: nothing recorded
        assert flight_files(tmp_path / "logs") == []
        fly(rec, 1.0)
        fly(rec, 5.0, seconds=0.5)
    files = flight_files(tmp_path / "logs")
    assert [seq for seq, _ in files] == [1, 2]
    assert files[0][1].name == "flight-00001-20250615T150640Z.csv"
    trace = read_trace(files[0][1])
    assert trace.t_s.shape == (51,)  # 50 armed rows and the disarming one
    lines = [r.getMessage() for r in caplog.records if "ended" in r.getMessage()]
    assert len(lines) == 2
    assert lines[0].startswith(
        "flight 1 ended (disarmed) after 1.0 s: 1.0 m flown, max speed 1.0 m/s, min clearance "
        "2.00 m (pole), states navigating > failsafe > navigating > arrived, 1 failsafes"
    )
    assert str(files[0][1]) in lines[0]


def test_rotation_keeps_the_newest_flights_within_count_and_size(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    rec = FlightRecorder(logs, ["pole"], max_flights=3, max_total_bytes=10**9)
    for k in range(5):
        fly(rec, 10.0 * k, seconds=0.2)
    assert [seq for seq, _ in flight_files(logs)] == [3, 4, 5]
    size = sum(p.stat().st_size for _, p in flight_files(logs))
    # A size limit just under two flights keeps one, even a new, larger one is never deleted.
    small = FlightRecorder(logs, ["pole"], max_flights=100, max_total_bytes=int(size * 0.6))
    assert [seq for seq, _ in flight_files(logs)] == [5]
    fly(small, 100.0, seconds=2.0)
    assert [seq for seq, _ in flight_files(logs)] == [6]  # numbering goes on, never reused
    assert not any(sidecar_path(p).exists() for _, p in flight_files(logs))


def test_an_unwritable_directory_costs_the_log_not_the_flight(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = FlightRecorder(tmp_path / "logs", [], max_flights=3, max_total_bytes=10**9)
    # A file where the next flight's log should go: opening it fails whoever we are.
    (tmp_path / "logs").rmdir()
    (tmp_path / "logs").write_text("not a directory")
    with caplog.at_level(logging.ERROR, logger="companion.flights"):
        fly(rec, 0.0)
    assert rec.failed is not None and len(caplog.records) == 1


@pytest.mark.asyncio
async def test_the_status_socket_serves_one_json_line_and_reads_nothing(tmp_path: Path) -> None:
    path = tmp_path / "status.sock"
    status = {"v": 1, "summary": {"state": "navigating", "dist_to_goal_m": math.nan}}
    server = StatusServer(path, lambda: status)
    await server.start()
    try:
        assert oct(path.stat().st_mode & 0o777) == "0o660"
        got = await asyncio.to_thread(read_status_socket, path)
        assert got == {"v": 1, "summary": {"state": "navigating", "dist_to_goal_m": None}}
        # A second daemon on the same socket is refused: two must not fly one vehicle.
        with pytest.raises(CompanionError, match="another daemon is running"):
            await StatusServer(path, dict).start()
    finally:
        await server.close()
    assert not path.exists()
    with pytest.raises(CompanionError, match="no daemon status socket"):
        read_status_socket(path)


@pytest.mark.asyncio
async def test_a_stale_socket_file_from_a_crashed_daemon_is_replaced(tmp_path: Path) -> None:
    path = tmp_path / "status.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # the file stays, nobody listens
    server = StatusServer(path, lambda: {"summary": {}})
    await server.start()
    try:
        assert (await asyncio.to_thread(read_status_socket, path))["summary"] == {}
    finally:
        await server.close()


def test_a_silent_socket_is_a_timeout_not_a_hang(tmp_path: Path) -> None:
    path = tmp_path / "status.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(path))
    srv.listen(1)  # accepts (backlog) but never answers: a stalled daemon loop
    try:
        with pytest.raises(CompanionError, match=r"did not answer within 0\.3 s"):
            read_status_socket(path, timeout_s=0.3)
    finally:
        srv.close()


def test_encode_status_has_no_nan() -> None:
    assert json.loads(encode_status({"a": math.inf, "b": [1.0, math.nan]})) == {
        "a": None, "b": [1.0, None]}  # fmt: skip


def journal_file(tmp_path: Path) -> tuple[io.TextIOWrapper, dict[str, str]]:
    fh = (tmp_path / "journal").open("w+")
    st = os.fstat(fh.fileno())
    return fh, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}


def test_the_journal_stream_is_recognised_by_device_and_inode(tmp_path: Path) -> None:
    fh, env = journal_file(tmp_path)
    other = (tmp_path / "other").open("w")
    assert stream_is_journal(fh, env)
    assert not stream_is_journal(other, env)
    assert not stream_is_journal(fh, {})
    fh.close()
    other.close()


def test_journal_lines_carry_a_priority_and_no_timestamp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fh, env = journal_file(tmp_path)
    monkeypatch.setenv("JOURNAL_STREAM", env["JOURNAL_STREAM"])
    handler = configure_logging("info", "text", stream=fh)
    try:
        log = logging.getLogger("companion.test")
        log.info("state ready")
        log.warning("failsafe: pose stale")
        try:
            raise ValueError("boom")
        except ValueError:
            log.exception("law raised")
        log.debug("not shown at info")
        handler.flush()
        lines = (tmp_path / "journal").read_text().splitlines()
    finally:
        logging.getLogger().removeHandler(handler)
        fh.close()
    assert lines[0] == "<6>INFO companion.test: state ready"
    assert lines[1] == "<4>WARNING companion.test: failsafe: pose stale"
    assert lines[2] == "<3>ERROR companion.test: law raised"
    assert all(ln.startswith("<3>") for ln in lines[3:]) and "ValueError: boom" in lines[-1]
    assert not any("not shown" in ln for ln in lines)


def test_json_lines_on_request_and_a_time_off_the_journal(tmp_path: Path) -> None:
    out = io.StringIO()
    handler = configure_logging("info", "json", stream=out)
    try:
        logging.getLogger("companion.test").warning("link %s lost", "tcp")
    finally:
        logging.getLogger().removeHandler(handler)
    entry = json.loads(out.getvalue())
    assert entry["level"] == "WARNING" and entry["logger"] == "companion.test"
    assert entry["message"] == "link tcp lost" and entry["time"]
    text = io.StringIO()
    handler = configure_logging("info", "text", stream=text)
    try:
        logging.getLogger("companion.test").info("hello")
    finally:
        logging.getLogger().removeHandler(handler)
    assert text.getvalue().endswith(" INFO companion.test: hello\n")  # time first, off-journal
    assert text.getvalue()[:4].isdigit()


def test_identical_repeats_are_rate_limited_on_the_handler(tmp_path: Path) -> None:
    out = io.StringIO()
    handler = configure_logging("info", "text", stream=out)
    try:
        for _ in range(50):
            logging.getLogger("companion.test").warning("same thing again")
    finally:
        logging.getLogger().removeHandler(handler)
    assert out.getvalue().count("same thing again") == 5


def test_journal_formatter_wraps_any_formatter() -> None:
    rec = logging.LogRecord("x", logging.DEBUG, __file__, 1, "a\nb", None, None)
    assert JournalFormatter(logging.Formatter("%(message)s")).format(rec) == "<7>a\n<7>b"


def test_the_status_session_reaches_the_daemon_and_never_listens(tmp_path: Path) -> None:
    from companion.config.tracks import ZenohConfig
    from companion.tracks.zenoh_io import status_session_config

    peer = ZenohConfig(
        listen_endpoints=("tcp/0.0.0.0:7447",),
        connect_endpoints=("tcp/127.0.0.2:7447",),
        multicast_scouting=False,
    )
    s = status_session_config(peer)
    assert s.listen_endpoints == () and s.mode == "peer" and not s.multicast_scouting
    assert s.connect_endpoints == ("tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447")
    # A daemon whose Zenoh file holds mode, router and TLS: the file keeps them; only the
    # listener is turned off.
    file = tmp_path / "daemon.json5"
    file.write_text('{mode: "client", connect: {endpoints: ["tls/127.0.0.1:7447"]}}')
    s = status_session_config(ZenohConfig(config_file=file))
    # The file keeps everything else, but for the resource limits every session we build has.
    assert s.overrides() == {
        "listen/endpoints": [],
        "transport/link/rx/max_message_size": 65_536,
        "transport/shared_memory/enabled": False,
    }
    own = tmp_path / "gcs.json5"
    own.write_text("{}")
    assert status_session_config(ZenohConfig(config_file=file), str(own)).config_file == own
