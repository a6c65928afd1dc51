"""Harness of the real-autopilot tier: a real SITL, a ground-truth link, a transmitter, the daemon.

Nothing here builds an autopilot: it RUNS an existing build, given by environment variables
(see `ENV_*`). Each `Sitl` starts in its own temporary directory on ports chosen free, and is
judged only through a second MAVLink connection of its own (`GroundLink`), never through the
daemon's log.

* `ArduCopterSitl`: ``arducopter --model + -I N --wipe --home ... --defaults copter.parm``.
  ``-I N`` moves every port by 10 N (MAVLink TCP 5760/5762/5763, RC input 5501, the JSON sim
  ports 9002/9003, FlightGear 5503); ``N`` is picked so that all of them are free. SERIAL0
  (5760 + 10 N) is the daemon's, SERIAL1 (+2) the ground link's.
* `Px4Sitl`: ``px4 -d -w TMP -i N BUILD/etc`` with ``PX4_SIMULATOR=sihsim`` (SIH quadrotor,
  airframe 10040, no external simulator). ``-i N`` moves the offboard link to udp 14580 + N
  (the daemon's, ``udpout``: PX4 answers the address it last heard from) and the GCS link to
  18570 + N (the ground link's).
* `GroundLink`: the GCS (system id 255, ArduPilot's ``SYSID_MYGCS``): records LOCAL_POSITION_NED
  at 20 Hz, ATTITUDE and every mode change, and emulates the transmitter with
  RC_CHANNELS_OVERRIDE at 10 Hz (`STICKS_AT_REST`: throttle at the bottom; `STICKS_CENTRED`).
* `TrackPublisher`: obstacles over Zenoh, schema v1, built with the mock's own encoder
  (``sitl_mock.obstacle_publisher``, which never imports companion's codec).
* `Daemon`: ``python -m companion run -c MISSION`` as a subprocess.
* `TcpProxy`: a loopback TCP forwarder between the daemon and ArduPilot that can drop the link.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pymavlink import mavutil

from companion.harness.mock import SETUP_PARAMS
from companion.scenario import Circle, Linear, Motion, Static
from sitl_mock.obstacle_publisher import ZenohOptions, encode_payload, obstacle_key, track_payload
from sitl_mock.obstacle_publisher import zenoh_config as _zenoh_config

ROOT = Path(__file__).resolve().parents[2]

# PX4 integer parameters the tier sets (their PARAM_SET carries the integer's bytes).
PX4_INT_PARAMS = frozenset({"COM_OBL_RC_ACT", "NAV_RCL_ACT"})

ENV_ARDUPILOT_BIN = "ARDUPILOT_SITL_BIN"
ENV_ARDUPILOT_DEFAULTS = "ARDUPILOT_SITL_DEFAULTS"
ENV_PX4_ROOTFS = "PX4_SITL_ROOTFS"
ENV_RESULTS = "SITL_RESULTS"

# Zurich, as ArduPilot's and PX4's own SITL defaults; the home altitude above mean sea level.
HOME = (47.397742, 8.545594, 488.0, 0.0)

# RC channels 1-8, PWM microseconds: roll, pitch, throttle, yaw; 0 = not overridden. Channel 5
# is ArduCopter's flight-mode switch (FLTMODE_CH): overriding it would select a mode (at 1500
# SITL's copter.parm gives AUTO), so the transmitter leaves 5-8 alone.
STICKS_AT_REST = (1500, 1500, 1000, 1500, 0, 0, 0, 0)
STICKS_CENTRED = (1500, 1500, 1500, 1500, 0, 0, 0, 0)

GCS_SYSID = 255
GCS_COMPID = 190


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_instance(
    tcp: Callable[[int], Sequence[int]], udp: Callable[[int], Sequence[int]], rng: range
) -> int:
    """The first instance number, from a start that differs per process, whose ports are free."""
    start = os.getpid() % len(rng)
    for k in range(len(rng)):
        n = rng[(start + k) % len(rng)]
        if all(_port_free(p, socket.SOCK_STREAM) for p in tcp(n)) and all(
            _port_free(p, socket.SOCK_DGRAM) for p in udp(n)
        ):
            return n
    raise RuntimeError("no SITL instance with free ports")


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    """Wait until ``cond()`` holds, or raise TimeoutError naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(poll_s)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


# ------------------------------------------------------------------------------------ SITLs


class Sitl:
    """A running autopilot SITL (subclasses fill in how it starts)."""

    autopilot: str = ""
    name: str = ""
    guided_mode: str = ""
    hold_modes: tuple[str, ...] = ()

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.proc: subprocess.Popen[bytes] | None = None
        self.daemon_url = ""
        self.ground_url = ""
        self.version = ""

    def _spawn(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        log = (self.workdir / "sitl.log").open("wb")
        self.proc = subprocess.Popen(
            argv,
            cwd=self.workdir,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            start_new_session=True,
        )

    def start(self) -> None:
        """Start the process."""
        raise NotImplementedError

    def stop(self) -> None:
        """Stop the process (SIGTERM, then SIGKILL)."""
        if self.proc is None or self.proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5.0)

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, n: int = 30) -> str:
        """The last lines of the SITL's console output."""
        path = self.workdir / "sitl.log"
        if not path.exists():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])


class ArduCopterSitl(Sitl):
    """ArduCopter SITL, built-in multicopter physics (``--model +``)."""

    autopilot = "ardupilot"
    name = "ArduCopter"
    guided_mode = "GUIDED"

    def __init__(self, binary: Path, defaults: Path, workdir: Path) -> None:
        super().__init__(workdir)
        self.binary = binary
        self.defaults = defaults
        self.instance = _free_instance(
            lambda n: [5760 + 10 * n + k for k in (0, 2, 3)],
            lambda n: [5501 + 10 * n, 5503 + 10 * n, 9002 + 10 * n, 9003 + 10 * n],
            range(10, 60),
        )
        base = 5760 + 10 * self.instance
        self.daemon_port = base
        self.ground_port = base + 2
        self.daemon_url = f"tcp:127.0.0.1:{base}"
        self.ground_url = f"tcp:127.0.0.1:{base + 2}"

    def start(self) -> None:
        """Start headless, real time, on a wiped EEPROM in the temporary directory."""
        lat, lon, alt, hdg = HOME
        self._spawn(
            [
                str(self.binary),
                "--model",
                "+",
                "--speedup",
                "1",
                "-I",
                str(self.instance),
                "--wipe",
                "--home",
                f"{lat},{lon},{alt},{hdg}",
                "--defaults",
                str(self.defaults),
                # SITL's SERIAL0 default, tcp:0:wait, blocks the boot until a client connects:
                # listen without waiting, so the vehicle boots while the daemon is not there.
                "--serial0",
                "tcp:0",
            ]
        )


class Px4Sitl(Sitl):
    """PX4 SITL with the SIH quadrotor (no external simulator)."""

    autopilot = "px4"
    name = "PX4"
    guided_mode = "OFFBOARD"

    def __init__(self, rootfs: Path, workdir: Path) -> None:
        super().__init__(workdir)
        build = rootfs.parent
        self.binary = build / "bin" / "px4"
        self.etc = build / "etc"
        self.instance = _free_instance(
            lambda n: [4560 + n],
            lambda n: [14580 + n, 18570 + n, 14280 + n, 13030 + n, 14540 + n],
            range(1, 9),
        )
        self.daemon_url = f"udpout:127.0.0.1:{14580 + self.instance}"
        self.ground_url = f"udpout:127.0.0.1:{18570 + self.instance}"

    def start(self) -> None:
        """Start the SIH quadrotor, parameters and dataman fresh in the temporary directory."""
        self._spawn(
            [
                str(self.binary),
                "-d",
                "-w",
                str(self.workdir),
                "-i",
                str(self.instance),
                str(self.etc),
            ],
            env={
                "HEADLESS": "1",
                "PX4_SIMULATOR": "sihsim",
                "PX4_SIM_MODEL": "sihsim_quadx",
                "PX4_SYS_AUTOSTART": "10040",
            },
        )


# ------------------------------------------------------------------------------ ground truth


@dataclass
class Sample:
    """One LOCAL_POSITION_NED as the ground link received it (monotonic receive time)."""

    t: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]


@dataclass
class Recording:
    """What the ground link saw."""

    samples: list[Sample] = field(default_factory=list)
    modes: list[tuple[float, str, bool]] = field(default_factory=list)  # (t, mode, armed)
    attitude: list[tuple[float, float, float]] = field(default_factory=list)  # (t, yaw, yawspeed)
    statustext: list[tuple[float, str]] = field(default_factory=list)
    rc_sent: int = 0

    def between(self, t0: float, t1: float = math.inf) -> list[Sample]:
        """Samples received in [t0, t1]."""
        return [s for s in self.samples if t0 <= s.t <= t1]

    def modes_after(self, t0: float) -> list[str]:
        """The mode in force at t0, then every different mode seen after it, in order."""
        out = [mode for t, mode, _ in self.modes if t < t0][-1:]
        for t, mode, _ in self.modes:
            if t >= t0 and (not out or out[-1] != mode):
                out.append(mode)
        return out


class GroundLink:
    """The GCS link: ground-truth recorder and transmitter emulation (system id 255)."""

    def __init__(self, sitl: Sitl) -> None:
        self.sitl = sitl
        self.rec = Recording()
        self.mode = ""
        self.armed = False
        self.sys_status: Any = None
        self.gps_origin = False
        self.params: dict[str, float] = {}
        self.sticks: tuple[int, ...] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._conn: Any = None
        self._thread = threading.Thread(target=self._run, name="ground-link", daemon=True)
        self.target_system = 1

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self, timeout_s: float = 60.0) -> None:
        """Connect (retrying while the SITL opens its port) and start the reader thread."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._conn = mavutil.mavlink_connection(
                    self.sitl.ground_url,
                    source_system=GCS_SYSID,
                    source_component=GCS_COMPID,
                    autoreconnect=False,
                    dialect="ardupilotmega",
                )
                break
            except OSError:
                if time.monotonic() > deadline or not self.sitl.alive():
                    raise
                time.sleep(0.5)
        self._thread.start()
        wait_for(lambda: self.mode != "", timeout_s, "an autopilot heartbeat on the ground link")
        self.request_streams()

    def close(self) -> None:
        """Stop the thread and close the connection."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(3.0)
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()

    def _send(self, fn: Callable[[Any], None]) -> None:
        with self._lock, contextlib.suppress(OSError):
            fn(self._conn.mav)

    def _run(self) -> None:
        next_hb = 0.0
        next_rc = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._send(lambda m: m.heartbeat_send(6, 8, 0, 0, 4))  # GCS, INVALID, ACTIVE
            if self.sticks is not None and now >= next_rc:
                next_rc = now + 0.1
                self._send(
                    lambda m, ch=self.sticks: m.rc_channels_override_send(
                        self.target_system, 1, *ch
                    )
                )
                self.rec.rc_sent += 1
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.02)
            except (OSError, ValueError):
                time.sleep(0.02)
                continue
            if msg is not None:
                self._handle(msg, time.monotonic())

    def _handle(self, msg: Any, t: float) -> None:
        typ = msg.get_type()
        if typ == "LOCAL_POSITION_NED":
            self.rec.samples.append(Sample(t, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)))
        elif typ == "HEARTBEAT":
            if msg.get_srcComponent() != 1 or msg.autopilot == 8:
                return
            self.target_system = msg.get_srcSystem()
            mode = mavutil.mode_string_v10(msg)
            armed = bool(msg.base_mode & 128)
            if not self.rec.modes or self.rec.modes[-1][1:] != (mode, armed):
                self.rec.modes.append((t, mode, armed))
            self.mode, self.armed = mode, armed
        elif typ == "ATTITUDE":
            self.rec.attitude.append((t, msg.yaw, msg.yawspeed))
        elif typ == "SYS_STATUS":
            self.sys_status = msg
        elif typ == "GPS_GLOBAL_ORIGIN":
            self.gps_origin = True
        elif typ == "STATUSTEXT":
            self.rec.statustext.append((t, msg.text))
        elif typ == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
        elif typ == "AUTOPILOT_VERSION":
            v = msg.flight_sw_version
            self.sitl.version = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"

    # -- commands ----------------------------------------------------------------------------

    def request_streams(self, rate_hz: float = 20.0) -> None:
        """LOCAL_POSITION_NED and ATTITUDE at ``rate_hz``, SYS_STATUS at 2 Hz, on this link."""
        for msg_id, hz in ((32, rate_hz), (30, rate_hz), (1, 2.0)):
            interval = round(1e6 / hz)
            self._send(
                lambda m, i=msg_id, iv=interval: m.command_long_send(
                    self.target_system, 1, 511, 0, i, iv, 0, 0, 0, 0, 0
                )
            )
        for requested in (49, 148):  # GPS_GLOBAL_ORIGIN, AUTOPILOT_VERSION
            self._send(
                lambda m, r=requested: m.command_long_send(
                    self.target_system, 1, 512, 0, r, 0, 0, 0, 0, 0, 0
                )
            )

    def set_sticks(self, channels: tuple[int, ...] | None) -> None:
        """Hold the transmitter's sticks there (RC_CHANNELS_OVERRIDE at 10 Hz), None: release."""
        self.sticks = channels

    def set_mode(self, name: str) -> None:
        """Switch the flight mode as a pilot would (from the GCS system id)."""
        mapping = self._conn.mode_mapping() or {}
        if name not in mapping:
            raise KeyError(f"unknown mode {name!r} for this autopilot: {sorted(mapping)}")
        mode = mapping[name]
        if isinstance(mode, tuple):  # PX4: (base_mode, main_mode, sub_mode)
            base, main, sub = mode
            self.command(176, float(base), float(main), float(sub))
        else:  # ArduPilot: the mode number
            self.command(176, 1.0, float(mode))

    def set_param(
        self, name: str, value: float, timeout_s: float = 5.0, int32: bool = False
    ) -> None:
        """PARAM_SET and wait for the PARAM_VALUE that confirms it.

        ``int32``: PX4's integer parameters, whose value travels as the integer's bytes in the
        float field (PX4 refuses a PARAM_SET whose type differs from the parameter's).
        """
        wire, kind = value, 9  # MAV_PARAM_TYPE_REAL32
        if int32:
            wire, kind = struct.unpack("<f", struct.pack("<i", int(value)))[0], 6

        def confirmed() -> bool:
            got = self.params.get(name)
            if got is None:
                return False
            if int32:  # bit for bit (a denormal is within any tolerance of 0)
                return struct.pack("<f", got) == struct.pack("<f", wire)
            return abs(got - value) < 1e-4

        self.params.pop(name, None)
        self._send(lambda m: m.param_set_send(self.target_system, 1, name.encode(), wire, kind))
        wait_for(confirmed, timeout_s, f"parameter {name} = {value}")

    def get_param(self, name: str, timeout_s: float = 5.0) -> float:
        """PARAM_REQUEST_READ."""
        self.params.pop(name, None)
        self._send(lambda m: m.param_request_read_send(self.target_system, 1, name.encode(), -1))
        wait_for(lambda: name in self.params, timeout_s, f"parameter {name}")
        return self.params[name]

    def send_velocity(self, vel_ned_m_s: Sequence[float], yaw_rate_rad_s: float = 0.0) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: velocity + yaw rate (type_mask 1479, as the daemon)."""
        vn, ve, vd = (float(v) for v in vel_ned_m_s)
        self._send(
            lambda m: m.set_position_target_local_ned_send(
                0, self.target_system, 1, 1, 1479, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, yaw_rate_rad_s
            )
        )

    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG to the autopilot."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self._send(lambda m: m.command_long_send(self.target_system, 1, command, 0, *p))

    # -- views -------------------------------------------------------------------------------

    def last(self) -> Sample:
        """The newest position sample."""
        wait_for(lambda: bool(self.rec.samples), 10.0, "a position sample")
        return self.rec.samples[-1]

    def height_m(self) -> float:
        """Height above home (minus NED down) of the newest sample."""
        return -self.last().pos[2]

    def prearm_ok(self) -> bool:
        """The autopilot reports its pre-arm checks as passing (SYS_STATUS bit 28)."""
        s = self.sys_status
        flag = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return s is not None and bool(s.onboard_control_sensors_health & flag)

    def wait_armable(self, timeout_s: float) -> float:
        """Wait for pre-arm checks, a position and an EKF origin; return the seconds waited."""
        t0 = time.monotonic()

        def ready() -> bool:
            fresh = bool(self.rec.samples) and time.monotonic() - self.rec.samples[-1].t < 0.5
            return self.prearm_ok() and fresh and self.gps_origin

        def poll() -> bool:
            if not self.gps_origin:
                self._send(
                    lambda m: m.command_long_send(
                        self.target_system, 1, 512, 0, 49, 0, 0, 0, 0, 0, 0
                    )
                )
            return ready()

        wait_for(poll, timeout_s, f"{self.sitl.name} to become armable", poll_s=0.5)
        return time.monotonic() - t0

    def wait_mode(self, names: Sequence[str], timeout_s: float) -> float:
        """Wait until the heartbeat shows one of ``names``; return the time it was seen."""
        wait_for(lambda: self.mode in names, timeout_s, f"mode in {list(names)} (now {self.mode})")
        return time.monotonic()


# ---------------------------------------------------------------------------------- obstacles


@dataclass(frozen=True)
class Obstacle:
    """A sphere with a closed-form motion (companion.scenario), t = seconds after `go()`."""

    id: str
    radius_m: float
    motion: Motion

    def at(self, t_s: float) -> tuple[Any, Any]:
        """Position and velocity (NED) at t_s."""
        return self.motion.state_at(max(t_s, 0.0))


def static(oid: str, r: float, pos: tuple[float, float, float]) -> Obstacle:
    """A static sphere."""
    return Obstacle(oid, r, Static(pos))


def linear(
    oid: str, r: float, start: tuple[float, float, float], vel: tuple[float, ...]
) -> Obstacle:
    """A sphere in straight-line motion."""
    return Obstacle(oid, r, Linear(start, (vel[0], vel[1], vel[2])))


def circle(
    oid: str, r: float, center: tuple[float, float, float], radius: float, speed: float
) -> Obstacle:
    """A sphere circling at constant speed."""
    return Obstacle(oid, r, Circle(center, radius, speed, 0.0))


class TrackPublisher:
    """Publishes obstacles as schema-v1 tracks (source ``sitl``) at 20 Hz over loopback Zenoh."""

    source = "sitl"

    def __init__(self, endpoint: str, obstacles: Sequence[Obstacle], rate_hz: float = 20.0) -> None:
        self.endpoint = endpoint
        self.obstacles = list(obstacles)
        self.rate_hz = rate_hz
        self.t0: float | None = None  # motion time 0 (monotonic); None: held at t = 0
        self.paused = threading.Event()
        self.sent = 0
        self._stop = threading.Event()
        self._session: Any = None
        self._thread = threading.Thread(target=self._run, name="tracks", daemon=True)

    def open(self) -> None:
        """Open the session (connecting to the daemon's listener) and start publishing."""
        import zenoh

        conf = _zenoh_config(
            ZenohOptions(mode="peer", connect_endpoints=(self.endpoint,), multicast_scouting=False)
        )
        self._session = zenoh.open(conf)
        self._thread.start()

    def go(self) -> None:
        """Start the obstacles' motion now."""
        self.t0 = time.monotonic()

    def motion_time(self, t_mono: float) -> float:
        """Motion time of a monotonic instant."""
        return 0.0 if self.t0 is None else max(t_mono - self.t0, 0.0)

    def close(self) -> None:
        """Stop publishing and close the session."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(3.0)
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.paused.is_set():
                ts = self.motion_time(now)
                stamp = time.time_ns()
                for ob in self.obstacles:
                    pos, vel = ob.at(ts)
                    payload = track_payload(
                        track_id=ob.id,
                        source=self.source,
                        stamp_utc_ns=stamp,
                        origin="home",
                        pos_ned_m=[float(x) for x in pos],
                        vel_ned_m_s=[float(x) for x in vel],
                        radius_m=ob.radius_m,
                    )
                    with contextlib.suppress(Exception):
                        self._session.put(
                            obstacle_key("blf", self.source, ob.id), encode_payload(payload)
                        )
                        self.sent += 1
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))

    def clearance(self, samples: Sequence[Sample], vehicle_radius_m: float) -> float:
        """Minimum over samples and obstacles of centre distance minus both radii."""
        best = math.inf
        for s in samples:
            ts = self.motion_time(s.t)
            for ob in self.obstacles:
                pos, _ = ob.at(ts)
                d = math.dist(s.pos, [float(x) for x in pos]) - ob.radius_m - vehicle_radius_m
                best = min(best, d)
        return best


# ------------------------------------------------------------------------------------ daemon


class Daemon:
    """``companion run -c MISSION`` as a subprocess (its log stays in the temporary directory)."""

    def __init__(self, workdir: Path, mission: dict[str, Any]) -> None:
        self.workdir = workdir
        self.path = workdir / "mission.yaml"
        self.path.write_text(yaml.safe_dump(mission), encoding="utf-8")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start it."""
        out = (self.workdir / "daemon.log").open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "-c", str(self.path)],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )

    def signal(self, sig: int) -> None:
        """Send a signal."""
        assert self.proc is not None
        self.proc.send_signal(sig)

    def wait(self, timeout_s: float) -> int:
        """Wait for exit; return the code."""
        assert self.proc is not None
        return self.proc.wait(timeout_s)

    def stop(self) -> None:
        """Kill it if still running."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)

    def log_tail(self, n: int = 40) -> str:
        """The last lines of its console (for failure messages only, never for judging)."""
        path = self.workdir / "daemon.log"
        return (
            "\n".join(path.read_text(errors="replace").splitlines()[-n:]) if path.exists() else ""
        )


# ---------------------------------------------------------------------------------- TCP proxy


class TcpProxy:
    """Loopback TCP forwarder daemon -> proxy -> SITL; `drop()` cuts the link for a while."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(4)
        self.port = int(self.listener.getsockname()[1])
        self.accepted: list[float] = []
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._upstream: socket.socket | None = None
        self._refuse_until = 0.0
        self._stop = threading.Event()
        threading.Thread(target=self._accept, name="proxy", daemon=True).start()

    def _upstream_sock(self) -> socket.socket:
        # One persistent connection to SITL's SERIAL0: ArduPilot's TCP port takes one client.
        if self._upstream is None:
            self._upstream = socket.create_connection(("127.0.0.1", self.target_port), 10.0)
            self._upstream.settimeout(None)
        return self._upstream

    def _accept(self) -> None:
        self.listener.settimeout(0.2)
        while not self._stop.is_set():
            try:
                client, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if time.monotonic() < self._refuse_until:
                client.close()
                continue
            self.accepted.append(time.monotonic())
            up = self._upstream_sock()
            pair = (client, up)
            self._pairs.append(pair)
            threading.Thread(target=self._pump, args=(client, up, True), daemon=True).start()
            threading.Thread(target=self._pump, args=(up, client, False), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, from_client: bool) -> None:
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:
                return
            client = src if from_client else dst
            if all(p[0] is not client for p in self._pairs):
                return  # a dropped pair: stop forwarding the SITL's bytes to it
            with contextlib.suppress(OSError):
                dst.sendall(data)

    def drop(self, refuse_s: float) -> None:
        """Reset the daemon's connection and refuse new ones for ``refuse_s``."""
        self._refuse_until = time.monotonic() + refuse_s
        for client, _ in self._pairs:
            with contextlib.suppress(OSError):
                client.setsockopt(
                    socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00"
                )
                client.close()
        self._pairs.clear()

    def close(self) -> None:
        """Stop."""
        self._stop.set()
        for s in [self.listener, *(c for c, _ in self._pairs)]:
            with contextlib.suppress(OSError):
                s.close()
        if self._upstream is not None:
            with contextlib.suppress(OSError):
                self._upstream.close()


# --------------------------------------------------------------------------- mission builder


def mission_for(
    sitl: Sitl,
    *,
    goals: list[dict[str, Any]],
    zenoh_port: int | None = None,
    url: str | None = None,
    workdir: Path,
    **extra: Any,
) -> dict[str, Any]:
    """A mission for this SITL: auto engagement, the tier's limits, tracks over Zenoh if given."""
    m: dict[str, Any] = {
        "version": 1,
        "name": f"sitl-{sitl.autopilot}",
        "connection": {"url": url or sitl.daemon_url, "connect_timeout_s": 60.0},
        "autopilot": sitl.autopilot,
        "engagement": "auto",
        "takeoff_height_m": 3.0,
        "vehicle_radius_m": 0.25,
        "limits": {
            "max_speed_m_s": 2.0,
            "max_accel_m_s2": 3.0,
            "max_yaw_rate_rad_s": 1.5,
            "max_pitch_rate_rad_s": 1.5,
            "tau_s": 0.4,
        },
        "goals": goals,
        "arrival_tolerance_m": 0.3,
        "end_action": "hold",
        "flight_log": str(workdir / "flight_log.csv"),
    }
    if zenoh_port is not None:
        m["obstacles_from"] = "tracks"
        m["zenoh"] = {
            "mode": "peer",
            "listen_endpoints": [f"tcp/127.0.0.1:{zenoh_port}"],
            "multicast_scouting": False,
        }
        m["tracks"] = {
            "required_sources": [TrackPublisher.source],
            "source_timeout_s": 1.0,
            "local_origin": "home",
        }
    m.update(extra)
    return m


# -------------------------------------------------------------------------------- one flight


class Flight:
    """One SITL + ground link (+ tracks, + daemon) in one temporary directory."""

    def __init__(self, sitl: Sitl) -> None:
        self.sitl = sitl
        self.ground = GroundLink(sitl)
        self.tracks: TrackPublisher | None = None
        self.daemon: Daemon | None = None
        self.proxy: TcpProxy | None = None
        self.armable_after_s = math.nan

    @property
    def workdir(self) -> Path:
        """The flight's temporary directory."""
        return self.sitl.workdir

    def boot(
        self, *, sticks: tuple[int, ...] | None = STICKS_AT_REST, timeout_s: float = 120.0
    ) -> None:
        """Start the SITL, connect the ground link, hold the sticks, wait until armable."""
        t0 = time.monotonic()
        self.sitl.start()
        self.ground.open()
        self.ground.set_sticks(sticks)
        self.ground.wait_armable(timeout_s)
        self.armable_after_s = time.monotonic() - t0
        self.set_up_vehicle()

    def set_up_vehicle(self, **override: float) -> None:
        """Set the parameters the README asks users to set (the daemon's pre-flight check
        refuses the firmware defaults): ArduCopter ``GUID_TIMEOUT`` 1 s, PX4 ``COM_OBL_RC_ACT``
        5 (Hold). ``override``: other values or parameters for a case."""
        for name, value in (SETUP_PARAMS[self.sitl.autopilot] | override).items():
            self.ground.set_param(name, value, int32=name in PX4_INT_PARAMS)

    def start_daemon(self, mission: dict[str, Any]) -> Daemon:
        """Write the mission and start ``companion run``."""
        self.daemon = Daemon(self.workdir, mission)
        self.daemon.start()
        return self.daemon

    def close(self) -> None:
        """Stop everything (daemon, publisher, ground link, SITL)."""
        if self.daemon is not None:
            self.daemon.stop()
        if self.tracks is not None:
            self.tracks.close()
        if self.proxy is not None:
            self.proxy.close()
        self.ground.close()
        self.sitl.stop()

    def diagnostics(self) -> str:
        """For assertion messages: modes seen, daemon and SITL tails."""
        modes = [(round(t, 1), m, a) for t, m, a in self.ground.rec.modes]
        parts = [f"modes: {modes}"]
        if self.daemon is not None:
            parts.append("daemon:\n" + self.daemon.log_tail())
        parts.append("sitl:\n" + self.sitl.log_tail(10))
        return "\n".join(parts)


@contextlib.contextmanager
def flight(make: Callable[[Path], Sitl], keep: bool = False) -> Iterator[Flight]:
    """A `Flight` in a fresh temporary directory, always torn down."""
    workdir = Path(tempfile.mkdtemp(prefix="blf-sitl-"))
    f = Flight(make(workdir))
    try:
        yield f
    finally:
        f.close()
        if not keep and not os.environ.get("SITL_KEEP"):
            shutil.rmtree(workdir, ignore_errors=True)


# ---------------------------------------------------------------------------------- measures


def speed_h(s: Sample) -> float:
    """Horizontal speed."""
    return math.hypot(s.vel[0], s.vel[1])


def speed3(s: Sample) -> float:
    """3D speed."""
    return math.hypot(*s.vel)


def stop_after(
    samples: Sequence[Sample],
    t0: float,
    below_m_s: float = 0.1,
    dwell_s: float = 0.5,
    horizontal: bool = False,
) -> tuple[float, float] | None:
    """Distance flown from t0 until the speed stays below ``below_m_s`` for ``dwell_s``; when.

    With ``horizontal`` the horizontal speed and distance only (a vehicle that lands after a
    stop has stopped horizontally).
    """
    after = [s for s in samples if s.t >= t0]
    if not after:
        return None
    speed = speed_h if horizontal else speed3
    start = after[0]
    for i, s in enumerate(after):
        window = [w for w in after[i:] if w.t <= s.t + dwell_s]
        if window[-1].t - s.t >= dwell_s * 0.9 and all(speed(w) < below_m_s for w in window):
            d = math.dist(start.pos[:2], s.pos[:2]) if horizontal else math.dist(start.pos, s.pos)
            return d, s.t - t0
    return None


def engage(
    f: Flight,
    mission: dict[str, Any],
    *,
    obstacles: Sequence[Obstacle] | None = None,
    airborne_m: float = 2.5,
    timeout_s: float = 60.0,
    start_motion: bool = True,
) -> float:
    """Start the publisher (if obstacles) and the daemon; wait until it flies at height.

    The obstacles' motion starts when the vehicle is airborne (they wait at their t = 0 state),
    so they cross the path as the case intends rather than during the takeoff.

    Returns:
        The monotonic time at which the vehicle was airborne in the guided mode.
    """
    if obstacles is not None:
        endpoint = mission["zenoh"]["listen_endpoints"][0]
        f.tracks = TrackPublisher(endpoint, obstacles)
    f.start_daemon(mission)
    if f.tracks is not None:
        # The daemon listens; connect once it is up (Zenoh retries the connect by itself too).
        time.sleep(1.0)
        f.tracks.open()
    try:
        wait_for(
            lambda: f.ground.mode == f.sitl.guided_mode and f.ground.height_m() > airborne_m,
            timeout_s,
            f"the daemon to take off to {airborne_m} m in {f.sitl.guided_mode}",
        )
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n{f.diagnostics()}") from exc
    t = time.monotonic()
    if f.tracks is not None and start_motion:
        f.tracks.go()
    return t


def distance_to(s: Sample, goal: Sequence[float]) -> float:
    """Distance from a sample to a NED point."""
    return math.dist(s.pos, goal)


# ------------------------------------------------------------------------- scripts' CLI


def default_ardupilot_defaults(binary: Path) -> Path:
    """``build/sitl/bin/arducopter`` -> ``Tools/autotest/default_params/copter.parm`` beside it."""
    return binary.parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"


def add_sitl_arguments(parser: argparse.ArgumentParser) -> None:
    """``--ardupilot BIN [--defaults PARM] | --px4 ROOTFS`` (scripts/sitl)."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--ardupilot", type=Path, help="arducopter SITL binary")
    src.add_argument("--px4", type=Path, help="px4_sitl_default/rootfs directory")
    parser.add_argument("--defaults", type=Path, help="ArduCopter defaults (copter.parm)")


def sitl_from_arguments(args: argparse.Namespace, prefix: str) -> Sitl:
    """The SITL those arguments name, in a fresh temporary directory."""
    workdir = Path(tempfile.mkdtemp(prefix=prefix))
    if args.ardupilot is not None:
        binary = args.ardupilot.resolve()
        return ArduCopterSitl(binary, args.defaults or default_ardupilot_defaults(binary), workdir)
    return Px4Sitl(args.px4.resolve(), workdir)
