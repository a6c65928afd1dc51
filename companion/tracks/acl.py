"""Zenoh access control and mutual TLS for the track key space (pure: plain dicts, no zenoh).

The deployment this builds (and ``configs/zenoh/*.json5`` ships, for two obstacle sources, two
vehicles and a monitor): ONE router listens, on TLS only, and requires a client certificate
signed by the deployment's CA (mutual TLS). Every daemon and producer connects to it as a
client and listens nowhere. The router's access-control list denies everything by default and
matches each connection by its certificate's subject common name:

* an obstacle source ``S`` may put on ``<prefix>/@v1/obstacles/S/**`` and nothing else (it is
  told which subscriptions exist: a declared Zenoh publisher sends only where one matches);
* a vehicle ``V`` may put on ``<prefix>/@v1/vehicles/V/**`` (its state and telemetry), may
  subscribe to every obstacle and every vehicle's state, and is sent those;
* a monitor (a ground station) may subscribe to everything under ``<prefix>/@v1`` and is sent
  it, and may put nothing.

Zenoh applies the list per connection on the router, for puts arriving (``ingress``) and
delivered (``egress``) alike; a certificate from another CA, or none, fails the TLS handshake
before any message. Zenoh's key expressions cannot name the certificate, so every source and
vehicle has its own rule.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.tracks.keys import KeySpace
from companion.tracks.schema import ID_PATTERN

__all__ = ["access_control", "client_config", "router_config"]

JsonObject = dict[str, Any]
_ID_RE = re.compile(ID_PATTERN)


def _names(names: Sequence[str], what: str) -> list[str]:
    for name in names:
        if not _ID_RE.fullmatch(name):
            raise ValueError(f"{what} {name!r} must match {ID_PATTERN} (it is a key chunk)")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate {what} in {list(names)}")
    return list(names)


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> JsonObject:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def access_control(
    keys: KeySpace,
    sources: Sequence[str],
    vehicles: Sequence[str],
    monitors: Sequence[str] = (),
) -> JsonObject:
    """The router's ``access_control`` section (Zenoh 1.x format).

    Args:
        keys: The track key space (its prefix).
        sources: Common names of the obstacle sources' certificates (= their source names).
        vehicles: Common names of the vehicles' certificates (= their vehicle ids).
        monitors: Common names of read-only monitors.
    """
    sources, vehicles = _names(sources, "source"), _names(vehicles, "vehicle")
    monitors = _names(monitors, "monitor")
    root = keys.root
    readable = [f"{root}/obstacles/**", f"{root}/vehicles/*/state"]
    # Publishers are told which subscriptions exist (Zenoh sends a declared publisher's puts
    # only where a subscriber matches): harmless, and without it nothing is ever sent.
    rules: list[JsonObject] = []
    if sources or vehicles:
        rules.append(_rule("learn-subscribers", "egress", ["declare_subscriber"], [f"{root}/**"]))
    subjects: list[JsonObject] = []
    policies: list[JsonObject] = []
    for s in sources:
        rules.append(_rule(f"put-obstacles-{s}", "ingress", ["put"], [f"{root}/obstacles/{s}/**"]))
        subjects.append({"id": f"source-{s}", "cert_common_names": [s]})
        policies.append(
            {"rules": [f"put-obstacles-{s}", "learn-subscribers"], "subjects": [f"source-{s}"]}
        )
    if vehicles:
        rules.append(_rule("subscribe-tracks", "ingress", ["declare_subscriber"], readable))
        rules.append(_rule("deliver-tracks", "egress", ["put"], readable))
    for v in vehicles:
        rules.append(_rule(f"put-vehicle-{v}", "ingress", ["put"], [f"{root}/vehicles/{v}/**"]))
        subjects.append({"id": f"vehicle-{v}", "cert_common_names": [v]})
        policies.append(
            {
                "rules": [
                    f"put-vehicle-{v}",
                    "learn-subscribers",
                    "subscribe-tracks",
                    "deliver-tracks",
                ],
                "subjects": [f"vehicle-{v}"],
            }
        )
    if monitors:
        everything = [f"{root}/**"]
        rules.append(_rule("subscribe-all", "ingress", ["declare_subscriber"], everything))
        rules.append(_rule("deliver-all", "egress", ["put"], everything))
        subjects.append({"id": "monitors", "cert_common_names": list(monitors)})
        policies.append({"rules": ["subscribe-all", "deliver-all"], "subjects": ["monitors"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    keys: KeySpace,
    *,
    listen: Sequence[str],
    ca: Path,
    cert: Path,
    key: Path,
    sources: Sequence[str],
    vehicles: Sequence[str],
    monitors: Sequence[str] = (),
    max_payload_bytes: int = 4096,
    max_message_bytes: int = 65_536,
) -> JsonObject:
    """A complete router config: TLS-only listener with mutual TLS, the ACL, size limits.

    Args:
        keys: The track key space.
        listen: The router's ``tls/HOST:PORT`` endpoints.
        ca: The deployment CA's certificate (PEM); clients must present a certificate it signed.
        cert: The router's certificate (PEM), with the listen address in its names.
        key: The router's private key (PEM).
        sources: See `access_control`.
        vehicles: See `access_control`.
        monitors: See `access_control`.
        max_payload_bytes: Track payloads larger than this are dropped on arrival.
        max_message_bytes: Zenoh's reassembly limit.
    """
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "access_control": access_control(keys, sources, vehicles, monitors),
        "low_pass_filter": [
            {
                "id": "track-payload-size",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": [f"{keys.root}/**"],
                "size_limit": max_payload_bytes,
            }
        ],
        "transport": _tls_transport(
            max_message_bytes,
            root_ca_certificate=str(ca),
            listen_certificate=str(cert),
            listen_private_key=str(key),
            enable_mtls=True,
            close_link_on_expiration=True,
        ),
    }


def client_config(
    *,
    connect: Sequence[str],
    ca: Path,
    cert: Path,
    key: Path,
    max_message_bytes: int = 65_536,
) -> JsonObject:
    """A client's config (a daemon or a producer): connect over TLS with its own certificate.

    Args:
        connect: The router's ``tls/HOST:PORT`` endpoints.
        ca: The deployment CA's certificate (PEM): the router's certificate must chain to it.
        cert: This client's certificate (PEM); its common name is its source or vehicle id.
        key: This client's private key (PEM).
        max_message_bytes: Zenoh's reassembly limit.
    """
    return {
        "mode": "client",
        "listen": {"endpoints": []},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _tls_transport(
            max_message_bytes,
            root_ca_certificate=str(ca),
            connect_certificate=str(cert),
            connect_private_key=str(key),
            # Zenoh sends the client certificate only with mTLS enabled on this side too.
            enable_mtls=True,
            verify_name_on_connect=True,
        ),
    }


def _tls_transport(max_message_bytes: int, **tls: str | bool) -> JsonObject:
    """TLS only, no shared memory (it would bypass the reassembly limit), the given TLS keys."""
    return {
        "shared_memory": {"enabled": False},
        "link": {
            "protocols": ["tls"],
            "rx": {"max_message_size": max_message_bytes},
            "tls": dict(tls),
        },
    }
