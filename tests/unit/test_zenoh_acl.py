"""The shipped Zenoh configs (configs/zenoh/) are what `companion.tracks.acl` builds.

Both are parsed by Zenoh itself and compared section by section, so the hand-commented JSON5
files and the builder the fleet demo uses for N vehicles cannot drift apart. Whether Zenoh
enforces them is the business of tests/integration/test_zenoh_tls.py.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import zenoh

from companion.tracks.acl import access_control, client_config, router_config
from companion.tracks.keys import KeySpace

SHIPPED = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
TLS = Path("/etc/blf-companion/tls")
KEYS = KeySpace("blf")
SECTIONS = ("mode", "listen", "connect", "scouting", "access_control", "low_pass_filter",
            "transport")  # fmt: skip


def parsed(config: zenoh.Config) -> dict[str, Any]:
    return {s: json.loads(config.get_json(s)) for s in SECTIONS}


def built(data: dict[str, Any]) -> dict[str, Any]:
    return parsed(zenoh.Config.from_json5(json.dumps(data)))


def test_the_shipped_router_is_the_builders_router() -> None:
    expected = router_config(
        KEYS, listen=["tls/127.0.0.1:7447"], ca=TLS / "ca.pem", cert=TLS / "router.pem",
        key=TLS / "router.key", sources=["radar1", "sim"], vehicles=["uav1", "uav2"],
        monitors=["gcs"],
    )  # fmt: skip
    assert parsed(zenoh.Config.from_file(SHIPPED / "router.json5")) == built(expected)


@pytest.mark.parametrize(("file", "name"), [("daemon.json5", "uav1"), ("producer.json5", "radar1")])
def test_the_shipped_clients_are_the_builders_clients(file: str, name: str) -> None:
    expected = client_config(
        connect=["tls/127.0.0.1:7447"], ca=TLS / "ca.pem", cert=TLS / f"{name}.pem",
        key=TLS / f"{name}.key",
    )  # fmt: skip
    assert parsed(zenoh.Config.from_file(SHIPPED / file)) == built(expected)


def test_each_certificate_may_publish_only_under_its_own_keys() -> None:
    acl = access_control(KEYS, ["radar1"], ["uav1"])
    rules = {r["id"]: r for r in acl["rules"]}
    puts = {
        p["subjects"][0]: sorted(k for rid in p["rules"] if rules[rid]["messages"] == ["put"]
                                 and rules[rid]["flows"] == ["ingress"]
                                 for k in rules[rid]["key_exprs"])
        for p in acl["policies"]
    }  # fmt: skip
    assert puts == {
        "source-radar1": ["blf/@v1/obstacles/radar1/**"],
        "vehicle-uav1": ["blf/@v1/vehicles/uav1/**"],
    }
    assert acl["default_permission"] == "deny"


@pytest.mark.parametrize("names", [["radar/1"], ["a", "a"], ["**"]])
def test_names_that_are_not_key_chunks_or_repeat_are_refused(names: list[str]) -> None:
    with pytest.raises(ValueError, match="source"):
        access_control(KEYS, names, [])
