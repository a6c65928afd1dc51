"""Transports of the mock: one UDP socket and an optional TCP server, with fault injection.

Outgoing messages are packed once and fanned out as one datagram per message to every UDP
target and TCP client. Incoming bytes go through a per-peer pymavlink parser (a stream parser
keeps state, so peers must not share one) with robust parsing, so garbage surfaces as BAD_DATA
instead of an exception. Per-datagram faults (loss, delay, duplication, reordering, corruption)
act on UDP; blackouts cut UDP and TCP.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import struct
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.faults import FaultInjector

logger = logging.getLogger(__name__)

Address = tuple[str, int]
MessageHandler = Callable[[Any, str], None]

# Peers that spoke to us recently get our stream, like PX4/ArduPilot answering the last sender.
_MAX_UDP_PEERS = 8
# A TCP client that stops reading must not make the mock buffer without bound.
_MAX_TCP_BUFFER_BYTES = 1 << 20


class Link:
    """UDP + TCP endpoints of one vehicle.

    Args:
        make_parser: Returns a fresh pymavlink parser (shared signing state) per peer.
        on_message: Called with every parsed message (including BAD_DATA) and a peer label.
        tx_faults: Fault injector of the vehicle -> client direction.
        rx_faults: Fault injector of the client -> vehicle direction.
        sim_now: Returns the current sim time (blackout windows are in sim seconds).
    """

    def __init__(
        self,
        make_parser: Callable[[], Any],
        on_message: MessageHandler,
        tx_faults: FaultInjector,
        rx_faults: FaultInjector,
        sim_now: Callable[[], float],
    ) -> None:
        self._make_parser = make_parser
        self._on_message = on_message
        self._tx_faults = tx_faults
        self._rx_faults = rx_faults
        self._sim_now = sim_now
        self._udp: asyncio.DatagramTransport | None = None
        self._udp_targets: list[Address] = []
        self._udp_peers: OrderedDict[Address, Any] = OrderedDict()
        self._tcp_server: asyncio.Server | None = None
        self._tcp_listen: Address | None = None
        self._tcp_clients: dict[str, tuple[asyncio.StreamWriter, Any]] = {}
        self._tcp_tasks: set[asyncio.Task[None]] = set()
        self._pending: set[asyncio.TimerHandle] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.udp_port: int | None = None
        self.tcp_port: int | None = None
        self.bytes_in = 0
        self.bytes_out = 0
        self.cancelled_in_flight = 0

    async def open(
        self, udp_listen: Address, udp_targets: tuple[Address, ...], tcp_listen: Address | None
    ) -> None:
        """Bind the sockets (port 0 picks a free port; read ``udp_port`` / ``tcp_port``)."""
        self._loop = asyncio.get_running_loop()
        self._udp_targets = list(udp_targets)
        link = self

        class _Udp(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
                link._on_datagram(data, (str(addr[0]), int(addr[1])))

            def error_received(self, exc: Exception) -> None:
                # ICMP port unreachable when no client listens yet: normal on loopback.
                logger.debug("udp error: %s", exc)

        transport, _ = await self._loop.create_datagram_endpoint(_Udp, local_addr=udp_listen)
        self._udp = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            # Bursts (a parameter upload, a test's ping flood) must not overflow the kernel queue.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.udp_port = int(transport.get_extra_info("sockname")[1])
        if tcp_listen is not None:
            self._tcp_listen = tcp_listen
            await self.start_tcp()

    async def start_tcp(self) -> None:
        """(Re)start the TCP server, on the port it had before if it had one."""
        if self._tcp_listen is None or self._tcp_server is not None:
            return
        port = self.tcp_port if self.tcp_port is not None else self._tcp_listen[1]
        self._tcp_server = await asyncio.start_server(
            self._on_tcp_client, self._tcp_listen[0], port
        )
        self.tcp_port = int(self._tcp_server.sockets[0].getsockname()[1])

    async def stop_tcp(self, reset: bool = False) -> None:
        """Stop the TCP server and drop every client: end of stream, or a reset (RST)."""
        if self._tcp_server is None:
            return
        self._tcp_server.close()
        for writer, _ in list(self._tcp_clients.values()):
            if reset:
                sock = writer.get_extra_info("socket")
                if sock is not None:
                    # Linger 0: close() sends RST instead of FIN (a crashed or rebooted server).
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                writer.transport.abort()
            else:
                writer.close()
        for task in list(self._tcp_tasks):
            task.cancel()
        for task in list(self._tcp_tasks):
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await task
        await self._tcp_server.wait_closed()
        self._tcp_server = None

    async def close(self) -> None:
        """Close every socket and cancel delayed deliveries."""
        # Datagrams still "in flight" (delayed by a fault) die with the link; count them.
        self.cancelled_in_flight += len(self._pending)
        for handle in self._pending:
            handle.cancel()
        self._pending.clear()
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        await self.stop_tcp()

    # -- outgoing ----------------------------------------------------------------------------

    def destinations(self) -> list[Address]:
        """Current UDP destinations (configured targets plus recent peers)."""
        out = list(self._udp_targets)
        out.extend(addr for addr in self._udp_peers if addr not in out)
        return out

    def send(self, data: bytes) -> None:
        """Send one packed message to every destination, through the TX faults."""
        now_s = self._sim_now()
        self.bytes_out += len(data)
        if self._udp is not None:
            for addr in self.destinations():
                for delay_s, payload in self._tx_faults.plan(data, now_s):
                    self._later(delay_s, self._udp_sendto, payload, addr)
        if self._tcp_clients and not self._tx_faults.in_blackout(now_s):
            for writer, _ in list(self._tcp_clients.values()):
                transport = writer.transport
                if (
                    transport.is_closing()
                    or transport.get_write_buffer_size() > _MAX_TCP_BUFFER_BYTES
                ):
                    continue
                writer.write(data)

    def _udp_sendto(self, payload: bytes, addr: Address) -> None:
        if self._udp is not None:
            self._udp.sendto(payload, addr)

    def _later(self, delay_s: float, fn: Callable[..., None], *args: Any) -> None:
        if delay_s <= 0.0:
            fn(*args)
            return
        assert self._loop is not None
        handle: asyncio.TimerHandle | None = None

        def run() -> None:
            if handle is not None:
                self._pending.discard(handle)
            fn(*args)

        handle = self._loop.call_later(delay_s, run)
        self._pending.add(handle)

    # -- incoming ----------------------------------------------------------------------------

    def _on_datagram(self, data: bytes, addr: Address) -> None:
        self.bytes_in += len(data)
        for delay_s, payload in self._rx_faults.plan(data, self._sim_now()):
            self._later(delay_s, self._parse_udp, payload, addr)

    def _parse_udp(self, data: bytes, addr: Address) -> None:
        parser = self._udp_peers.get(addr)
        if parser is None:
            parser = self._make_parser()
            self._udp_peers[addr] = parser
            if len(self._udp_peers) > _MAX_UDP_PEERS:
                self._udp_peers.popitem(last=False)
        else:
            self._udp_peers.move_to_end(addr)
        self.feed(parser, data, f"udp:{addr[0]}:{addr[1]}")

    def feed(self, parser: Any, data: bytes, peer: str) -> None:
        """Parse ``data`` with ``parser`` and hand every message (or BAD_DATA) on."""
        try:
            msgs = parser.parse_buffer(data)
        except Exception as exc:  # pymavlink raises plain errors on some malformed input.
            self._on_message(
                mavlink.MAVLink_bad_data(bytearray(data), f"parser error: {exc}"), peer
            )
            return
        for msg in msgs or ():
            self._on_message(msg, peer)

    async def _on_tcp_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        peer_addr = writer.get_extra_info("peername")
        peer = f"tcp:{peer_addr[0]}:{peer_addr[1]}"
        parser = self._make_parser()
        self._tcp_clients[peer] = (writer, parser)
        task = asyncio.current_task()
        if task is not None:
            self._tcp_tasks.add(task)
        logger.info("tcp client %s connected", peer)
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                self.bytes_in += len(data)
                if self._rx_faults.in_blackout(self._sim_now()):
                    continue
                self.feed(parser, data, peer)
        except ConnectionError:
            pass
        finally:
            self._tcp_clients.pop(peer, None)
            if task is not None:
                self._tcp_tasks.discard(task)
            writer.close()
            logger.info("tcp client %s disconnected", peer)
