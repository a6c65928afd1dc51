"""The systemd notify protocol over real Unix datagram sockets, and the watchdog gate."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.service.sdnotify import Notifier, notify_address, watchdog_interval_s
from companion.service.systemd import ServiceNotify, status_text
from companion.service.watchdog import WatchdogGate


@pytest.fixture
def path_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(1.0)
    yield path, sock
    sock.close()


@pytest.fixture
def abstract_socket() -> Iterator[tuple[str, socket.socket]]:
    name = f"blf-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(1.0)
    yield "@" + name, sock
    sock.close()


def test_notify_socket_values_map_to_addresses() -> None:
    assert notify_address("/run/systemd/notify") == "/run/systemd/notify"
    assert notify_address("@sd-notify") == b"\0sd-notify"
    for unusable in (None, "", "@", "relative/path", "vsock:2:1234"):
        assert notify_address(unusable) is None


def test_messages_reach_a_socket_given_by_path(path_socket: tuple[str, socket.socket]) -> None:
    path, sock = path_socket
    n = Notifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("navigating")
    assert sock.recv(4096) == b"READY=1\nSTATUS=navigating"
    assert n.watchdog() and sock.recv(4096) == b"WATCHDOG=1"
    assert n.stopping() and sock.recv(4096) == b"STOPPING=1"
    assert n.extend_timeout(2.5) and sock.recv(4096) == b"EXTEND_TIMEOUT_USEC=2500000"
    assert n.sent == 4 and n.errors == 0
    n.close()


def test_messages_reach_a_socket_in_the_abstract_namespace(
    abstract_socket: tuple[str, socket.socket],
) -> None:
    name, sock = abstract_socket
    n = Notifier.from_env({"NOTIFY_SOCKET": name})
    assert n.status("holding, goal 1/1\nSTOPPING=1")
    # A newline in a value cannot smuggle in a second assignment.
    assert sock.recv(4096) == b"STATUS=holding, goal 1/1 STOPPING=1"
    n.close()


def test_without_systemd_every_call_is_a_no_op() -> None:
    n = Notifier.from_env({})
    assert not n.enabled and n.watchdog_s is None
    assert not n.ready() and not n.watchdog() and not n.stopping()
    assert n.sent == 0 and n.errors == 0


def test_a_socket_nobody_listens_on_is_counted_never_raised(tmp_path: Path) -> None:
    n = Notifier(str(tmp_path / "gone.sock"), watchdog_s=1.0)
    assert not n.ready()
    assert not n.watchdog()
    assert n.errors == 2 and n.sent == 0


def test_the_watchdog_timeout_comes_from_watchdog_usec_for_our_pid_only() -> None:
    pid = os.getpid()
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}, pid) == 2.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(pid)}, pid) == 2.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, pid) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}, pid) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "soon"}, pid) is None
    assert watchdog_interval_s({}, pid) is None


PERIOD = 0.02


def feed(gate: WatchdogGate, ticks: list[tuple[float, float]], overruns: int = 0) -> list[bool]:
    """Verdicts of the windows closed by ``ticks`` ((wake_s, late_s) pairs)."""
    out = []
    for wake, late in ticks:
        w = gate.observe(wake, late, overruns)
        if w is not None:
            out.append(w.healthy)
    return out


def test_an_on_time_loop_earns_one_keepalive_per_window() -> None:
    gate = WatchdogGate(PERIOD, 0.25)
    verdicts = feed(gate, [(k * PERIOD, 0.0005) for k in range(101)])  # 2 s at 50 Hz
    assert verdicts == [True] * 7  # windows close at 0.26, 0.52, ... 1.82 s


def test_late_ticks_overruns_and_skipped_deadlines_withhold_the_keepalive() -> None:
    gate = WatchdogGate(PERIOD, 0.25)
    # Every tick 15 ms late (over half a period): the loop no longer meets its deadlines.
    assert feed(gate, [(k * PERIOD + 0.015, 0.015) for k in range(30)]) == [False, False]
    gate = WatchdogGate(PERIOD, 0.25)
    # On time, but every other deadline skipped (a tick that takes 1.5 periods).
    ticks = [(2 * k * PERIOD, 0.0) for k in range(20)]
    assert feed(gate, ticks) == [False, False]
    gate = WatchdogGate(PERIOD, 0.25)
    gate.observe(0.0, 0.0, 0)
    # Thirteen on-time wake-ups, but five of those ticks overran.
    verdicts = [gate.observe(k * PERIOD, 0.0, min(k, 5)) for k in range(1, 14)]
    assert [v.healthy for v in verdicts if v is not None] == [False]


def test_one_long_stall_fails_its_window_and_the_loop_recovers_after() -> None:
    gate = WatchdogGate(PERIOD, 0.25)
    ticks = [(k * PERIOD, 0.0) for k in range(14)]  # first window closes healthy at 0.26 s
    ticks.append((1.5, 1.24))  # one tick 1.24 s late: the loop was stuck
    ticks += [(1.5 + k * PERIOD, 0.0) for k in range(1, 30)]
    assert feed(gate, ticks) == [True, False, True, True]


def test_a_few_missed_deadlines_are_tolerated() -> None:
    gate = WatchdogGate(PERIOD, 0.25)
    ticks = [(k * PERIOD, 0.012 if k == 5 else 0.0) for k in range(14)]  # one late tick
    assert feed(gate, ticks) == [True]


def test_status_text_names_state_goal_distance_and_mode() -> None:
    assert (
        status_text("navigating", reason="", goal_index=0, goal_count=3,
                    goal_ned_m=(10.0, 0.0, -3.0), distance_m=4.24, mode="OFFBOARD")
        == "navigating, goal 1/3 (10.0, 0.0, -3.0) m NED, 4.2 m away, mode OFFBOARD"
    )
    assert status_text("failsafe", reason="pose stale", goal_index=1, goal_count=2,
                       goal_ned_m=None, distance_m=float("nan"), mode="") == (
        "failsafe (pose stale), goal 2/2"
    )


def test_ready_once_detected_then_keepalives_only_from_healthy_windows(
    abstract_socket: tuple[str, socket.socket],
) -> None:
    name, sock = abstract_socket
    svc = ServiceNotify(Notifier.from_env({"NOTIFY_SOCKET": name, "WATCHDOG_USEC": "1000000"}),
                        PERIOD, clock=lambda: 0.0)  # fmt: skip
    assert svc.interval_s == 0.25
    sent: list[bytes] = []
    sock.setblocking(False)

    def tick(k: int, *, detected: bool, late: float = 0.0, state: str = "ready") -> None:
        svc.on_tick(wake_s=k * PERIOD, late_s=late, overruns=0, detected=detected, state=state,
                    reason="", goal_index=0, status=lambda: state)  # fmt: skip
        while True:
            try:
                sent.append(sock.recv(4096))
            except BlockingIOError:
                break

    for k in range(14):  # not detected yet: the start timeout is extended, no READY
        tick(k, detected=False, state="connecting")
    assert sent == [b"STATUS=connecting", b"EXTEND_TIMEOUT_USEC=750000"]
    sent.clear()
    tick(14, detected=True, state="waiting_for_position")
    assert sent == [b"READY=1\nSTATUS=waiting_for_position"]
    sent.clear()
    for k in range(15, 60):
        tick(k, detected=True, state="waiting_for_position")
    assert sent.count(b"WATCHDOG=1") == 3 and svc.keepalives == 3
    sent.clear()
    for k in range(60, 120):  # every tick late: nothing but a status refresh
        tick(k, detected=True, late=0.015, state="waiting_for_position")
    assert b"WATCHDOG=1" not in sent and svc.withheld >= 3
