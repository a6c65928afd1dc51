"""asyncio transports for MAVLink: UDP in/out, TCP client and serial, each feeding the codec.

URL forms (the same as MAVProxy / pymavlink, which users know):

* ``udpin:0.0.0.0:14540``  listen; reply to the address the vehicle sends from
* ``udpout:127.0.0.1:14550``  send to a fixed address; replies come back to our port
* ``tcp:127.0.0.1:5760``  connect to a TCP server (ArduPilot SITL's default)
* ``serial:/dev/ttyAMA0:921600``  a UART at the given baud rate

Every transport is callback-driven (a ``DatagramProtocol``, a ``Protocol`` or a reader on the
serial fd): bytes go straight into `MavlinkCodec.receive_data` on the event loop, stamped with
the monotonic receive time and the sender's address (UDP). No threads, no polling (MAVLINK.md
measured this as the cheapest sound pattern).

With ``udpin`` the link replies to whoever spoke first until `MavlinkLink.lock_peer` pins the
vehicle's address; after that nobody else can redirect our replies.

A TCP connection that ends (end of stream, reset) and a serial port that hangs up (EIO, end of
file) are closed at once and reopened after a capped, jittered exponential back-off
(`Backoff`); while it is down `MavlinkLink.connected` is False, nothing is read, and sends are
dropped and counted. UDP has no connection to lose.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import random
import termios
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.errors import LinkError
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.events import Event
from companion.mavlink.url import LinkUrl, parse_url
from companion.ratelimit import RateLimitedLogger

logger = logging.getLogger(__name__)

__all__ = ["Address", "Backoff", "EventSink", "LinkStats", "LinkUrl", "MavlinkLink", "parse_url"]

Address = tuple[str | Any, int]
EventSink = Callable[[list[Event], float, Address | None], None]
"""Called with the events of one received chunk, its monotonic receive time and its sender
(the UDP source address; None on TCP and serial, which have one peer)."""

_TCP_CONNECT_TIMEOUT_S = 5.0
"""Longest wait for a TCP connect (a black-holed host would otherwise take minutes)."""


@dataclass(frozen=True, slots=True)
class Backoff:
    """Capped exponential back-off with jitter, between reconnect attempts.

    Attempt k (from 0) waits ``min(max_s, initial_s * 2**k)`` times a random factor in
    [0.5, 1): never a busy loop, never in lock step with another client of the same server.

    Attributes:
        initial_s: Base of the first wait.
        max_s: Longest base wait.
    """

    initial_s: float = 0.25
    max_s: float = 5.0

    def delay_s(self, attempt: int, u: float) -> float:
        """The wait before attempt ``attempt`` for a uniform draw ``u`` in [0, 1)."""
        base = min(self.max_s, self.initial_s * 2.0 ** min(attempt, 32))
        return base * (0.5 + 0.5 * u)


@dataclass(slots=True)
class LinkStats:
    """Transport counters.

    Attributes:
        bytes_in: Bytes received (from anyone).
        bytes_out: Bytes sent.
        packets_out: Sends handed to the OS.
        send_dropped: Sends dropped: no peer yet, or the link is down.
        send_errors: Sends the OS refused, and UDP errors (ICMP unreachable).
        disconnects: TCP connections ended or reset, serial hang-ups.
        reconnect_attempts: Attempts to reopen a lost link.
        reconnects: Attempts that succeeded.
    """

    bytes_in: int = 0
    bytes_out: int = 0
    packets_out: int = 0
    send_dropped: int = 0
    send_errors: int = 0
    disconnects: int = 0
    reconnect_attempts: int = 0
    reconnects: int = 0


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.link._on_data(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on udpout while nobody listens: count, do not die.
        self.link.stats.send_errors += 1
        self.link._log.warning_for("udp-error", "MAVLink UDP error: %s", exc)


class _Stream(asyncio.Protocol):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def data_received(self, data: bytes) -> None:
        self.link._on_data(data, None)

    def connection_lost(self, exc: Exception | None) -> None:
        # Also called after we closed the transport ourselves: the link ignores a stale one.
        self.link._stream_lost(self, f"reset ({exc})" if exc else "end of stream")


class MavlinkLink:
    """One MAVLink connection: a transport, the codec it feeds, and the send path.

    Args:
        url: Where the vehicle is.
        on_events: Called on the event loop with the events of each received chunk, their
            monotonic receive time and their sender (see `EventSink`).
        codec: The codec (one is made if omitted).
        clock: Monotonic clock for receive stamps.
        backoff: Waits between attempts to reopen a lost TCP or serial link.
        rng: Draws the back-off jitter (seed it in tests).

    Attributes:
        connected: The transport is open (False while a lost link waits to be reopened).
    """

    def __init__(
        self,
        url: LinkUrl,
        on_events: EventSink,
        codec: MavlinkCodec | None = None,
        clock: Callable[[], float] = time.monotonic,
        *,
        backoff: Backoff | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.url = url
        self.codec = codec or MavlinkCodec()
        self.stats = LinkStats()
        self.connected = False
        self.backoff = backoff or Backoff()
        self._on_events = on_events
        self._clock = clock
        self._rng = rng or random.Random()
        self._transport: Any = None
        self._stream: _Stream | None = None
        self._peer: Address | None = None
        self._peer_locked = False
        self._fd: int | None = None
        self._closed = False
        self._reconnect_task: asyncio.Task[None] | None = None
        self._down_since_s = 0.0
        self._dropped_logged = 0
        self._log = RateLimitedLogger(logger, 5.0, clock)
        self._datagrams = url.kind in ("udpin", "udpout")

    @property
    def peer(self) -> Address | None:
        """Address replies go to (udpin: learned from the vehicle)."""
        return self._peer

    @property
    def peer_locked(self) -> bool:
        """True once `lock_peer` pinned the reply address (udpin)."""
        return self._peer_locked

    def lock_peer(self, addr: Address) -> None:
        """Reply only to ``addr`` from now on (udpin: the detected vehicle's address)."""
        if self.url.kind == "udpin":
            self._peer = addr
            self._peer_locked = True

    async def open(self) -> None:
        """Open the transport.

        Raises:
            LinkError: the port cannot be bound, the server refuses, the device is missing.
        """
        self._closed = False
        await self._open_transport()
        self.connected = True
        logger.info("MAVLink link open on %s", self.url)

    async def _open_transport(self) -> None:
        loop = asyncio.get_running_loop()
        u = self.url
        try:
            if u.kind == "udpin":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=(u.host, u.port)
                )
            elif u.kind == "udpout":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), remote_addr=(u.host, u.port)
                )
                self._peer = (u.host, u.port)
            elif u.kind == "tcp":
                async with asyncio.timeout(_TCP_CONNECT_TIMEOUT_S):
                    self._transport, self._stream = await loop.create_connection(
                        lambda: _Stream(self), u.host, u.port
                    )
            else:
                self._open_serial(loop)
        except TimeoutError as exc:
            raise LinkError(
                f"cannot open {u}: no answer within {_TCP_CONNECT_TIMEOUT_S:g} s"
            ) from exc
        except (OSError, termios.error) as exc:
            raise LinkError(f"cannot open {u}: {_reason(exc)}") from exc

    # -- losing and reopening the link ---------------------------------------------------------

    def _stream_lost(self, stream: _Stream, reason: str) -> None:
        if stream is self._stream:
            self._lost(f"TCP {reason}")

    def _lost(self, reason: str) -> None:
        """The TCP connection or the serial port is gone: close it and start reopening it."""
        if self._closed or not self.connected:
            return
        self.connected = False
        self.stats.disconnects += 1
        self._drop_transport()
        self._down_since_s = self._clock()
        logger.warning("MAVLink link %s lost: %s; reopening it", self.url, reason)
        self._reconnect_task = asyncio.get_running_loop().create_task(
            self._reconnect(), name="mavlink-reconnect"
        )

    async def _reconnect(self) -> None:
        attempt = 0
        while not self._closed:
            await asyncio.sleep(self.backoff.delay_s(attempt, self._rng.random()))
            if self._closed:
                return
            self.stats.reconnect_attempts += 1
            try:
                await self._open_transport()
            except LinkError as exc:
                attempt += 1
                self._log.log_for(
                    logging.INFO, "reconnect", "MAVLink reconnect attempt %d: %s", attempt, exc
                )
                continue
            if self._closed:  # closed while the connect was in flight
                self._drop_transport()
                return
            self.connected = True
            self.stats.reconnects += 1
            self._reconnect_task = None
            logger.warning(
                "MAVLink link %s reopened after %.1f s (%d attempts)",
                self.url, self._clock() - self._down_since_s, attempt + 1,
            )  # fmt: skip
            return

    def _drop_transport(self) -> None:
        """Close the transport or fd (no reconnect: the caller decides)."""
        if self._fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._fd)
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
        self._stream = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> None:
        fd = os.open(self.url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.url.baud}")
            # Raw 8N1, no flow control, no echo, no line processing.
            attrs[0] = 0
            attrs[1] = 0
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
            attrs[3] = 0
            attrs[4] = speed
            attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        loop.add_reader(fd, self._read_serial)

    def _read_serial(self) -> None:
        if self._fd is None:
            return
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            # A hung-up tty (unplugged adapter, closed pty) reads EIO for ever: stop reading.
            self._lost(f"serial read failed: {_reason(exc)}")
            return
        if not data:
            # Readable with nothing to read: the other end hung up (end of file).
            self._lost("serial hang-up (end of file)")
            return
        self._on_data(data, None)

    def _on_data(self, data: bytes, addr: Address | None) -> None:
        rx_s = self._clock()
        self.stats.bytes_in += len(data)
        events = self.codec.receive_data(data, datagram=self._datagrams)
        if addr is not None and self._peer is None:
            self._peer = addr  # udpin: reply to whoever speaks first until the vehicle is locked
        dropped = self.codec.stats.dropped
        if dropped != self._dropped_logged:
            self._dropped_logged = dropped
            # At most one line every 5 s: bad input must not flood the journal.
            self._log.warning_for(
                "bad-mavlink",
                "dropped bad MAVLink data (%d so far, last: %s)",
                dropped,
                self.codec.stats.last_error,
            )
        if events:
            self._on_events(events, rx_s, addr)

    def send(self, data: bytes) -> bool:
        """Send ``data`` now (non-blocking); False if it was dropped (no peer, closed, full)."""
        try:
            if self._fd is not None:
                if os.write(self._fd, data) < len(data):
                    # The UART's buffer is full: the receiver's CRC drops the torn packet.
                    self.stats.send_errors += 1
                    self._log.warning_for("send", "MAVLink serial write cut short (buffer full)")
                    return False
            elif self._transport is None or self._transport.is_closing():
                self.stats.send_dropped += 1
                return False
            elif self.url.kind == "udpin":
                if self._peer is None:
                    self.stats.send_dropped += 1
                    return False
                self._transport.sendto(data, self._peer)
            elif self.url.kind == "udpout":
                self._transport.sendto(data)
            else:
                self._transport.write(data)
        except OSError as exc:
            self.stats.send_errors += 1
            self._log.warning_for("send", "MAVLink send failed: %s", exc)
            return False
        self.stats.bytes_out += len(data)
        self.stats.packets_out += 1
        return True

    def close(self) -> None:
        """Close the transport and stop reopening it (idempotent)."""
        self._closed = True
        self.connected = False
        task, self._reconnect_task = self._reconnect_task, None
        if task is not None:
            task.cancel()
        self._drop_transport()


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.errno:
        # asyncio's "Connect call failed (...)" hides the reason; the errno names it.
        return os.strerror(exc.errno)
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__
