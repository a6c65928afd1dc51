"""Fuzzing the daemon's own MAVLink path without sockets: bytes -> codec -> estimate -> vehicle.

Hypothesis sends arbitrary bytes, and structured-but-wrong messages (impossible values, stamps
going anywhere, other systems, broken bytes, odd chunking) through `MavlinkLink._on_data`, the
function a socket calls. Nothing may raise, the estimate must stay finite and within physical
bounds, and every message must be accounted for: taken, or dropped with a counter.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.app import Daemon
from companion.commands import State
from companion.harness.flight import demo_mission
from companion.mavlink.events import MAX_POSITION_M, MAX_SPEED_M_S
from companion.mavlink.url import parse_url
from companion.mavlink.vehicle import MavlinkVehicle
from companion.timing import TickTiming

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
ADDRS = (("127.0.0.1", 14580), ("127.0.0.1", 40000))

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.floats(-120.0, 120.0, width=32),
    st.sampled_from([0.0, -0.0, 1e38, -1e38, 99_999.9, 100_000.1, 1e-45]),
)
ids = st.sampled_from([1, 1, 1, 1, 2, 255])
comps = st.sampled_from([1, 1, 1, 191, 2])
stamps = st.one_of(
    st.integers(0, 2**32 - 1), st.sampled_from([0, 1000, 1000, 1020, 1500, 3000, 2**32 - 1])
)


@st.composite
def message(draw: st.DrawFn) -> bytes:
    """One packed MAVLink 2 (or 1) message, possibly with wrong values or broken bytes."""
    mav = mavlink2.MAVLink(None, srcSystem=draw(ids), srcComponent=draw(comps))
    kind = draw(st.sampled_from(["hb", "pos", "att", "origin", "home", "ext", "ack", "text", "x"]))
    msg: Any
    if kind == "hb":
        autopilot = draw(st.sampled_from([3, 12, 8, 0, 200]))
        mode = draw(st.one_of(st.integers(0, 2**32 - 1), st.sampled_from([0x60000, 4, 5])))
        msg = mav.heartbeat_encode(
            draw(st.integers(0, 40)), autopilot, draw(st.integers(0, 255)), mode, 4
        )
    elif kind == "pos":
        msg = mav.local_position_ned_encode(draw(stamps), *(draw(floats) for _ in range(6)))
    elif kind == "att":
        msg = mav.attitude_encode(draw(stamps), *(draw(floats) for _ in range(6)))
    elif kind in ("origin", "home"):
        lat, lon, alt = (draw(st.integers(-(2**31), 2**31 - 1)) for _ in range(3))
        if kind == "origin":
            msg = mav.gps_global_origin_encode(lat, lon, alt)
        else:
            msg = mav.home_position_encode(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    elif kind == "ext":
        msg = mav.extended_sys_state_encode(draw(st.integers(0, 255)), draw(st.integers(0, 255)))
    elif kind == "ack":
        msg = mav.command_ack_encode(draw(st.integers(0, 65535)), draw(st.integers(0, 255)))
    elif kind == "text":
        msg = mav.statustext_encode(draw(st.integers(0, 255)), draw(st.binary(max_size=50)))
    else:
        msg = mav.vfr_hud_encode(
            *(draw(floats) for _ in range(2)), 0, 0, draw(floats), draw(floats)
        )
    data = bytearray(msg.pack(mav, force_mavlink1=draw(st.booleans()) and kind != "x"))
    damage = draw(st.sampled_from(["none"] * 6 + ["flip", "cut", "extra"]))
    if damage == "flip":
        data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
    elif damage == "cut":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif damage == "extra":
        data += draw(st.binary(min_size=1, max_size=8))
    return bytes(data)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@st.composite
def vehicle_pose(draw: st.DrawFn) -> bytes:
    """A plausible pose of the vehicle itself, its stamp drawn from a few values (so samples
    repeat, go back a little, or jump back like a reboot)."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    t_ms = draw(st.sampled_from([500, 1000, 1000, 1020, 1040, 1500, 3000, 3000]))
    small = st.floats(-50.0, 50.0)
    if draw(st.booleans()):
        msg = mav.local_position_ned_encode(t_ms, *(draw(small) for _ in range(6)))
    else:
        msg = mav.attitude_encode(t_ms, *(draw(small) / 20 for _ in range(6)))
    data: bytes = msg.pack(mav)
    return data


@st.composite
def chunks(draw: st.DrawFn, stream: bool) -> list[tuple[bytes, int]]:
    """(bytes, sender index) chunks: whole datagrams, or a byte stream split anywhere.

    Most examples start with the vehicle's own heartbeat, so that what follows is judged
    against a detected vehicle (pose order, bounds, identity) rather than merely ignored.
    """
    parts = draw(
        st.lists(st.one_of(message(), vehicle_pose(), st.binary(max_size=40)), max_size=25)
    )
    if draw(st.integers(0, 4)):
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        parts.insert(0, mav.heartbeat_encode(2, 12, 129, 0x60000, 4).pack(mav))
    if not stream:
        return [(p, draw(st.sampled_from([0, 0, 0, 1]))) for p in parts if p]
    blob = b"".join(parts)
    cuts = sorted(draw(st.lists(st.integers(0, len(blob)), max_size=6)))
    pieces = [blob[a:b] for a, b in zip([0, *cuts], [*cuts, len(blob)], strict=True)]
    return [(p, 0) for p in pieces if p]


def check_estimate(v: MavlinkVehicle) -> None:
    est = v.estimate
    if est.pos_ned_m is not None:
        assert est.vel_ned_m_s is not None
        assert np.all(np.isfinite(est.pos_ned_m)) and np.all(
            np.abs(est.pos_ned_m) <= MAX_POSITION_M
        )
        assert np.all(np.isfinite(est.vel_ned_m_s))
        assert float(np.linalg.norm(est.vel_ned_m_s)) <= MAX_SPEED_M_S
    assert math.isnan(est.yaw_rad) or abs(est.yaw_rad) <= 4 * math.pi
    state = est.vehicle_state()
    if state is not None:
        assert np.all(np.isfinite(state.pos_ned_m)) and math.isfinite(state.yaw_rad)
    if est.has_origin:
        assert -90 <= est.origin_lat_deg <= 90 and -180 <= est.origin_lon_deg <= 180


def check_accounting(v: MavlinkVehicle) -> None:
    c, s = v.counters(), v.codec.stats
    assert s.messages == s.events + s.ignored + s.rejected
    assert s.events == c["accepted"] + c["dropped"]
    reasons = ("undetected", "foreign", "duplicate", "reordered", "reboots", "out_of_bounds")
    assert c["dropped"] == sum(c[r] for r in reasons)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), kind=st.sampled_from(["udpin", "tcp"]))
def test_any_input_leaves_the_estimate_finite_bounded_and_fully_counted(
    data: st.DataObject, kind: str
) -> None:
    clock = Clock()
    url = "udpin:127.0.0.1:14540" if kind == "udpin" else "tcp:127.0.0.1:5760"
    v = MavlinkVehicle(
        parse_url(url), clock=clock, vehicle_system_id=data.draw(st.sampled_from([None, 1]))
    )
    for piece, sender in data.draw(chunks(stream=kind == "tcp")):
        clock.t += 0.01
        v.link._on_data(piece, ADDRS[sender] if kind == "udpin" else None)
        v.poll(clock.t, data.draw(st.sampled_from(list(State))))
        check_estimate(v)
        v.in_guided_mode(), v.action_mode(), v.mode_name()
    check_accounting(v)


def well_formed(mav: mavlink2.MAVLink, t_ms: int, x: float) -> bytes:
    hb: bytes = mav.heartbeat_encode(2, 12, 129, 0x60000, 4).pack(mav)
    pos: bytes = mav.local_position_ned_encode(t_ms, x, 0.0, -5.0, 0.5, 0.0, 0.0).pack(mav)
    att: bytes = mav.attitude_encode(t_ms, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0).pack(mav)
    return hb + pos + att


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(noise=st.lists(st.one_of(message(), st.binary(max_size=40)), min_size=1, max_size=30))
def test_the_daemon_tick_on_a_fuzzed_link_sends_only_finite_setpoints(noise: list[bytes]) -> None:
    clock = Clock()
    # No autopilot answers here: the pre-flight parameter check is off.
    overrides = {"control": {"early_wake": False}, "failsafe": {"max_setpoint_loss_s": None}}
    mission = demo_mission(CONFIGS / "paper_exp1.yaml", 14580, overrides)
    vehicle = MavlinkVehicle(parse_url("udpout:127.0.0.1:14580"), clock=clock)
    daemon = Daemon(mission, vehicle=vehicle, clock=clock)
    vehicle.link.connected = True  # as if open: no socket in this test
    sent: list[Any] = []
    vehicle.send_setpoint = lambda cmd, now_s, pos=None: sent.append(cmd) or None  # type: ignore[method-assign]
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    k = 0
    while daemon.memory.state != State.NAVIGATING:  # a clean link first: engage and fly
        k += 1
        assert k < 200, daemon.memory
        clock.t += 0.02
        vehicle.link._on_data(well_formed(mav, 1000 + 20 * k, 0.0), None)
        daemon._tick(TickTiming(k, clock.t, clock.t))
    # The first fuzzed tick runs the law on the fuzzed estimate (the state is navigating).
    for junk in noise:
        k += 1
        clock.t += 0.02
        vehicle.link._on_data(well_formed(mav, 1000 + 20 * k, 0.01 * k) + junk, None)
        daemon._tick(TickTiming(k, clock.t, clock.t))
        check_estimate(vehicle)
    for cmd in sent:
        assert np.all(np.isfinite(cmd.vel_ned_m_s)) and math.isfinite(cmd.yaw_rate_rad_s)
    check_accounting(vehicle)
