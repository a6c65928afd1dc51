"""Geodetic <-> local NED in the tangent, PX4 and ArduPilot frames: references, inverses, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.geodesy import (
    ARDUPILOT_M_PER_DEG,
    PX4_EARTH_RADIUS_M,
    GeoOrigin,
    LocalFrame,
    ecef_from_geodetic,
    frame_of_autopilot,
    from_local_ned,
    to_local_ned,
    wgs84_to_ned,
)

FRAMES: list[LocalFrame] = ["px4", "ardupilot", "tangent"]
ZURICH = GeoOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL's default home


def test_mount_mansfield_matches_matlabs_geodetic2ned_example() -> None:
    # MathWorks' geodetic2ned documentation: aircraft at (44.532, -72.782, 1699 m), Mount
    # Mansfield at (44.544, -72.814, 1340 m) -> NED (1334.3, -2543.6, 359.65) m.
    origin = GeoOrigin(44.532, -72.782, 1699.0)
    ned = wgs84_to_ned(44.544, -72.814, 1340.0, origin)
    np.testing.assert_allclose(ned, (1334.3, -2543.6, 359.65), atol=0.06)


def test_the_origin_maps_to_zero_and_altitude_to_minus_down() -> None:
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    np.testing.assert_allclose(wgs84_to_ned(47.397742, 8.545594, 488.0, origin), 0.0, atol=1e-6)
    np.testing.assert_allclose(
        wgs84_to_ned(47.397742, 8.545594, 588.0, origin), (0.0, 0.0, -100.0), atol=1e-6
    )


def test_small_offsets_at_the_equator_match_the_ellipsoid_radii() -> None:
    # 1 deg of latitude at the equator is 110574.3 m (meridian radius a(1-e^2)), 1 deg of
    # longitude 111319.5 m (a): take 0.001 deg, where the tangent plane equals the arc to < 1 mm.
    origin = GeoOrigin(0.0, 0.0, 0.0)
    north, east, _ = wgs84_to_ned(0.001, 0.0, 0.0, origin)
    assert north == pytest.approx(110.5743, abs=1e-3)
    _, east, _ = wgs84_to_ned(0.0, 0.001, 0.0, origin)
    assert east == pytest.approx(111.3195, abs=1e-3)


def test_the_tangent_plane_drops_away_from_the_surface_with_distance() -> None:
    # 10 km north at the surface lies about d^2 / 2R = 7.8 m below the origin's tangent plane.
    origin = GeoOrigin(45.0, 7.0, 0.0)
    north, _, down = wgs84_to_ned(45.0 + 10_000 / 111_132.0, 7.0, 0.0, origin)
    assert north == pytest.approx(10_000, rel=2e-3)
    assert down == pytest.approx(10_000**2 / (2 * 6_367_000), rel=0.02)


def test_ned_distance_equals_ecef_distance() -> None:
    origin = GeoOrigin(-33.9, 151.2, 40.0)
    point = (-33.91, 151.23, 120.0)
    ned = np.array(wgs84_to_ned(*point, origin))
    ecef = np.subtract(ecef_from_geodetic(*point), ecef_from_geodetic(-33.9, 151.2, 40.0))
    assert float(np.linalg.norm(ned)) == pytest.approx(float(np.linalg.norm(ecef)), rel=1e-12)


def test_ecef_of_the_north_pole_is_the_semi_minor_axis() -> None:
    x, y, z = ecef_from_geodetic(90.0, 0.0, 0.0)
    assert abs(x) < 1e-6 and abs(y) < 1e-6
    assert z == pytest.approx(6_356_752.314245, abs=1e-3)


@pytest.mark.parametrize("bad", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, math.nan)])
def test_an_impossible_origin_is_refused(bad: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="origin"):
        GeoOrigin(*bad)


def test_px4_frame_is_distance_preserving_from_the_origin() -> None:
    # Azimuthal equidistant: |NE| is the great-circle distance on PX4's sphere.
    lat, lon = 47.41, 8.53
    north, east, _ = to_local_ned(lat, lon, 488.0, ZURICH, "px4")
    p1, p2 = math.radians(ZURICH.lat_deg), math.radians(lat)
    dl = math.radians(lon - ZURICH.lon_deg)
    hav = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    arc = 2 * PX4_EARTH_RADIUS_M * math.asin(math.sqrt(hav))
    assert math.hypot(north, east) == pytest.approx(arc, rel=1e-9)
    assert to_local_ned(ZURICH.lat_deg + 1e-4, ZURICH.lon_deg, 490.0, ZURICH, "px4") == (
        pytest.approx(math.radians(1e-4) * PX4_EARTH_RADIUS_M, rel=1e-9),
        pytest.approx(0.0, abs=1e-9),
        pytest.approx(-2.0),
    )


def test_ardupilot_frame_uses_its_scaling_factor_and_mean_latitude() -> None:
    north, east, down = to_local_ned(47.4, 8.6, 500.0, ZURICH, "ardupilot")
    assert north == pytest.approx((47.4 - ZURICH.lat_deg) * 111318.84502145034, rel=1e-12)
    mean = math.radians((47.4 + ZURICH.lat_deg) / 2)
    assert east == pytest.approx((8.6 - ZURICH.lon_deg) * ARDUPILOT_M_PER_DEG * math.cos(mean))
    assert down == pytest.approx(-12.0)


@pytest.mark.parametrize("frame", FRAMES)
def test_from_local_ned_inverts_to_local_ned(frame: LocalFrame) -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        origin = GeoOrigin(rng.uniform(-70, 70), rng.uniform(-180, 180), rng.uniform(-50, 3000))
        ned = rng.uniform(-10_000, 10_000, 3) * (1.0, 1.0, 0.05)
        lat, lon, alt = from_local_ned(*ned, origin, frame)
        np.testing.assert_allclose(to_local_ned(lat, lon, alt, origin, frame), ned, atol=1e-6)


@pytest.mark.parametrize("frame", FRAMES)
def test_the_antimeridian_is_crossed_the_short_way(frame: LocalFrame) -> None:
    origin = GeoOrigin(10.0, 179.9995, 0.0)
    _, east, _ = to_local_ned(10.0, -179.9995, 0.0, origin, frame)
    assert 100.0 < east < 120.0
    _, lon, _ = from_local_ned(0.0, east, 0.0, origin, frame)
    assert lon == pytest.approx(-179.9995, abs=1e-9)


def test_the_frames_disagree_by_a_tenth_of_a_percent_which_is_why_the_frame_matters() -> None:
    # 1 km north of the origin: PX4's sphere and ArduPilot's scaling differ by 6371/6378.1.
    lat = ZURICH.lat_deg + 0.009
    n_px4 = to_local_ned(lat, ZURICH.lon_deg, 488.0, ZURICH, "px4")[0]
    n_ap = to_local_ned(lat, ZURICH.lon_deg, 488.0, ZURICH, "ardupilot")[0]
    assert n_ap - n_px4 == pytest.approx(n_ap * (1 - PX4_EARTH_RADIUS_M / 6_378_100.0), rel=1e-6)
    assert 1.0 < n_ap - n_px4 < 1.2


def test_each_autopilot_has_its_frame() -> None:
    assert frame_of_autopilot("px4") == "px4"
    assert frame_of_autopilot("ardupilot") == "ardupilot"
    assert frame_of_autopilot("unknown") == "tangent"
