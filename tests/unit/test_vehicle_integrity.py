"""`MavlinkVehicle` without sockets: identity lock, pose integrity, reboots, back-off.

Bytes go through the daemon's own receive path (`MavlinkLink._on_data` -> codec -> estimate ->
vehicle), exactly as a socket would deliver them, with no transport open.
"""

from __future__ import annotations

import logging
import random
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.app import Daemon
from companion.commands import RequestStreams, State
from companion.harness.flight import demo_mission
from companion.mavlink.link import Backoff
from companion.mavlink.url import parse_url
from companion.mavlink.vehicle import MavlinkVehicle
from companion.timing import TickTiming

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
OFFBOARD = 0x60000
POSCTL = 0x30000
VEHICLE_ADDR = ("127.0.0.1", 14580)
FAKE_ADDR = ("127.0.0.1", 40000)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Autopilot:
    """Packs what an autopilot (or an impostor claiming to be one) sends."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def heartbeat(self, mode: int = OFFBOARD, autopilot: int = 12) -> bytes:
        data: bytes = self.mav.heartbeat_encode(2, autopilot, 1 | 128, mode, 4).pack(self.mav)
        return data

    def pose(self, t_ms: int, x: float = 0.0) -> bytes:
        pos: bytes = self.mav.local_position_ned_encode(t_ms, x, 0, -5, 0, 0, 0).pack(self.mav)
        att: bytes = self.mav.attitude_encode(t_ms, 0, 0, 0.1, 0, 0, 0).pack(self.mav)
        return pos + att


def udpin_vehicle(clock: Clock, **kwargs: object) -> MavlinkVehicle:
    return MavlinkVehicle(parse_url("udpin:127.0.0.1:14540"), clock=clock, **kwargs)  # type: ignore[arg-type]


def feed(vehicle: MavlinkVehicle, data: bytes, addr: tuple[str, int] | None = VEHICLE_ADDR) -> None:
    vehicle.link._on_data(data, addr)


def test_udpin_locks_the_vehicle_address_and_an_impostor_cannot_take_the_link(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = Clock()
    v = udpin_vehicle(clock)
    real, fake = Autopilot(1, 1), Autopilot(1, 1)  # the impostor even spoofs the ids
    feed(v, real.heartbeat() + real.pose(1000, x=1.0))
    v.poll(clock.t, State.CONNECTING)
    assert v.autopilot == "px4" and v.link.peer == VEHICLE_ADDR and v.link.peer_locked
    with caplog.at_level(logging.WARNING, logger="companion.mavlink.vehicle"):
        for k in range(20):
            clock.t += 0.05
            feed(v, fake.heartbeat(mode=POSCTL) + fake.pose(5000 + k, x=99.0), FAKE_ADDR)
            feed(v, Autopilot(7, 1).heartbeat(), FAKE_ADDR)
    assert v.link.peer == VEHICLE_ADDR  # replies (setpoints, modes) still go to the vehicle
    assert v.in_guided_mode() and v.estimate.custom_mode == OFFBOARD
    assert v.estimate.pos_ned_m is not None and v.estimate.pos_ned_m[0] == 1.0
    c = v.counters()
    assert c["foreign"] == 20 * 4 and c["second_autopilot"] == 40
    # Logged once per 5 s, not 40 times.
    lines = [r for r in caplog.records if "not our vehicle" in r.getMessage()]
    assert len(lines) == 1 and "40000" in lines[0].getMessage()


def test_from_the_vehicle_address_only_the_vehicle_ids_count() -> None:
    # Behind a router the GCS and a second autopilot can share the vehicle's address.
    clock = Clock()
    v = udpin_vehicle(clock)
    feed(v, Autopilot(1, 1).heartbeat() + Autopilot(1, 1).pose(1000, x=1.0))
    feed(v, Autopilot(2, 1).heartbeat(mode=POSCTL) + Autopilot(2, 1).pose(2000, x=9.0))
    feed(v, Autopilot(1, 2).heartbeat(mode=POSCTL))
    assert v.estimate.custom_mode == OFFBOARD and v.estimate.system_id == 1
    assert v.estimate.pos_ned_m is not None and v.estimate.pos_ned_m[0] == 1.0
    assert v.counters()["foreign"] == 4


def test_a_pinned_system_id_waits_for_that_vehicle_and_adopts_its_id() -> None:
    clock = Clock()
    v = udpin_vehicle(clock, vehicle_system_id=3)
    feed(v, Autopilot(1, 1).heartbeat(), FAKE_ADDR)
    v.poll(clock.t, State.CONNECTING)
    assert v.autopilot is None and not v.link.peer_locked
    feed(v, Autopilot(3, 1).heartbeat())
    v.poll(clock.t, State.CONNECTING)
    assert v.autopilot == "px4" and v.estimate.system_id == 3 and v.codec.system_id == 3
    assert v.link.peer == VEHICLE_ADDR and v.counters()["second_autopilot"] == 1


def test_duplicates_and_reordered_samples_are_counted_and_do_not_wake_the_loop() -> None:
    clock = Clock()
    v = udpin_vehicle(clock)
    woken: list[float] = []
    v.set_pose_listener(lambda: woken.append(clock.t))
    ap = Autopilot()
    feed(v, ap.heartbeat())
    feed(v, ap.pose(1000))
    feed(v, ap.pose(1020))
    assert len(woken) == 2
    feed(v, ap.pose(1020))  # duplicate
    feed(v, ap.pose(1000))  # late
    feed(v, ap.pose(1040))
    c = v.counters()
    assert (c["duplicate"], c["reordered"]) == (2, 2)  # position and attitude each
    assert len(woken) == 3


def test_an_autopilot_reboot_forgets_the_pose_and_asks_for_the_streams_again(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = Clock()
    v = udpin_vehicle(clock)
    ap = Autopilot()
    feed(v, ap.heartbeat() + ap.pose(60_000))
    v.poll(clock.t, State.CONNECTING)
    sent: list[object] = []
    v.execute = sent.append  # type: ignore[method-assign]
    with caplog.at_level(logging.WARNING, logger="companion.mavlink.vehicle"):
        feed(v, ap.pose(800))
    assert v.reboots == 1 and not v.estimate.has_pose
    assert any("went back from 60.000 s to 0.800 s" in r.getMessage() for r in caplog.records)
    v.poll(clock.t, State.FAILSAFE)
    assert sent == [RequestStreams()]
    feed(v, ap.pose(820))
    assert v.estimate.has_pose and v.counters()["reboots"] == 1


def test_every_drop_has_a_counter_and_the_counters_add_up() -> None:
    clock = Clock()
    v = udpin_vehicle(clock)
    ap = Autopilot()
    data = ap.heartbeat() + ap.pose(1000) + ap.pose(1000) + Autopilot(9).heartbeat()
    data += ap.mav.local_position_ned_encode(1100, 1e38, 0, 0, 0, 0, 0).pack(ap.mav)
    data += ap.mav.vfr_hud_encode(0, 0, 0, 0, 0, 0).pack(ap.mav)
    feed(v, data)
    feed(v, b"\xfd\x09garbage")
    c, s = v.counters(), v.codec.stats
    assert s.messages == s.events + s.ignored + s.rejected
    assert s.events == c["accepted"] + c["dropped"]
    reasons = ("undetected", "foreign", "duplicate", "reordered", "reboots", "out_of_bounds")
    assert c["dropped"] == sum(c[r] for r in reasons)
    assert (c["accepted"], c["duplicate"], c["foreign"], s.rejected, s.ignored) == (3, 2, 1, 1, 1)
    assert c["bad_data"] >= 1


def test_backoff_doubles_to_its_cap_with_jitter_below_the_base() -> None:
    b = Backoff(0.25, 5.0)
    rng = random.Random(1)
    delays = [b.delay_s(k, rng.random()) for k in range(12)]
    bases = [min(5.0, 0.25 * 2**k) for k in range(12)]
    assert all(0.5 * base <= d < base for d, base in zip(delays, bases, strict=True))
    assert max(delays) < 5.0 and b.delay_s(10_000, 0.999) < 5.0
    assert len({round(d, 6) for d in delays[6:]}) == 6  # capped, yet not in lock step


def test_a_reboot_in_flight_is_a_pose_stale_failsafe_even_if_the_new_pose_is_already_in() -> None:
    clock = Clock()
    # No autopilot answers parameter reads here: the pre-flight check is off.
    overrides = {"control": {"early_wake": False}, "failsafe": {"max_setpoint_loss_s": None}}
    mission = demo_mission(CONFIGS / "paper_exp1.yaml", 14580, overrides)
    v = MavlinkVehicle(parse_url("udpout:127.0.0.1:14580"), clock=clock)
    daemon = Daemon(mission, vehicle=v, clock=clock)
    v.link.connected = True  # as if open: no socket in this test
    ap = Autopilot()
    t_ms = 50_000
    for k in range(300):
        clock.t += 0.02
        t_ms += 20
        feed(v, ap.heartbeat() + ap.pose(t_ms), None)
        daemon._tick(TickTiming(k, clock.t, clock.t))
        if daemon.memory.state == State.NAVIGATING:
            break
    assert daemon.memory.state == State.NAVIGATING
    # The autopilot reboots: its clock restarts, and its first new sample is in before the tick.
    clock.t += 0.02
    feed(v, ap.pose(900) + ap.pose(920), None)
    assert v.estimate.has_pose  # the new clock's second sample is a valid pose...
    daemon._tick(TickTiming(301, clock.t, clock.t))
    assert daemon.memory.state == State.FAILSAFE  # ...but this tick still fails safe
    assert "pose stale" in daemon.memory.reason and v.reboots == 1
