"""The daemon against real autopilots: navigation, hold, failsafes, pilot, signals, keep-in, link.

Every case boots its own SITL (temporary directory, free ports), runs the real daemon as a
subprocess and judges only what a second MAVLink link to the SITL reports (positions at 20 Hz,
modes). Cases that today's daemon cannot pass are ``xfail(strict=True)`` naming the issue that
requires the behaviour, so they turn into failures (to unmark) when the feature lands.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from typing import Any

import pytest
import sitl_harness as h
from sitl_harness import STICKS_AT_REST, STICKS_CENTRED, Flight

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(420)]

ISSUE9_FAILSTOP = (
    "issue 9: fail-stop within 0.5 m at 1 m/s after SIGKILL is not met at the daemon's default "
    "setpoint-loss limit of 1 s (the autopilot flies the last setpoint that long)"
)

ISSUE9_FAILSTOP_PX4 = (
    "issue 9 / 17: with COM_OF_LOSS_T 0.3 s PX4 SIH takes Hold in 0.9 s but does not settle "
    "below 0.1 m/s within 10 s (its Hold flies back toward the hold point, slowly on SIH)"
)
ISSUE9_BRAKE_STOP = (
    "issue 9 (trade-off): ArduCopter's BRAKE ignores the sticks but stops with a 1.5 s time "
    "constant (PSC_JERK_XY / 7.5 m/s^2): after the 1 s source timeout at 1.9 m/s it went 4.9 m, "
    "beyond this case's 4 m, height held within 0.02 m"
)

Booted = Callable[..., Flight]
Record = Callable[..., None]

HOLD_NAMES = {"ardupilot": ("BRAKE", "LOITER", "POSHOLD"), "px4": ("LOITER", "AUTO_LOITER", "HOLD")}
PILOT_MODE = {"ardupilot": "ALT_HOLD", "px4": "POSCTL"}


def xfail_if(request: pytest.FixtureRequest, cond: bool, reason: str) -> None:
    if cond:
        request.applymarker(pytest.mark.xfail(strict=True, reason=reason))


def cruise(f: Flight, goal: tuple[float, float, float], **extra: Any) -> dict[str, Any]:
    return h.mission_for(
        f.sitl, goals=[{"pos_ned_m": list(goal), "tolerance_m": 0.3}], workdir=f.workdir, **extra
    )


def crossing_obstacles() -> list[h.Obstacle]:
    """A pole on the path, one sphere crossing it, one circling near its end (NED, metres)."""
    return [
        h.static("pole", 0.5, (5.0, 0.3, -3.0)),
        h.linear("crosser", 0.5, (8.0, -4.0, -3.0), (0.0, 0.6, 0.0)),
        h.circle("circler", 0.4, (11.0, 1.5, -3.2), 1.5, 0.5),
    ]


def hold_failsafe_checks(
    f: Flight, t_fs: float, autopilot: str, hold_s: float = 8.0
) -> dict[str, Any]:
    """After a failsafe to hold at t_fs: braked, stayed near, held its height (ground truth)."""
    f.ground.wait_mode(HOLD_NAMES[autopilot], 5.0)
    time.sleep(max(0.0, t_fs + hold_s - time.monotonic()))
    window = f.ground.rec.between(t_fs)
    h0 = -window[0].pos[2]
    drop = max(h0 - (-s.pos[2]) for s in window)
    travel = max(math.dist(window[0].pos[:2], s.pos[:2]) for s in window)
    settled = [s for s in window if s.t > t_fs + hold_s - 1.0]
    # Horizontal and vertical speed once a second after the event (diagnosis of slow holds).
    # Braked: the horizontal speed fell below 0.3 m/s. PX4's hold then flies back to its hold
    # point (with the SIH response that takes seconds), so the speed at the end is not zero.
    slow = [s.t - t_fs for s in window if h.speed_h(s) < 0.3]
    profile = []
    for k in range(int(hold_s)):
        s = min(window, key=lambda w, k=k: abs(w.t - t_fs - k))
        profile.append((round(h.speed_h(s), 2), round(s.vel[2], 2)))
    return {
        "height_drop_m": drop,
        "travel_m": travel,
        "final_speed_m_s": max(h.speed3(s) for s in settled),
        "braked_after_s": slow[0] if slow else None,
        "height_m": h0,
        "speed_profile_h_v": profile,
    }


# ----------------------------------------------------------------------------------- navigate


def test_reach_goal_among_static_and_moving_obstacles(
    autopilot: str, booted: Booted, record: Record
) -> None:
    f = booted(autopilot)
    goal = (14.0, 0.0, -3.0)
    zport = h.free_port()
    t_air = h.engage(f, cruise(f, goal, zenoh_port=zport), obstacles=crossing_obstacles())
    assert f.tracks is not None
    try:
        h.wait_for(lambda: h.distance_to(f.ground.last(), goal) < 0.3, 60.0, "arrival")
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n{f.diagnostics()}") from exc
    t_goal = time.monotonic()
    clearance = f.tracks.clearance(f.ground.rec.between(t_air), 0.25)
    record(f, min_clearance_m=clearance, time_to_goal_s=t_goal - t_air)
    assert clearance > 0.0, f"entered a safety zone: clearance {clearance:.2f} m"


@pytest.mark.parametrize("tau_s", [0.4, 1.6], ids=["tau0.4", "tau1.6"])
def test_hold_goal_within_tolerance(
    autopilot: str, booted: Booted, record: Record, tau_s: float
) -> None:
    """Issue 16/17: held within tolerance for the whole hold, yaw steady (no phase chattering).

    ``tau1.6``: the mission's ``limits.tau_s`` as the README tells PX4 SIH users to set it.
    """
    if tau_s != 0.4 and autopilot != "px4":
        pytest.skip("the configured tau 1.6 s is PX4 SIH's; ArduCopter SITL responds in 0.55 s")
    f = booted(autopilot)
    goal = (8.0, 0.0, -3.0)
    limits = {**h.mission_for(f.sitl, goals=[], workdir=f.workdir)["limits"], "tau_s": tau_s}
    h.engage(f, cruise(f, goal, limits=limits))
    h.wait_for(lambda: h.distance_to(f.ground.last(), goal) < 0.3, 60.0, "arrival")
    t_arr = time.monotonic()
    time.sleep(17.0)
    window = f.ground.rec.between(t_arr + 2.0)
    errors = [h.distance_to(s, goal) for s in window]
    yaw_rates = [abs(r) for t, _y, r in f.ground.rec.attitude if t >= t_arr + 2.0]
    yaws = [y for t, y, _r in f.ground.rec.attitude if t >= t_arr + 2.0]
    yaw_err = max(abs(math.remainder(y - 0.0, math.tau)) for y in yaws)
    record(
        f,
        tau_s=tau_s,
        hold_error_max_m=max(errors),
        hold_error_mean_m=sum(errors) / len(errors),
        yaw_rate_max_rad_s=max(yaw_rates),
        yaw_error_max_rad=yaw_err,
    )
    assert f.ground.mode == f.sitl.guided_mode, f.diagnostics()
    assert max(errors) <= 0.3, f"left the goal's tolerance during the hold: {max(errors):.2f} m"
    assert max(yaw_rates) < 0.3, f"yaw swung during the hold: {max(yaw_rates):.2f} rad/s"


# ---------------------------------------------------------------------------------- failsafes


@pytest.mark.parametrize("sticks", ["rest", "centred"])
@pytest.mark.parametrize("cause", ["obstacles_stale", "safety_zone"])
def test_failsafe_hold_without_and_with_pilot(
    autopilot: str,
    cause: str,
    sticks: str,
    booted: Booted,
    record: Record,
    request: pytest.FixtureRequest,
) -> None:
    """A failsafe's hold stops the vehicle and keeps its height, whatever the sticks say."""
    if autopilot == "px4" and sticks == "centred":
        pytest.skip("PX4 hold (AUTO.LOITER) is stick-free; one stick case suffices")
    xfail_if(request, autopilot == "ardupilot" and cause == "obstacles_stale", ISSUE9_BRAKE_STOP)
    f = booted(autopilot)
    goal = (20.0, 0.0, -3.0)
    zport = h.free_port()
    far = h.static("far", 0.3, (40.0, 40.0, -3.0))
    mission = cruise(f, goal, zenoh_port=zport, failsafe={"actions": {cause: "hold"}})
    h.engage(f, mission, obstacles=[far])
    f.ground.set_sticks(STICKS_AT_REST if sticks == "rest" else STICKS_CENTRED)
    assert f.tracks is not None
    h.wait_for(
        lambda: f.ground.last().pos[0] > 4.0 and h.speed_h(f.ground.last()) > 0.8, 30.0, "cruise"
    )
    t_fs = time.monotonic()
    if cause == "obstacles_stale":
        f.tracks.paused.set()
    else:
        # An obstacle that appears around the vehicle (a late detection): inside its zone.
        here = f.ground.last().pos
        f.tracks.obstacles = [h.static("late", 1.0, (here[0] + 0.6, here[1], here[2]))]
    try:
        m = hold_failsafe_checks(f, t_fs, autopilot)
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n{f.diagnostics()}") from exc
    record(f, **m)
    assert m["height_drop_m"] < 0.5, f"the hold lost {m['height_drop_m']:.2f} m of height"
    assert m["braked_after_s"] is not None, f"never slowed below 0.3 m/s: {m}"
    assert m["travel_m"] < 4.0, f"went {m['travel_m']:.1f} m from where it was"


# ------------------------------------------------------------------------------ pilot override


@pytest.mark.parametrize("state", ["engaging", "navigating", "holding", "failsafe", "arrived"])
def test_pilot_override_is_final(state: str, booted: Booted, record: Record) -> None:
    """ArduCopter: once the pilot picks a mode, the daemon never changes it again."""
    f = booted("ardupilot")
    goal = (10.0, 0.0, -3.0)
    zport = h.free_port()
    mission = cruise(
        f,
        goal,
        zenoh_port=zport,
        end_action="land" if state == "arrived" else "hold",
        failsafe={"actions": {"obstacles_stale": "hold"}},
    )
    far = [h.static("far", 0.3, (40.0, 40.0, -3.0))]
    if state == "engaging":
        f.tracks = h.TrackPublisher(mission["zenoh"]["listen_endpoints"][0], far)
        f.start_daemon(mission)
        time.sleep(1.0)
        f.tracks.open()
        # During the takeoff climb (ArduCopter: engaging until the takeoff height).
        h.wait_for(lambda: f.ground.armed and f.ground.height_m() > 0.7, 60.0, "the takeoff")
    else:
        h.engage(f, mission, obstacles=far)
        # Armed (in GUIDED the throttle must be low to arm); a pilot now centres the sticks.
        f.ground.set_sticks(STICKS_CENTRED)
        if state == "navigating":
            h.wait_for(lambda: h.speed_h(f.ground.last()) > 0.8, 30.0, "cruise")
        elif state == "holding":
            h.wait_for(lambda: h.distance_to(f.ground.last(), goal) < 0.3, 60.0, "arrival")
            time.sleep(2.0)
        elif state == "failsafe":
            assert f.tracks is not None
            h.wait_for(lambda: h.speed_h(f.ground.last()) > 0.8, 30.0, "cruise")
            f.tracks.paused.set()
            f.ground.wait_mode(HOLD_NAMES["ardupilot"], 5.0)
            time.sleep(1.5)
        elif state == "arrived":
            f.ground.wait_mode(("LAND",), 60.0)
            time.sleep(1.0)
    # The pilot centres the sticks, then switches (ALT_HOLD flies the throttle stick).
    f.ground.set_sticks(STICKS_CENTRED)
    time.sleep(0.3)
    t_switch = time.monotonic()
    f.ground.set_mode("ALT_HOLD")
    try:
        t_pilot = f.ground.wait_mode(("ALT_HOLD",), 5.0)
    except TimeoutError:
        # The heartbeat (1 Hz) never showed the pilot's mode: it was taken back at once.
        t_pilot = t_switch
    time.sleep(8.0)
    after = f.ground.rec.modes_after(t_pilot)
    record(f, modes_after_pilot=after)
    assert after == ["ALT_HOLD"], f"the daemon changed the pilot's mode: {after}\n{f.diagnostics()}"


# ----------------------------------------------------------------------------------- signals


def _cruise_then(f: Flight, autopilot: str, max_speed: float, **extra: Any) -> h.Sample:
    goal = (40.0, 0.0, -3.0)
    limits = {
        "max_speed_m_s": max_speed,
        "max_accel_m_s2": 3.0,
        "max_yaw_rate_rad_s": 1.5,
        "max_pitch_rate_rad_s": 1.5,
        "tau_s": 0.4,
    }
    h.engage(f, cruise(f, goal, limits=limits, **extra))
    h.wait_for(lambda: h.speed_h(f.ground.last()) > 0.9 * max_speed, 40.0, f"{max_speed} m/s")
    time.sleep(1.0)
    return f.ground.last()


@pytest.mark.parametrize("limit", ["1s", "0.3s"])
def test_sigkill_stopping_distance(
    autopilot: str, limit: str, booted: Booted, record: Record, request: pytest.FixtureRequest
) -> None:
    """The daemon dies at 1 m/s: the vehicle must stop within 0.5 m and stay airborne.

    ``1s``: the set-up the README asks for (``GUID_TIMEOUT`` 1 s; PX4 ``COM_OF_LOSS_T`` 1 s
    default, ``COM_OBL_RC_ACT`` 5), the daemon's default ``max_setpoint_loss_s``. ``0.3s``: the
    tight set-up (both timeouts 0.3 s, ``max_setpoint_loss_s: 0.3``).
    """
    xfail_if(request, limit == "1s", ISSUE9_FAILSTOP)
    xfail_if(request, autopilot == "px4" and limit == "0.3s", ISSUE9_FAILSTOP_PX4)
    tight = limit == "0.3s"
    f = booted(autopilot)
    if tight:
        f.set_up_vehicle(
            **{"ardupilot": {"GUID_TIMEOUT": 0.3}, "px4": {"COM_OF_LOSS_T": 0.3}}[autopilot]
        )
    before = _cruise_then(f, autopilot, 1.0, failsafe={"max_setpoint_loss_s": 0.3} if tight else {})
    assert f.daemon is not None
    f.daemon.signal(signal.SIGKILL)
    t_kill = time.monotonic()
    time.sleep(10.0)
    stop = h.stop_after(f.ground.rec.samples, t_kill, horizontal=True)
    window = f.ground.rec.between(t_kill)
    drop = max(-before.pos[2] - (-s.pos[2]) for s in window)
    dist, t_stop = stop if stop is not None else (math.inf, math.inf)
    left = [t for t, m, _a in f.ground.rec.modes if t >= t_kill and m != f.sitl.guided_mode]
    record(
        f,
        speed_at_kill_m_s=h.speed3(before),
        stopping_distance_m=dist,
        stop_time_s=t_stop,
        height_drop_m=drop,
        left_guided_after_s=(left[0] - t_kill) if left else None,
        modes_after_kill=f.ground.rec.modes_after(t_kill),
    )
    assert stop is not None, "never stopped within 10 s"
    assert dist <= 0.5, f"flew {dist:.2f} m after SIGKILL ({t_stop:.1f} s)"
    assert drop < 0.5, f"lost {drop:.2f} m of height"


@pytest.mark.parametrize("sticks", ["rest", "centred"])
def test_sigterm_commands_a_stick_free_hold(
    autopilot: str, sticks: str, booted: Booted, record: Record
) -> None:
    """SIGTERM: exit 0, the on-stop hold commanded, the vehicle stops and keeps its height."""
    if autopilot == "px4" and sticks == "centred":
        pytest.skip("PX4 hold (AUTO.LOITER) is stick-free; one stick case suffices")
    f = booted(autopilot)
    before = _cruise_then(f, autopilot, 1.5)
    f.ground.set_sticks(STICKS_AT_REST if sticks == "rest" else STICKS_CENTRED)
    assert f.daemon is not None
    f.daemon.signal(signal.SIGTERM)
    t_term = time.monotonic()
    code = f.daemon.wait(10.0)
    m = hold_failsafe_checks(f, t_term, autopilot)
    stop = h.stop_after(f.ground.rec.samples, t_term, horizontal=True)
    record(
        f,
        speed_at_term_m_s=h.speed3(before),
        exit_code=code,
        stopping_distance_m=stop[0] if stop else math.inf,
        **m,
    )
    assert code == 0
    assert m["height_drop_m"] < 0.5, f"the on-stop hold lost {m['height_drop_m']:.2f} m of height"
    assert m["braked_after_s"] is not None, f"never slowed below 0.3 m/s: {m}"
    assert m["travel_m"] < 4.0, f"went {m['travel_m']:.1f} m from where it was"


# ----------------------------------------------------------------------------------- keep-in


def test_geofence_is_a_keep_in_limit(booted: Booted, record: Record) -> None:
    """Holding a goal 1 m inside the fence, an obstacle comes at it from behind: the vehicle
    gives way but never crosses the fence. (A goal beyond the fence is refused at load.)"""
    f = booted("ardupilot")
    fence = {"type": "box", "min_ned_m": [-10.0, -10.0, -10.0], "max_ned_m": [8.0, 10.0, 0.5]}
    goal = (7.0, 0.0, -3.0)
    zport = h.free_port()
    # From behind the start, 0.3 m off the path, north at 0.8 m/s: through the held goal and
    # on through the fence, so the barrier pushes the vehicle mostly toward the fence.
    pusher = h.linear("pusher", 0.8, (-2.5, 0.3, -3.0), (0.8, 0.0, 0.0))
    mission = cruise(f, goal, zenoh_port=zport, geofence=fence)
    f.tracks = h.TrackPublisher(mission["zenoh"]["listen_endpoints"][0], [pusher])
    t0 = h.engage(f, mission, start_motion=False)
    tracks = f.tracks
    try:
        h.wait_for(lambda: h.distance_to(f.ground.last(), goal) < 0.3, 60.0, "arrival")
        time.sleep(1.0)
        tracks.go()
        time.sleep(16.0)  # 9.5 m to the goal at 0.8 m/s, then on past the fence
    finally:
        north = max(s.pos[0] for s in f.ground.rec.between(t0))
        clearance = tracks.clearance(f.ground.rec.between(t0), 0.25)
        record(
            f,
            max_north_m=north,
            fence_north_m=8.0,
            min_clearance_m=clearance,
            modes=f.ground.rec.modes_after(t0),
        )
    assert north <= 8.0, f"crossed the fence: {north:.2f} m north of home (fence at 8 m)"


def test_min_height_is_a_keep_in_limit(booted: Booted, record: Record) -> None:
    """An obstacle descends onto the held goal: the vehicle yields, never below 1.0 m (default)."""
    f = booted("ardupilot")
    goal = (6.0, 0.0, -1.5)
    zport = h.free_port()
    # 0.3 m off the goal's vertical, from 4.5 m up at 0.5 m/s, on through the ground: the
    # barrier pushes the vehicle mostly downward, toward the floor.
    falling = h.linear("falling", 0.8, (6.3, 0.0, -4.5), (0.0, 0.0, 0.5))
    mission = cruise(f, goal, zenoh_port=zport, takeoff_height_m=1.5)
    f.tracks = h.TrackPublisher(mission["zenoh"]["listen_endpoints"][0], [falling])
    t0 = h.engage(f, mission, airborne_m=1.3, start_motion=False)
    tracks = f.tracks
    try:
        h.wait_for(lambda: h.distance_to(f.ground.last(), goal) < 0.3, 60.0, "arrival")
        time.sleep(1.0)
        tracks.go()
        time.sleep(12.0)  # 4.5 m at 0.5 m/s: through the goal's height and into the ground
    finally:
        lowest = min(-s.pos[2] for s in f.ground.rec.between(t0))
        clearance = tracks.clearance(f.ground.rec.between(t0), 0.25)
        record(f, min_height_m=lowest, min_clearance_m=clearance)
    assert lowest >= 0.95, f"went down to {lowest:.2f} m (minimum height 1.0 m)"


# ------------------------------------------------------------------------------------- link


def test_reconnect_after_tcp_drop(booted: Booted, record: Record) -> None:
    """The daemon's TCP link is reset for 2 s: it reconnects, fails safe, never re-engages."""
    f = booted("ardupilot")
    assert isinstance(f.sitl, h.ArduCopterSitl)
    f.proxy = h.TcpProxy(f.sitl.daemon_port)
    goal = (30.0, 0.0, -3.0)
    h.engage(f, cruise(f, goal, url=f"tcp:127.0.0.1:{f.proxy.port}"))
    f.ground.set_sticks(STICKS_CENTRED)  # isolate the link: a LOITER hold then holds height
    h.wait_for(lambda: h.speed_h(f.ground.last()) > 0.8, 30.0, "cruise")
    proxy = f.proxy
    proxy.drop(refuse_s=2.0)
    t_drop = time.monotonic()
    reconnected = True
    try:
        h.wait_for(lambda: len(proxy.accepted) >= 2, 15.0, "the daemon to reconnect")
    except TimeoutError:
        reconnected = False
    t_rc = proxy.accepted[-1] if reconnected else math.nan
    try:
        t_hold = f.ground.wait_mode(HOLD_NAMES["ardupilot"], 10.0)
    except TimeoutError:
        t_hold = math.nan
    time.sleep(8.0)
    modes = f.ground.rec.modes_after(t_drop)
    start = f.ground.rec.between(t_drop)[0]
    held = f.ground.rec.between(t_hold + 3.0) if math.isfinite(t_hold) else []
    drift = max(math.dist(held[0].pos[:2], s.pos[:2]) for s in held) if held else math.nan
    record(
        f,
        reconnected=reconnected,
        reconnect_after_s=t_rc - t_drop,
        hold_after_reconnect_s=t_hold - t_rc,
        flown_while_disconnected_m=math.dist(start.pos[:2], held[0].pos[:2]) if held else None,
        drift_in_hold_m=drift,
        modes=modes,
    )
    assert reconnected, f"no reconnection within 15 s\n{f.diagnostics()}"
    assert math.isfinite(t_hold), f"no hold after the reconnect: {modes}\n{f.diagnostics()}"
    assert f.sitl.guided_mode not in f.ground.rec.modes_after(t_hold), f"re-engaged: {modes}"
    assert drift < 1.0, f"moved {drift:.1f} m in the hold after the reconnect"
