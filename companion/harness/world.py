"""The fleet demo's world and its Zenoh network (for ``companion demo --fleet N``).

* `WorldProcess`: ``python -m sitl_mock.world``, the one publisher of the scenario's obstacles
  for every vehicle, on the world clock (script time 0 at a UTC epoch, which every mock of the
  fleet shares with ``--scenario-clock world``), so moving obstacles are in one place for all.
* `fleet_network`: how the daemons and the world meet. A loopback peer mesh (daemon K listens
  on its own port and connects to daemons 1..K-1; the world connects to all); a router that
  every daemon and the world reach as clients; or that router with mutual TLS and the access
  control of ``configs/zenoh/`` (`companion.tracks.acl`), with a CA and certificates generated
  for the run (`sitl_mock.pki`, needs the ``cryptography`` package of the dev extra): uavK may
  publish only its own vehicle keys, ``sim`` (the world) only its obstacles.
"""

from __future__ import annotations

import json
import select
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.errors import CompanionError, LinkError
from companion.tracks.acl import client_config, router_config
from companion.tracks.keys import KeySpace

__all__ = ["FleetNetwork", "RouterProcess", "WorldProcess", "fleet_network"]

_LOOPBACK = "127.0.0.1"


@dataclass(frozen=True, slots=True)
class FleetNetwork:
    """Where every participant of a fleet's Zenoh network connects.

    Attributes:
        kind: ``peer-mesh``, ``router`` or ``router-mtls``.
        daemon_zenoh: The ``zenoh:`` mission section of each vehicle (uav1 first).
        world_args: The `sitl_mock.world` Zenoh flags.
        router_file: The router's config (JSON), None for a peer mesh.
    """

    kind: str
    daemon_zenoh: list[dict[str, Any]]
    world_args: list[str]
    router_file: Path | None


def fleet_network(
    work: Path,
    ports: Sequence[int],
    count: int,
    *,
    router: bool,
    tls: bool,
    keys: KeySpace,
    retry: Path,
) -> FleetNetwork:
    """Plan the network of ``count`` daemons and the world on loopback ``ports``.

    A peer mesh needs ``count`` ports, a router one. Files are written under ``work``.
    ``retry`` is a Zenoh JSON5 file for the world's plain-TCP session (fast connect retries:
    in a mesh it starts before the daemons listen; no listener).

    Raises:
        CompanionError: ``tls`` without the ``cryptography`` package.
    """
    if not router:
        endpoints = [f"tcp/{_LOOPBACK}:{p}" for p in ports[:count]]
        world = ["--zenoh-config", str(retry), "--zenoh-mode", "peer", "--zenoh-multicast", "off"]
        for ep in endpoints:
            world += ["--zenoh-connect", ep]
        mesh: list[dict[str, Any]] = [
            {
                "listen_endpoints": [endpoints[k]],
                "connect_endpoints": endpoints[:k],
                "multicast_scouting": False,
            }
            for k in range(count)
        ]
        return FleetNetwork("peer-mesh", mesh, world, None)
    if not tls:
        ep = f"tcp/{_LOOPBACK}:{ports[0]}"
        router_file = work / "router.json"
        router_file.write_text(
            json.dumps(
                {
                    "mode": "router",
                    "listen": {"endpoints": [ep]},
                    "scouting": {"multicast": {"enabled": False}},
                    "transport": {"shared_memory": {"enabled": False}},
                }
            ),
            encoding="utf-8",
        )
        section = {"mode": "client", "connect_endpoints": [ep], "multicast_scouting": False}
        world = ["--zenoh-config", str(retry), "--zenoh-mode", "client", "--zenoh-multicast",
                 "off", "--zenoh-connect", ep]  # fmt: skip
        return FleetNetwork("router", [dict(section) for _ in range(count)], world, router_file)
    try:
        from sitl_mock.pki import TestCA
    except ImportError as exc:
        raise CompanionError(
            "--zenoh-tls generates certificates with the 'cryptography' package "
            "(pip install 'blf-companion[dev]' or cryptography)"
        ) from exc
    ep = f"tls/{_LOOPBACK}:{ports[0]}"
    ca = TestCA(work / "tls")
    vehicles = [f"uav{k + 1}" for k in range(count)]
    pair = ca.issue("router")
    router_file = work / "router.json"
    router_conf = router_config(
        keys, listen=[ep], ca=ca.cert, cert=pair.cert, key=pair.key, sources=["sim"],
        vehicles=vehicles,
    )  # fmt: skip
    router_file.write_text(json.dumps(router_conf, indent=1), encoding="utf-8")

    def client(name: str) -> Path:
        issued = ca.issue(name)
        path = work / f"zenoh_{name}.json"
        conf = client_config(connect=[ep], ca=ca.cert, cert=issued.cert, key=issued.key)
        path.write_text(json.dumps(conf, indent=1), encoding="utf-8")
        return path

    sections: list[dict[str, Any]] = [{"config_file": str(client(v))} for v in vehicles]
    world = ["--zenoh-config", str(client("sim"))]
    return FleetNetwork("router-mtls", sections, world, router_file)


class _Helper:
    """A helper process that prints a ``{"ready": true, ...}`` line once it is up.

    Raises:
        CompanionError: (``error`` of it) it did not start within 20 s; the message has the
            end of its stderr.
    """

    def __init__(
        self, argv: Sequence[str], log_path: Path, what: str, error: type[CompanionError]
    ) -> None:
        self._stderr = log_path.open("w+")
        self.proc = subprocess.Popen(
            [sys.executable, *argv], stdout=subprocess.PIPE, stderr=self._stderr, text=True
        )
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], 20.0)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith('{"ready": true'):
            self.proc.kill()
            self.proc.wait()
            self._stderr.seek(0)
            reason = self._stderr.read()[-2000:].strip() or line
            self._stderr.close()
            raise error(f"{what} did not start: {reason!r}")

    def _stop(self) -> str:
        """SIGTERM (SIGKILL after 15 s); return what it printed since it was ready."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self._stderr.close()
        return out or ""


class RouterProcess(_Helper):
    """A Zenoh router session from a config file, in its own process (as zenohd would be).

    Its own process, not a session in the daemons' process: with mutual TLS the router
    encrypts and decrypts every message twice over, and those Rust threads would compete with
    the daemons' control loops for the same cores.

    Raises:
        LinkError: the router did not start (e.g. its port is taken).
    """

    def __init__(self, config_file: Path, log_path: Path, *, max_s: float) -> None:
        argv = ["-m", "companion.cli.fleet_router", "--router", str(config_file),
                "--max-s", f"{max_s:.0f}"]  # fmt: skip
        super().__init__(argv, log_path, "the fleet's zenoh router", LinkError)

    def stop(self) -> None:
        """Stop it."""
        self._stop()


class WorldProcess(_Helper):
    """`sitl_mock.world` as its own process: the fleet's one obstacle publisher.

    Args:
        scenario_path: The scenario whose obstacles it publishes.
        epoch_utc_ns: The world epoch (script time 0), shared with every mock.
        zenoh_args: Its Zenoh flags (`FleetNetwork.world_args`).
        log_path: Where its stderr goes.
        max_s: An upper bound on its life, so an orphan still ends by itself.
        prefix: The tracks' key prefix.
    """

    def __init__(
        self,
        scenario_path: Path,
        epoch_utc_ns: int,
        zenoh_args: Sequence[str],
        log_path: Path,
        *,
        max_s: float,
        prefix: str = "blf",
    ) -> None:
        argv = ["-m", "sitl_mock.world", "--scenario", str(scenario_path), "--epoch-utc-ns",
                str(epoch_utc_ns), "--prefix", prefix, "--duration", f"{max_s:.0f}",
                *zenoh_args]  # fmt: skip
        super().__init__(argv, log_path, "the world publisher", CompanionError)

    def stop(self) -> dict[str, Any] | None:
        """Stop it and return its publication counters (None if it printed none)."""
        for line in reversed(self._stop().splitlines()):
            try:
                stats: dict[str, Any] = json.loads(line)["tracks"]
            except (ValueError, KeyError, TypeError):
                continue
            return stats
        return None

