"""Mutual TLS and access control, with the shipped configs/zenoh/ files, on real Zenoh sessions.

A CA and certificates are generated at test time (`sitl_mock.pki`); the shipped router, daemon
and producer files are used as they are, with only the certificate paths and the port put in
(a free loopback port, TLS, no multicast). One router session, the daemon's track layer built
from the mission config (`open_track_layer`), and publishers: the authorised ones' tracks
arrive; a publisher without a certificate, with a certificate from another CA, or with a valid
certificate publishing under keys it is not allowed delivers nothing that reaches the table
(nor anything else on the daemon's session).
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, suppress
from pathlib import Path

import pytest
import zenoh

from companion.config.tracks import PublishConfig, TracksConfig, ZenohConfig
from companion.errors import LinkError
from companion.tracks.codec import encode_track
from companion.tracks.keys import KeySpace
from companion.tracks.schema import LocalNed, Track
from companion.tracks.zenoh_io import TrackLayer, TrackPublisher, open_session, open_track_layer
from sitl_mock.pki import CertPair, TestCA

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

SHIPPED = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
SHIPPED_TLS = "/etc/blf-companion/tls"
KEYS = KeySpace("blf")  # the shipped ACL's prefix


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def deploy(
    template: str, out: Path, port: int, ca: Path, pair: CertPair, shipped_name: str
) -> Path:
    """The shipped file with our CA, ``pair`` (in place of ``shipped_name``'s) and ``port``."""
    text = (SHIPPED / template).read_text(encoding="utf-8")
    for old, new in (
        (f"{SHIPPED_TLS}/{shipped_name}.pem", str(pair.cert)),
        (f"{SHIPPED_TLS}/{shipped_name}.key", str(pair.key)),
        (f"{SHIPPED_TLS}/ca.pem", str(ca)),
        ("tls/127.0.0.1:7447", f"tls/127.0.0.1:{port}"),
    ):
        assert old in text, f"{template} no longer contains {old}"
        text = text.replace(old, new)
    path = out / f"{template.removesuffix('.json5')}-{pair.name}-{id(pair)}.json5"
    path.write_text(text, encoding="utf-8")
    return path


def track(source: str, track_id: str, north_m: float = 10.0) -> Track:
    return Track(track_id, source, time.time_ns(), LocalNed("home", (north_m, 0.0, -5.0)), 1.0)


class Deployment:
    """Router + daemon track layer from the shipped files; producers on demand."""

    def __init__(self, tmp: Path, stack: ExitStack, loop: asyncio.AbstractEventLoop) -> None:
        self.tmp, self.stack = tmp, stack
        self.ca = TestCA(tmp / "ca")
        self.port = free_port()
        router_pair = self.ca.issue("router")
        router_file = deploy("router.json5", tmp, self.port, self.ca.cert, router_pair, "router")
        router = zenoh.open(zenoh.Config.from_file(router_file))
        stack.callback(router.close)
        daemon_file = self.client_file("daemon.json5", self.ca.issue("uav1"), "uav1")
        self.layer: TrackLayer = open_track_layer(
            ZenohConfig(config_file=daemon_file),
            TracksConfig(
                required_sources=("radar1",),
                publish=PublishConfig(vehicle_id="uav1", state_rate_hz=0.0, telemetry_rate_hz=0),
            ),
            loop,
        )
        stack.callback(self.layer.close)
        # Everything the daemon's session receives on the keys it may read, raw.
        self.seen: set[str] = set()
        for key_expr in (KEYS.obstacles_wildcard(), KEYS.vehicles_state_wildcard()):
            sub = self.layer.session.declare_subscriber(
                key_expr, lambda s: self.seen.add(str(s.key_expr))
            )
            stack.callback(sub.undeclare)

    def client_file(self, template: str, pair: CertPair, shipped_name: str) -> Path:
        return deploy(template, self.tmp, self.port, self.ca.cert, pair, shipped_name)

    def producer(self, pair: CertPair) -> zenoh.Session:
        """A producer session from producer.json5 with ``pair`` (raises LinkError if refused)."""
        path = self.client_file("producer.json5", pair, "radar1")
        session = open_session(ZenohConfig(config_file=path))
        self.stack.callback(session.close)
        return session


async def until(done: Callable[[], bool], action: Callable[[], object], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "condition not met in time"
        action()
        with suppress(TimeoutError):
            await asyncio.sleep(0.05)


@pytest.fixture
def deployment(tmp_path: Path) -> Iterator[Callable[[asyncio.AbstractEventLoop], Deployment]]:
    with ExitStack() as stack:
        yield lambda loop: Deployment(tmp_path, stack, loop)


@pytest.mark.asyncio
async def test_only_authorised_certificates_publishing_their_own_keys_reach_the_table(
    deployment: Callable[[asyncio.AbstractEventLoop], Deployment],
) -> None:
    d = deployment(asyncio.get_running_loop())
    table, sub = d.layer.table, d.layer.subscriber

    # Refused at the TLS handshake: no certificate, and radar1's name signed by another CA.
    no_cert = d.tmp / "no-cert.json5"
    lines = d.client_file("producer.json5", d.ca.issue("unused"), "radar1").read_text().splitlines()
    no_cert.write_text(
        "\n".join(
            line.replace("enable_mtls: true", "enable_mtls: false")
            for line in lines
            if "connect_certificate" not in line and "connect_private_key" not in line
        ),
        encoding="utf-8",
    )
    with pytest.raises(LinkError, match="Unable to connect"):
        open_session(ZenohConfig(config_file=no_cert))
    impostor = TestCA(d.tmp / "other-ca").issue("radar1")  # same names, different key
    with pytest.raises(LinkError, match="Unable to connect"):
        d.producer(impostor)

    # Valid certificates: radar1 (a source) and uav2 (another vehicle).
    radar = TrackPublisher(d.producer(d.ca.issue("radar1")), KEYS)
    uav2 = TrackPublisher(d.producer(d.ca.issue("uav2")), KEYS)
    d.stack.callback(radar.close)
    d.stack.callback(uav2.close)

    def send() -> None:
        radar.publish(track("radar1", "7"))  # allowed
        uav2.publish_raw(KEYS.vehicle_state("uav2"), encode_track(track("uav2", "uav2", 3.0)))
        # Each under keys its certificate is not allowed: another source, another vehicle.
        radar.publish(track("sim", "ghost", 1.0))
        radar.publish_raw(KEYS.vehicle_state("uav3"), encode_track(track("uav3", "uav3")))
        uav2.publish(track("radar1", "fake", 0.5))
        uav2.publish_raw(KEYS.vehicle_state("uav1"), encode_track(track("uav1", "uav1")))
        # Oversize for the router's low-pass filter (and Zenoh's reassembly limit).
        radar.publish_raw(KEYS.obstacle("radar1", "big"), b" " * 5000)
        radar.publish_raw(KEYS.obstacle("radar1", "huge"), b" " * 200_000)

    await until(lambda: {"radar1/7", "uav2/uav2"} <= set(table.track_ids()), send, 15.0)
    for _ in range(20):  # and keep at it for another second
        send()
        await asyncio.sleep(0.05)

    assert set(table.track_ids()) == {"radar1/7", "uav2/uav2"}
    assert d.seen == {KEYS.obstacle("radar1", "7"), KEYS.vehicle_state("uav2")}
    assert table.rejected_total() == 0, table.counters  # nothing denied even got to us
    assert set(table.source_last_recv_mono_s()) == {"radar1", "uav2"}
    assert d.layer.source.snapshot(time.monotonic()).fresh  # the required radar1 is heard
    assert sub.stats["received"] >= sub.stats["ingested"] == table.counters["accepted"] > 0
