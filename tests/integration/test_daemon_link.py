"""The asyncio MAVLink transports over real loopback sockets and a pseudo-terminal."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import LinkError
from companion.mavlink import events as ev
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.link import Backoff, MavlinkLink
from companion.mavlink.url import parse_url
from sitl_mock.testing import free_tcp_port, free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

VEHICLE = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def vehicle_heartbeat() -> bytes:
    data: bytes = VEHICLE.heartbeat_encode(2, 12, 0, 0x60000, 4).pack(VEHICLE)
    return data


def parse(data: bytes) -> list[object]:
    return mavlink2.MAVLink(None).parse_buffer(data) or []


class Collector:
    def __init__(self) -> None:
        self.events: list[ev.Event] = []
        self.got = asyncio.Event()

    def __call__(self, events: list[ev.Event], rx_s: float, addr: object) -> None:
        assert rx_s > 0
        self.events += events
        self.got.set()

    async def wait(self) -> None:
        await self.got.wait()


async def until(pred: Callable[[], bool], timeout_s: float = 3.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not pred():  # noqa: ASYNC110 - polls a socket/pty, no event to wait on
            await asyncio.sleep(0.005)


async def test_udpin_learns_the_vehicle_address_and_replies_to_it() -> None:
    port = free_udp_port()
    got = Collector()
    link = MavlinkLink(parse_url(f"udpin:127.0.0.1:{port}"), got)
    await link.open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    try:
        assert not link.send(MavlinkCodec().encode_heartbeat(3))  # nobody to reply to yet
        peer.sendto(vehicle_heartbeat(), ("127.0.0.1", port))
        await asyncio.wait_for(got.wait(), 3.0)
        assert isinstance(got.events[0], ev.Heartbeat) and got.events[0].autopilot == 12
        assert link.send(MavlinkCodec().encode_heartbeat(3))
        loop = asyncio.get_running_loop()
        data = await asyncio.wait_for(loop.sock_recv(peer, 2048), 3.0)
        assert parse(data)[0].get_type() == "HEARTBEAT"  # type: ignore[attr-defined]
    finally:
        link.close()
        peer.close()


async def test_udpout_sends_to_its_address_and_hears_the_reply() -> None:
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    got = Collector()
    link = MavlinkLink(parse_url(f"udpout:127.0.0.1:{peer.getsockname()[1]}"), got)
    await link.open()
    try:
        assert link.send(MavlinkCodec().encode_heartbeat(3))
        loop = asyncio.get_running_loop()
        data, addr = await asyncio.wait_for(loop.sock_recvfrom(peer, 2048), 3.0)
        assert parse(data)[0].get_srcComponent() == 191  # type: ignore[attr-defined]
        await loop.sock_sendto(peer, vehicle_heartbeat(), addr)
        await asyncio.wait_for(got.wait(), 3.0)
        assert isinstance(got.events[0], ev.Heartbeat)
    finally:
        link.close()
        peer.close()


async def test_tcp_client_exchanges_with_a_server() -> None:
    received = bytearray()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(vehicle_heartbeat())
        await writer.drain()
        received.extend(await reader.read(2048))
        writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    got = Collector()
    link = MavlinkLink(parse_url(f"tcp:127.0.0.1:{port}"), got)
    await link.open()
    try:
        await asyncio.wait_for(got.wait(), 3.0)
        assert link.send(MavlinkCodec().encode_heartbeat(3))
        await until(lambda: len(received) > 0)
        assert parse(bytes(received))[0].get_type() == "HEARTBEAT"  # type: ignore[attr-defined]
    finally:
        link.close()
        server.close()
        await server.wait_closed()


async def test_serial_reads_and_writes_a_tty_at_its_baud_rate() -> None:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    got = Collector()
    link = MavlinkLink(parse_url(f"serial:{os.ttyname(slave)}:921600"), got)
    await link.open()
    try:
        os.write(master, vehicle_heartbeat())
        await asyncio.wait_for(got.wait(), 3.0)
        assert isinstance(got.events[0], ev.Heartbeat)
        assert link.send(MavlinkCodec().encode_heartbeat(3))
        out = bytearray()

        def read_some() -> bool:
            with contextlib.suppress(BlockingIOError):
                out.extend(os.read(master, 2048))
            return len(parse(bytes(out))) == 1

        await until(read_some)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


async def test_bad_bytes_are_counted_logged_once_and_dropped(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_udp_port()
    got = Collector()
    link = MavlinkLink(parse_url(f"udpin:127.0.0.1:{port}"), got)
    await link.open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with caplog.at_level(logging.WARNING, logger="companion.mavlink.link"):
            for _ in range(50):
                peer.sendto(b"\xfd\x09garbage-not-mavlink" * 3, ("127.0.0.1", port))
            peer.sendto(vehicle_heartbeat(), ("127.0.0.1", port))
            await asyncio.wait_for(got.wait(), 3.0)
        assert link.codec.stats.bad_data >= 50
        assert [e for e in got.events if isinstance(e, ev.Heartbeat)]
        warnings = [r for r in caplog.records if "bad MAVLink" in r.getMessage()]
        assert len(warnings) == 1  # rate-limited
    finally:
        link.close()
        peer.close()


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("serial:/dev/does-not-exist:57600", "No such file"),
        ("udpin:192.0.2.1:14540", "cannot open"),  # not an address of this host
    ],
)
async def test_unopenable_links_raise_link_error(url: str, reason: str) -> None:
    with pytest.raises(LinkError, match=reason):
        await MavlinkLink(parse_url(url), Collector()).open()


async def test_refused_tcp_raises_link_error() -> None:
    port = free_tcp_port()
    with pytest.raises(LinkError, match="refused"):
        await MavlinkLink(parse_url(f"tcp:127.0.0.1:{port}"), Collector()).open()


# -- losing the link and getting it back ----------------------------------------------------------

FAST = Backoff(0.05, 0.4)
"""Short waits, so a test sees several attempts; the cap keeps the CPU bound meaningful."""


async def cpu_share_while(pred: Callable[[], bool], window_s: float) -> float:
    """The process CPU time spent per wall second over ``window_s`` while ``pred()`` holds."""
    wall0, cpu0 = time.monotonic(), time.process_time()
    end = wall0 + window_s
    while time.monotonic() < end:  # an observation window, not a sync sleep
        assert pred()
        await asyncio.sleep(0.1)
    return (time.process_time() - cpu0) / (time.monotonic() - wall0)


@pytest.mark.parametrize("how", ["eof", "reset"])
async def test_a_lost_tcp_connection_is_reopened_with_backoff_and_no_busy_loop(how: str) -> None:
    clients: list[asyncio.StreamWriter] = []

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        clients.append(writer)
        writer.write(vehicle_heartbeat())
        await writer.drain()
        with contextlib.suppress(ConnectionError):
            await reader.read()  # until the client goes

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    got = Collector()
    link = MavlinkLink(parse_url(f"tcp:127.0.0.1:{port}"), got, backoff=FAST)
    await link.open()
    try:
        await asyncio.wait_for(got.wait(), 3.0)
        # The server goes away: it stops listening and ends (or resets) the connection.
        server.close()
        for w in clients:
            if how == "reset":
                w.get_extra_info("socket").setsockopt(
                    socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0)
                )
                w.transport.abort()
            else:
                w.close()
        await server.wait_closed()
        await until(lambda: not link.connected)
        assert link.stats.disconnects == 1
        assert not link.send(MavlinkCodec().encode_heartbeat(3))  # dropped, counted
        share = await cpu_share_while(lambda: not link.connected, 2.0)
        assert share < 0.01, f"{100 * share:.2f} % of a core while disconnected"
        attempts = link.stats.reconnect_attempts
        assert 3 <= attempts <= 12  # backing off: 50 ms doubling to a 0.4 s cap over 2 s
        # The server is back on the same port: the link reopens and reads again.
        got.got.clear()
        server = await asyncio.start_server(serve, "127.0.0.1", port)
        await until(lambda: link.connected, 3.0)
        await asyncio.wait_for(got.wait(), 3.0)
        assert link.stats.reconnects == 1
    finally:
        link.close()
        server.close()
        await server.wait_closed()


async def test_a_hung_up_serial_port_is_closed_without_spinning_and_reopened(
    tmp_path: Path,
) -> None:
    master, slave = os.openpty()
    device = tmp_path / "ttyVEHICLE"  # a stable name, like /dev/serial/by-id/...
    device.symlink_to(os.ttyname(slave))
    got = Collector()
    link = MavlinkLink(parse_url(f"serial:{device}:57600"), got, backoff=FAST)
    await link.open()
    try:
        os.write(master, vehicle_heartbeat())
        await asyncio.wait_for(got.wait(), 3.0)
        # Unplugged: the other end of the pty goes away (reads now fail with EIO for ever).
        os.close(master)
        os.close(slave)
        await until(lambda: not link.connected)
        reads = link.stats.bytes_in
        share = await cpu_share_while(lambda: not link.connected, 2.0)
        assert share < 0.01, f"{100 * share:.2f} % of a core while hung up"
        assert link.stats.bytes_in == reads and link.stats.disconnects == 1
        assert link.stats.reconnect_attempts >= 3  # it keeps trying, slowly
        # Plugged in again (a new tty behind the same name): reopened, reading again.
        master, slave = os.openpty()
        device.unlink()
        device.symlink_to(os.ttyname(slave))
        await until(lambda: link.connected, 3.0)
        got.got.clear()
        os.write(master, vehicle_heartbeat())
        await asyncio.wait_for(got.wait(), 3.0)
        assert link.stats.reconnects == 1
    finally:
        link.close()
        for fd in (master, slave):
            with contextlib.suppress(OSError):
                os.close(fd)


async def test_a_closed_link_stops_reopening() -> None:
    port = free_tcp_port()
    server = await asyncio.start_server(lambda r, w: None, "127.0.0.1", port)
    link = MavlinkLink(parse_url(f"tcp:127.0.0.1:{port}"), Collector(), backoff=FAST)
    await link.open()
    server.close()
    await server.wait_closed()
    link._lost("test")
    link.close()
    await asyncio.sleep(0.3)
    assert link.stats.reconnect_attempts == 0 and not link.connected
