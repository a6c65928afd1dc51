"""Test helpers for anyone who flies against the mock: free ports, clients, a socket-free stack.

`StackSim` steps a flight stack and the point mass without sockets or clocks.

`MavClient` is deliberately simple and synchronous (a UDP socket plus a pymavlink parser): tests
of the mock must not depend on companion's MAVLink layer, which the mock exists to test.
Waiting is always on a condition with a deadline; ``every`` callbacks let a test keep a setpoint
stream going while it waits.
"""

from __future__ import annotations

import math
import socket
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import wrap_pi
from sitl_mock.dynamics import BodyState, DynamicsParams, step
from sitl_mock.flightstack import FlightStack, Result, SetpointMsg

# MAV_PROTOCOL signing epoch (2015-01-01).
_SIGNING_EPOCH_S = 1420070400
TYPE_MASK_VEL_YAW_RATE = 0x05C7  # velocity + yaw rate (ignore position, acceleration, yaw)
TYPE_MASK_VEL_ONLY = 0x0DC7  # velocity only (yaw and yaw rate ignored)
TYPE_MASK_POS_ONLY = 0x0DF8  # position only


def free_udp_port(host: str = "127.0.0.1") -> int:
    """Return a UDP port that was free a moment ago (bind to port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


class MavClient:
    """A minimal MAVLink 2 ground client over UDP.

    Args:
        vehicle_port: UDP port of the mock (where commands are sent).
        listen_port: Local port to bind (0: any; give it to the mock as its UDP target).
        system_id: Our system id.
        component_id: Our component id (191: onboard computer, as a companion).
        signing_key: Sign outgoing messages with this 32-byte key.
        host: Loopback address.

    Attributes:
        received: Count of received messages by type (BAD_DATA included).
        last: The last message of each type.
    """

    def __init__(
        self,
        vehicle_port: int,
        listen_port: int = 0,
        *,
        system_id: int = 245,
        component_id: int = 191,
        signing_key: bytes | None = None,
        host: str = "127.0.0.1",
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind((host, listen_port))
        self.port = int(self.sock.getsockname()[1])
        self.vehicle_addr = (host, vehicle_port)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100_000)
            self.mav.signing.allow_unsigned_callback = lambda _m, _id: True
        self.received: Counter[str] = Counter()
        self.last: dict[str, Any] = {}
        self.log: list[tuple[float, Any]] = []
        self.keep_log = False
        # Messages that arrived in the same batch after the one a wait matched: not lost.
        self._backlog: list[Any] = []

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- sending -----------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        """Pack and send one message to the vehicle."""
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(data, self.vehicle_addr)

    def send_raw(self, data: bytes) -> None:
        """Send raw bytes (garbage tests)."""
        self.sock.sendto(data, self.vehicle_addr)

    def heartbeat(self) -> None:
        """Send a companion heartbeat (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID)."""
        self.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))

    def command_long(self, command: int, *params: float, target_system: int = 1) -> None:
        """Send a COMMAND_LONG to the autopilot component."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(mavlink.MAVLink_command_long_message(target_system, 1, command, 0, *p))

    def velocity(
        self,
        vel_m_s: tuple[float, float, float],
        yaw_rate_rad_s: float = 0.0,
        *,
        frame: int = 1,
        type_mask: int = TYPE_MASK_VEL_YAW_RATE,
        target_system: int = 1,
        pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
    ) -> None:
        """Send a SET_POSITION_TARGET_LOCAL_NED (default: NED velocity + yaw rate)."""
        self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, target_system, 1, frame, type_mask, *pos_m, *vel_m_s, 0.0, 0.0, 0.0,
                yaw_rad, yaw_rate_rad_s,
            )
        )  # fmt: skip

    # -- receiving ---------------------------------------------------------------------------

    def poll(self, timeout_s: float) -> list[Any]:
        """Receive whatever arrives within ``timeout_s`` (at least one datagram if any comes)."""
        out: list[Any] = self._backlog
        self._backlog = []
        if out:
            timeout_s = 0.0
        deadline = time.monotonic() + timeout_s
        self.sock.settimeout(max(timeout_s, 0.0001))
        while True:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                break
            out.extend(self._parse(data))
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self.sock.settimeout(max(min(remaining, 0.001), 0.0001) if out else remaining)
        return out

    def _parse(self, data: bytes) -> list[Any]:
        msgs = self.mav.parse_buffer(data) or []
        now = time.monotonic()
        for msg in msgs:
            mtype = msg.get_type()
            self.received[mtype] += 1
            self.last[mtype] = msg
            if self.keep_log:
                self.log.append((now, msg))
        return list(msgs)

    def wait_until(
        self,
        condition: Callable[[], bool],
        timeout_s: float,
        every: Callable[[], None] | None = None,
        every_s: float = 0.05,
        what: str = "condition",
    ) -> None:
        """Receive until ``condition()`` holds; call ``every()`` each ``every_s`` meanwhile.

        Raises:
            TimeoutError: the condition did not hold within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        next_every = time.monotonic()
        while True:
            now = time.monotonic()
            if every is not None and now >= next_every:
                every()
                next_every = now + every_s
            if condition():
                return
            if now >= deadline:
                raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")
            self.poll(min(every_s, max(deadline - now, 0.001)))

    def wait_message(
        self,
        mtype: str,
        timeout_s: float,
        predicate: Callable[[Any], bool] | None = None,
        every: Callable[[], None] | None = None,
    ) -> Any:
        """Wait for a message of ``mtype`` (matching ``predicate``) and return it."""
        found: list[Any] = []
        deadline = time.monotonic() + timeout_s
        next_every = time.monotonic()
        while not found:
            now = time.monotonic()
            if every is not None and now >= next_every:
                every()
                next_every = now + 0.05
            if now >= deadline:
                raise TimeoutError(f"no {mtype} within {timeout_s} s")
            batch = self.poll(min(0.05, max(deadline - now, 0.001)))
            for i, msg in enumerate(batch):
                if msg.get_type() == mtype and (predicate is None or predicate(msg)):
                    found.append(msg)
                    self._backlog = batch[i + 1 :]
                    break
        return found[0]

    def command(
        self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 3
    ) -> int:
        """Send a COMMAND_LONG and return the result of its COMMAND_ACK (retried like MAVSDK)."""
        for _ in range(retries + 1):
            self.command_long(command, *params)
            try:
                ack = self.wait_message(
                    "COMMAND_ACK", timeout_s / (retries + 1), lambda m: int(m.command) == command
                )
            except TimeoutError:
                continue
            return int(ack.result)
        raise TimeoutError(f"no COMMAND_ACK for command {command}")

    def heartbeat_msg(self, timeout_s: float = 3.0) -> Any:
        """Wait for the next vehicle HEARTBEAT."""
        return self.wait_message("HEARTBEAT", timeout_s, lambda m: int(m.autopilot) != 8)

    def wait_mode(
        self, custom_mode: int, timeout_s: float, every: Callable[[], None] | None = None
    ) -> None:
        """Wait for a HEARTBEAT reporting ``custom_mode``."""
        self.wait_message(
            "HEARTBEAT",
            timeout_s,
            lambda m: int(m.custom_mode) == custom_mode and int(m.autopilot) != 8,
            every,
        )


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode from main and sub mode."""
    return (main << 16) | (sub << 24)


def angle_close(a_rad: float, b_rad: float, tol_rad: float) -> bool:
    """Whether two headings agree within ``tol_rad`` (wrap-aware)."""
    return abs(wrap_pi(a_rad - b_rad)) <= tol_rad


class StackSim:
    """A flight stack and the point mass, stepped at 100 Hz in sim time (no sockets, no clock).

    Attributes:
        stack: The personality under test.
        truth: The vehicle's true state.
        t: Sim seconds.
        params: The point mass.
    """

    DT = 0.01

    def __init__(self, stack: FlightStack) -> None:
        self.stack = stack
        self.truth = BodyState.resting(np.zeros(3))
        self.t = 0.0
        self.params = DynamicsParams()

    def run(
        self, seconds: float, setpoint: SetpointMsg | None = None, every_s: float = 0.05
    ) -> None:
        """Fly ``seconds``, sending ``setpoint`` every ``every_s`` if given."""
        next_sp = self.t
        for _ in range(round(seconds / self.DT)):
            if setpoint is not None and self.t >= next_sp - 1e-9:
                self.stack.setpoint(setpoint, self.t, self.truth)
                next_sp = self.t + every_s
            self.t += self.DT
            demand = self.stack.demand(self.t, self.truth)
            self.truth = step(self.truth, demand, self.params, self.DT)

    def mode(self, name: str) -> Result:
        """Request the mode called ``name``."""
        return self.stack.request_mode(self.stack.mode_named(name), self.t, self.truth).result

    def arm(self, force: bool = False) -> Result:
        """Arm."""
        return self.stack.arm(force, self.t, self.truth).result

    def takeoff(self, alt: float = math.nan) -> Result:
        """MAV_CMD_NAV_TAKEOFF with ``alt`` in param 7."""
        return self.stack.takeoff((0, 0, 0, 0, 0, 0, alt), self.t, self.truth).result

    @property
    def height_m(self) -> float:
        """Height above home."""
        return -float(self.truth.pos_ned_m[2])

    @property
    def speed_m_s(self) -> float:
        """Speed over ground and vertical together."""
        return float(np.linalg.norm(self.truth.vel_ned_m_s))
