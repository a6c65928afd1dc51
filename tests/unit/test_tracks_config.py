"""The ``zenoh:`` and ``tracks:`` config sections: defaults, field-path errors, Zenoh overrides."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import validate
from companion.config.tracks import TracksConfig, ZenohConfig
from companion.errors import ConfigError
from companion.geodesy import GeoOrigin
from companion.tracks.table import TableParams

# Always in the Zenoh config we build: a 64 KiB reassembly limit, no shared memory.
LIMITS = {"transport/link/rx/max_message_size": 65_536, "transport/shared_memory/enabled": False}


def test_defaults_are_a_peer_needing_no_router_and_the_documented_table() -> None:
    zen = ZenohConfig()
    assert zen.mode == "peer" and zen.multicast_scouting
    # No listener unless asked: Zenoh's own peer default would listen on every interface.
    assert zen.overrides() == {
        "mode": "peer",
        "listen/endpoints": [],
        "scouting/multicast/enabled": True,
        **LIMITS,
    }
    tracks = TracksConfig()
    assert tracks.table_params() == TableParams()
    assert tracks.key_space().obstacles_wildcard() == "blf/@v1/obstacles/**"
    assert tracks.geo_origin_value() is None


def test_every_value_reaches_the_table_params_and_geo_origin() -> None:
    cfg = validate(
        TracksConfig,
        {
            "max_age_s": 0.5,
            "max_tracks": 8,
            "covariance_sigmas": 2,
            "local_origin": "field2",
            "geo_origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 488},
            "required_sources": ["radar1"],
            "publish": {"vehicle_id": "uav7", "state_rate_hz": 5},
        },
        "t.yaml",
    )
    params = cfg.table_params()
    assert (params.max_age_s, params.max_tracks, params.covariance_sigmas) == (0.5, 8, 2.0)
    assert params.local_origin == "field2"
    assert cfg.geo_origin_value() == GeoOrigin(47.4, 8.5, 488.0)
    assert cfg.publish.vehicle_id == "uav7"


@pytest.mark.parametrize(
    ("model", "data", "path"),
    [
        (TracksConfig, {"max_age_s": 0}, "max_age_s"),
        (TracksConfig, {"key_prefix": "blf/**"}, "key_prefix"),
        (TracksConfig, {"required_sources": ["radar/1"]}, "required_sources[0]"),
        (TracksConfig, {"publish": {"state_rate_hz": -1}}, "publish.state_rate_hz"),
        (
            TracksConfig,
            {"geo_origin": {"lat_deg": 95, "lon_deg": 0, "alt_m": 0}},
            "geo_origin.lat_deg",
        ),
        (TracksConfig, {"max_age": 1.0}, "max_age"),
        (TracksConfig, {"covariance_sigmas": float("nan")}, "covariance_sigmas"),
        (ZenohConfig, {"mode": "router2"}, "mode"),
        (ZenohConfig, {"listen_endpoints": ["127.0.0.1:7447"]}, "listen_endpoints[0]"),
        (ZenohConfig, {"config_file": "/nonexistent/zenoh.json5"}, "config_file"),
    ],
)
def test_a_bad_value_names_its_field_path(
    model: type[TracksConfig | ZenohConfig], data: dict[str, object], path: str
) -> None:
    with pytest.raises(ConfigError) as info:
        validate(model, data, "t.yaml")
    assert path in [field for field, _ in info.value.problems]


def test_with_a_zenoh_file_only_explicit_fields_override_it(tmp_path: Path) -> None:
    file = tmp_path / "zenoh.json5"
    file.write_text("{ mode: 'client' }", encoding="utf-8")
    cfg = validate(ZenohConfig, {"config_file": str(file)}, "t.yaml")
    assert cfg.overrides() == LIMITS  # the resource limits apply whatever the file says
    cfg = validate(
        ZenohConfig,
        {
            "config_file": str(file),
            "connect_endpoints": ["tcp/127.0.0.1:7447"],
            "multicast_scouting": False,
        },
        "t.yaml",
    )
    assert cfg.overrides() == {
        "connect/endpoints": ["tcp/127.0.0.1:7447"],
        "scouting/multicast/enabled": False,
        **LIMITS,
    }


def test_without_a_file_connect_is_set_only_when_given_and_listen_always() -> None:
    cfg = ZenohConfig(
        mode="client", connect_endpoints=("tcp/127.0.0.1:7447",), multicast_scouting=False
    )
    assert cfg.overrides() == {
        "mode": "client",
        "listen/endpoints": [],  # explicit: no listener (not Zenoh's every-interface default)
        "connect/endpoints": ["tcp/127.0.0.1:7447"],
        "scouting/multicast/enabled": False,
        **LIMITS,
    }


def test_the_admission_settings_reach_the_table() -> None:
    cfg = validate(
        TracksConfig,
        {
            "allowed_sources": ["radar1", "sim"],
            "allowed_vehicles": ["uav2"],
            "required_sources": ["sim"],
            "max_tracks_per_source": 8,
            "max_radius_m": 30,
            "max_speed_m_s": 60,
            "max_sources": 16,
            "source_forget_s": 5,
        },
        "t.yaml",
    )
    p = cfg.table_params()
    assert p.allowed_sources == {"radar1", "sim"} and p.allowed_vehicles == {"uav2"}
    assert p.required_sources == {"sim"}
    assert (p.max_tracks_per_source, p.max_radius_m, p.max_speed_m_s) == (8, 30.0, 60.0)
    assert (p.max_sources, p.source_forget_s) == (16, 5.0)


def test_a_required_source_outside_the_allowed_ones_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="not in allowed_sources"):
        validate(
            TracksConfig, {"allowed_sources": ["radar1"], "required_sources": ["sim"]}, "t.yaml"
        )
