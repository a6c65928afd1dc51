"""The MAVSDK backend's pure edge: flight modes, URLs, the heading frame, the config switch."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import validate
from companion.config.mission import MissionConfig
from companion.errors import ConfigError
from companion.mavlink.px4 import PX4
from companion.mavlink.url import parse_url
from companion.mavsdk_backend.convert import mavsdk_url, ned_to_heading_frame, px4_custom_mode

mavsdk_telemetry = pytest.importorskip("mavsdk.plugins.telemetry")
FlightMode = mavsdk_telemetry.FlightMode


def test_mavsdk_flight_modes_map_to_the_px4_modes_the_flavour_knows() -> None:
    assert PX4.is_guided(px4_custom_mode(FlightMode.OFFBOARD))
    assert PX4.is_action_mode(px4_custom_mode(FlightMode.HOLD), "hold")
    assert PX4.is_action_mode(px4_custom_mode(FlightMode.LAND), "land")
    assert PX4.is_action_mode(px4_custom_mode(FlightMode.RETURN_TO_LAUNCH), "rtl")
    assert PX4.mode_name(px4_custom_mode(FlightMode.POSCTL)) == "POSCTL"
    assert PX4.mode_name(px4_custom_mode(FlightMode.HOLD)) == "AUTO.LOITER"


@pytest.mark.parametrize("mode", [m for m in FlightMode if m != FlightMode.OFFBOARD])
def test_no_other_mavsdk_mode_is_taken_for_offboard(mode: object) -> None:
    assert not PX4.is_guided(px4_custom_mode(int(mode)))  # type: ignore[call-overload]


@pytest.mark.parametrize(
    ("ours", "theirs"),
    [
        ("udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
        ("udpout:127.0.0.1:14580", "udpout://127.0.0.1:14580"),
        ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
        ("serial:/dev/ttyACM0:921600", "serial:///dev/ttyACM0:921600"),
        ("udpin:[::1]:14540", "udpin://[::1]:14540"),
    ],
)
def test_our_urls_become_mavsdk_urls(ours: str, theirs: str) -> None:
    assert mavsdk_url(parse_url(ours)) == theirs


angles = st.floats(-10.0, 10.0)
speeds = st.floats(-20.0, 20.0)


@given(speeds, speeds, speeds, angles)
def test_the_heading_frame_is_what_px4_rotates_back_by_its_heading(
    n: float, e: float, d: float, yaw: float
) -> None:
    fwd, right, down = ned_to_heading_frame((n, e, d), yaw)
    # PX4 (and the mock): MAV_FRAME_BODY_NED velocity -> NED by the current heading.
    c, s = math.cos(yaw), math.sin(yaw)
    assert c * fwd - s * right == pytest.approx(n, abs=1e-9)
    assert s * fwd + c * right == pytest.approx(e, abs=1e-9)
    assert down == d


def test_backend_defaults_to_pymavlink_and_a_typo_names_the_field() -> None:
    assert validate(MissionConfig, {}, "m.yaml").connection.backend == "pymavlink"
    with pytest.raises(ConfigError, match=r"connection\.backend: Input should be 'pymavlink'"):
        validate(MissionConfig, {"connection": {"backend": "mavsdk_server"}}, "m.yaml")


def test_mavsdk_backend_refuses_signing_and_ardupilot_with_the_reason() -> None:
    signed = {"connection": {"backend": "mavsdk", "signing": {"key_file": "k.key"}}}
    with pytest.raises(ConfigError, match="MAVSDK has no MAVLink signing API"):
        validate(MissionConfig, signed, "m.yaml")
    ardupilot = {"connection": {"backend": "mavsdk"}, "autopilot": "ardupilot"}
    with pytest.raises(ConfigError, match=r"connection\.backend mavsdk flies PX4 only"):
        validate(MissionConfig, ardupilot, "m.yaml")
