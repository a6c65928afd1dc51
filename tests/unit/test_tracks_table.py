"""The pure track table: prediction, expiry, clock checks, bounds, inflation and freshness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.geodesy import GeoOrigin, LocalFrame, to_local_ned, wgs84_to_ned
from companion.tracks.codec import encode_track
from companion.tracks.keys import KeySpace
from companion.tracks.schema import LocalNed, Reject, Track, Wgs84
from companion.tracks.table import TableParams, TrackTable, covariance_sigma_max_m

UTC0_NS = 1_765_652_400_000_000_000
T0_S = 1000.0  # receiver monotonic time of the first sample
KEYS = KeySpace("blf")


def track(
    track_id: str = "a",
    *,
    source: str = "radar1",
    pos: tuple[float, float, float] = (10.0, 0.0, -5.0),
    vel: tuple[float, float, float] | None = (1.0, 2.0, 0.0),
    radius_m: float = 1.0,
    dt_s: float = 0.0,
    cov: tuple[float, ...] | None = None,
    origin: str = "home",
) -> Track:
    return Track(
        track_id, source, UTC0_NS + round(dt_s * 1e9), LocalNed(origin, pos), radius_m, vel, cov
    )


def feed(table: TrackTable, t: Track, dt_s: float = 0.0) -> Reject | None:
    """Ingest ``t`` received ``dt_s`` after T0, with receiver UTC equal to its stamp."""
    return table.ingest(t, T0_S + dt_s, UTC0_NS + round(dt_s * 1e9))


def test_a_track_is_predicted_to_the_tick_with_its_velocity() -> None:
    table = TrackTable()
    assert feed(table, track(vel=(1.0, 2.0, -0.5))) is None
    obs = table.obstacles(T0_S + 0.25)
    assert obs.ids == ("radar1/a",)
    np.testing.assert_allclose(obs.pos_ned_m, [[10.25, 0.5, -5.125]])
    np.testing.assert_allclose(obs.vel_ned_m_s, [[1.0, 2.0, -0.5]])
    np.testing.assert_allclose(obs.radius_m, [1.0])


def test_a_tick_before_the_receive_time_does_not_predict_backwards() -> None:
    table = TrackTable()
    feed(table, track())
    np.testing.assert_allclose(table.obstacles(T0_S - 0.1).pos_ned_m, [[10.0, 0.0, -5.0]])


def test_a_track_expires_exactly_after_max_age_of_receiver_time() -> None:
    table = TrackTable(TableParams(max_age_s=1.0))
    feed(table, track())
    assert table.obstacles(T0_S + 1.0).count == 1
    assert table.obstacles(T0_S + 1.0 + 1e-6).count == 0
    assert table.counters["expired"] == 1


def test_expiry_uses_receive_time_not_the_producers_clock() -> None:
    # A producer 0.4 s behind (within tolerance) does not shorten the track's life.
    table = TrackTable(TableParams(max_age_s=1.0))
    assert table.ingest(track(), T0_S, UTC0_NS + 400_000_000) is None
    assert table.obstacles(T0_S + 0.99).count == 1


def test_a_stamp_from_the_future_beyond_the_tolerance_is_rejected() -> None:
    table = TrackTable(TableParams(future_tolerance_s=0.5))
    assert table.ingest(track(), T0_S, UTC0_NS - 400_000_000) is None
    assert table.ingest(track("b"), T0_S, UTC0_NS - 600_000_000) is Reject.FUTURE
    assert table.counters["rejected.future"] == 1
    assert table.track_ids() == ("radar1/a",)


def test_a_stamp_older_than_max_latency_is_stale() -> None:
    table = TrackTable(TableParams(max_latency_s=2.0))
    assert table.ingest(track(), T0_S, UTC0_NS + 2_500_000_000) is Reject.STALE
    assert table.counters["rejected.stale"] == 1
    assert len(table) == 0


def test_the_latest_stamp_wins_and_older_or_equal_ones_are_out_of_order() -> None:
    table = TrackTable()
    assert feed(table, track(pos=(1.0, 0.0, 0.0), dt_s=0.2), 0.2) is None
    assert feed(table, track(pos=(9.0, 0.0, 0.0), dt_s=0.1), 0.25) is Reject.OUT_OF_ORDER
    assert feed(table, track(pos=(9.0, 0.0, 0.0), dt_s=0.2), 0.25) is Reject.OUT_OF_ORDER
    assert table.counters["rejected.out_of_order"] == 2
    np.testing.assert_allclose(table.obstacles(T0_S + 0.2).pos_ned_m, [[1.0, 0.0, 0.0]])


def test_after_expiry_an_older_stamp_starts_a_new_track() -> None:
    # A restarted producer may come back with a clock set earlier.
    table = TrackTable(TableParams(max_age_s=1.0, max_latency_s=10.0))
    feed(table, track(dt_s=5.0), 5.0)
    assert (
        table.ingest(track(pos=(3.0, 0.0, 0.0), dt_s=1.0), T0_S + 6.5, UTC0_NS + 6_500_000_000)
        is None
    )
    np.testing.assert_allclose(table.obstacles(T0_S + 6.5).pos_ned_m, [[3.0, 0.0, 0.0]])


def test_velocity_is_estimated_from_successive_positions_when_absent() -> None:
    table = TrackTable(TableParams(min_velocity_dt_s=0.05))
    feed(table, track(vel=None, pos=(0.0, 0.0, -5.0)))
    assert table.counters["velocity_unknown"] == 1
    np.testing.assert_allclose(table.obstacles(T0_S).vel_ned_m_s, [[0.0, 0.0, 0.0]])
    feed(table, track(vel=None, pos=(0.2, -0.1, -5.0), dt_s=0.1), 0.1)
    obs = table.obstacles(T0_S + 0.1)
    np.testing.assert_allclose(obs.vel_ned_m_s, [[2.0, -1.0, 0.0]])
    assert table.counters["velocity_estimated"] == 1


def test_the_velocity_estimate_uses_the_producer_clock_not_receive_jitter() -> None:
    table = TrackTable()
    feed(table, track(vel=None, pos=(0.0, 0.0, 0.0)))
    # Measured 0.1 s apart, but the second arrived late (0.3 s after the first).
    table.ingest(track(vel=None, pos=(0.1, 0.0, 0.0), dt_s=0.1), T0_S + 0.3, UTC0_NS + 300_000_000)
    np.testing.assert_allclose(table.obstacles(T0_S + 0.3).vel_ned_m_s, [[1.0, 0.0, 0.0]])


def test_samples_closer_than_the_minimum_baseline_keep_the_last_estimate() -> None:
    table = TrackTable(TableParams(min_velocity_dt_s=0.05))
    feed(table, track(vel=None, pos=(0.0, 0.0, 0.0)))
    feed(table, track(vel=None, pos=(0.1, 0.0, 0.0), dt_s=0.1), 0.1)  # 1 m/s
    feed(table, track(vel=None, pos=(0.12, 0.0, 0.0), dt_s=0.12), 0.12)  # 0.02 s: too short
    np.testing.assert_allclose(table.obstacles(T0_S + 0.12).vel_ned_m_s, [[1.0, 0.0, 0.0]])
    feed(table, track(vel=None, pos=(0.2, 0.0, 0.0), dt_s=0.2), 0.2)  # 0.1 s after the reference
    np.testing.assert_allclose(table.obstacles(T0_S + 0.2).vel_ned_m_s, [[1.0, 0.0, 0.0]])


def test_a_position_jump_is_not_taken_for_a_velocity() -> None:
    table = TrackTable(TableParams(max_estimated_speed_m_s=50.0))
    feed(table, track(vel=None, pos=(0.0, 0.0, 0.0)))
    feed(table, track(vel=None, pos=(100.0, 0.0, 0.0), dt_s=0.1), 0.1)
    np.testing.assert_allclose(table.obstacles(T0_S + 0.1).vel_ned_m_s, [[0.0, 0.0, 0.0]])
    assert table.counters["velocity_jump"] == 1


def test_a_diagonal_covariance_inflates_the_radius_by_k_sigma_of_the_widest_axis() -> None:
    table = TrackTable(TableParams(covariance_sigmas=3.0))
    feed(table, track(radius_m=1.0, cov=(0.04, 0, 0, 0, 0.25, 0, 0, 0, 0.01)))
    np.testing.assert_allclose(table.obstacles(T0_S).radius_m, [1.0 + 3.0 * 0.5])


def test_a_full_covariance_inflates_by_its_largest_eigenvalue() -> None:
    # Rotate diag(4, 1, 0.25) by 30 deg about Down: the widest sigma is still 2 m.
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    cov = rot @ np.diag([4.0, 1.0, 0.25]) @ rot.T
    assert covariance_sigma_max_m(tuple(cov.ravel().tolist())) == pytest.approx(2.0)
    table = TrackTable(TableParams(covariance_sigmas=2.0))
    feed(table, track(radius_m=0.5, cov=tuple(cov.ravel().tolist())))
    np.testing.assert_allclose(table.obstacles(T0_S).radius_m, [0.5 + 2.0 * 2.0])


def test_zero_sigmas_disable_inflation() -> None:
    table = TrackTable(TableParams(covariance_sigmas=0.0))
    feed(table, track(radius_m=1.0, cov=(1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0)))
    np.testing.assert_allclose(table.obstacles(T0_S).radius_m, [1.0])


def test_a_full_table_keeps_the_tracks_nearest_to_the_vehicle() -> None:
    table = TrackTable(TableParams(max_tracks=3))
    table.set_vehicle_position((0.0, 0.0, 0.0))
    for i, north in enumerate([10.0, 20.0, 30.0]):
        assert feed(table, track(f"t{i}", pos=(north, 0.0, 0.0))) is None
    # Farther than all: rejected. Nearer than the farthest (t2 at 30 m): evicts it.
    assert feed(table, track("far", pos=(40.0, 0.0, 0.0))) is Reject.TABLE_FULL
    assert feed(table, track("near", pos=(5.0, 0.0, 0.0))) is None
    assert table.track_ids() == ("radar1/near", "radar1/t0", "radar1/t1")
    assert table.counters["evicted"] == 1
    assert table.counters["rejected.table_full"] == 1
    # Updates of a stored track never count against the bound.
    assert feed(table, track("t1", pos=(21.0, 0.0, 0.0), dt_s=0.1), 0.1) is None


def test_nearness_counts_the_radius_and_follows_the_vehicle() -> None:
    table = TrackTable(TableParams(max_tracks=2))
    feed(table, track("a", pos=(10.0, 0.0, 0.0), radius_m=1.0))
    feed(table, track("b", pos=(-10.0, 0.0, 0.0), radius_m=1.0))
    table.obstacles(T0_S, vehicle_pos_ned_m=(-9.0, 0.0, 0.0))  # now b is 0 m away, a 18 m
    assert feed(table, track("c", pos=(-20.0, 0.0, 0.0), radius_m=5.0)) is None  # 6 m away
    assert table.track_ids() == ("radar1/b", "radar1/c")


def test_expired_tracks_make_room_before_anything_is_evicted() -> None:
    table = TrackTable(TableParams(max_tracks=1, max_age_s=1.0))
    feed(table, track("old", pos=(1.0, 0.0, 0.0)))
    assert feed(table, track("new", pos=(50.0, 0.0, 0.0), dt_s=2.0), 2.0) is None
    assert table.counters.get("evicted", 0) == 0
    assert table.counters["expired"] == 1


def test_obstacles_come_nearest_first_as_float_arrays() -> None:
    table = TrackTable()
    feed(table, track("far", pos=(30.0, 0.0, 0.0)))
    feed(table, track("near", source="radar2", pos=(3.0, 0.0, 0.0)))
    obs = table.obstacles(T0_S, vehicle_pos_ned_m=np.zeros(3))
    assert obs.ids == ("radar2/near", "radar1/far")
    assert obs.pos_ned_m.shape == (2, 3) and obs.vel_ned_m_s.shape == (2, 3)
    assert obs.radius_m.shape == (2,) and obs.pos_ned_m.dtype == np.float64


def test_an_empty_table_yields_no_obstacles() -> None:
    obs = TrackTable().obstacles(T0_S)
    assert obs.count == 0 and obs.pos_ned_m.shape == (0, 3)


def test_per_source_freshness_tells_which_required_source_went_silent() -> None:
    table = TrackTable()
    assert table.source_age_s("radar1", T0_S) is None
    feed(table, track(source="radar1"))
    feed(table, track(source="radar2"), 0.5)
    assert table.source_age_s("radar1", T0_S + 0.8) == pytest.approx(0.8)
    assert table.source_last_recv_mono_s() == {"radar1": T0_S, "radar2": T0_S + 0.5}
    required = ["radar1", "radar2", "adsb"]
    assert table.silent_sources(required, T0_S + 0.8, timeout_s=1.0) == ("adsb",)
    assert table.silent_sources(required, T0_S + 1.2, timeout_s=1.0) == ("adsb", "radar1")


def test_a_source_whose_tracks_are_rejected_for_time_is_not_fresh() -> None:
    table = TrackTable()
    table.ingest(track(), T0_S, UTC0_NS - 5_000_000_000)  # from the future
    assert table.source_age_s("radar1", T0_S) is None


def test_local_tracks_must_name_our_origin() -> None:
    table = TrackTable(TableParams(local_origin="home"))
    assert feed(table, track(origin="field2")) is Reject.ORIGIN_MISMATCH
    assert table.counters["rejected.origin_mismatch"] == 1


def test_geodetic_tracks_wait_for_an_origin_then_convert_to_local_ned() -> None:
    table = TrackTable()
    geo = Track("ac1", "adsb", UTC0_NS, Wgs84(44.544, -72.814, 1340.0), 30.0, (0.0, 0.0, 0.0))
    assert table.ingest(geo, T0_S, UTC0_NS) is Reject.NO_GEO_ORIGIN
    origin = GeoOrigin(44.532, -72.782, 1699.0)
    table.set_geo_origin(origin)
    assert table.ingest(geo, T0_S, UTC0_NS) is None
    np.testing.assert_allclose(
        table.obstacles(T0_S).pos_ned_m, [wgs84_to_ned(44.544, -72.814, 1340.0, origin)]
    )


@pytest.mark.parametrize("frame", ["px4", "ardupilot"])
def test_geodetic_tracks_use_the_autopilots_frame_once_set(frame: LocalFrame) -> None:
    table = TrackTable()
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    table.set_geo_origin(origin, frame)
    geo = Track("ac1", "adsb", UTC0_NS, Wgs84(47.4, 8.55, 520.0), 30.0, (0.0, 0.0, 0.0))
    assert table.ingest(geo, T0_S, UTC0_NS) is None
    got = table.obstacles(T0_S).pos_ned_m[0]
    np.testing.assert_allclose(got, to_local_ned(47.4, 8.55, 520.0, origin, frame))
    # ~400 m from the origin the frames differ by decimetres: the choice is not cosmetic.
    assert float(np.linalg.norm(got - np.array(wgs84_to_ned(47.4, 8.55, 520.0, origin)))) > 0.1


def test_raw_payloads_are_decoded_checked_against_their_key_and_counted() -> None:
    table = TrackTable()
    good = encode_track(track("7"))
    key = KEYS.obstacle("radar1", "7")
    assert table.ingest_payload(KEYS, key, good, T0_S, UTC0_NS) is None
    verdicts = [
        table.ingest_payload(KEYS, KEYS.obstacle("radar1", "8"), good, T0_S, UTC0_NS),
        table.ingest_payload(KEYS, "blf/@v1/obstacles/radar1", good, T0_S, UTC0_NS),
        table.ingest_payload(KEYS, KEYS.vehicle_telemetry("u"), good, T0_S, UTC0_NS),
        table.ingest_payload(KEYS, key, b"{not json", T0_S, UTC0_NS),
    ]
    assert [v[0] if v else None for v in verdicts] == [
        Reject.KEY_MISMATCH,
        Reject.BAD_KEY,
        Reject.BAD_KEY,
        Reject.NOT_JSON,
    ]
    assert table.counters["accepted"] == 1
    assert table.counters["rejected.bad_key"] == 2
    assert table.rejected_total() == 4


def test_a_vehicle_state_key_carries_the_vehicle_as_id_and_source() -> None:
    table = TrackTable()
    state = encode_track(track("uav2", source="uav2"))
    assert table.ingest_payload(KEYS, KEYS.vehicle_state("uav2"), state, T0_S, UTC0_NS) is None
    assert table.track_ids() == ("uav2/uav2",)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_age_s": 0.0},
        {"max_tracks": 0},
        {"future_tolerance_s": -1.0},
        {"covariance_sigmas": math.nan},
    ],
)
def test_impossible_parameters_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="TableParams"):
        TableParams(**kwargs)  # type: ignore[arg-type]


def test_the_track_source_is_stale_while_a_required_source_is_silent() -> None:
    from companion.daemon.obstacles import ObstacleSource
    from companion.tracks.source import TrackSource

    table = TrackTable()
    source: ObstacleSource = TrackSource(
        table,
        required_sources=["radar1"],
        source_timeout_s=0.5,
        vehicle_position=lambda: (0.0, 0.0, 0.0),
    )
    assert not source.snapshot(T0_S).fresh  # never heard of radar1
    feed(table, track(vel=(1.0, 0.0, 0.0)))
    snap = source.snapshot(T0_S + 0.5)
    assert snap.fresh and snap.obstacles.ids == ("radar1/a",)
    np.testing.assert_allclose(snap.obstacles.pos_ned_m, [[10.5, 0.0, -5.0]])
    late = source.snapshot(T0_S + 0.6)
    assert not late.fresh and late.obstacles.count == 1  # still predicted, but flagged stale
    assert isinstance(source, TrackSource) and source.silent == ("radar1",)


def test_without_required_sources_the_track_source_is_always_fresh() -> None:
    from companion.tracks.source import TrackSource

    assert TrackSource(TrackTable()).snapshot(T0_S).fresh


def test_a_replayed_sample_does_not_keep_its_source_fresh() -> None:
    table = TrackTable(TableParams(max_latency_s=5.0))
    feed(table, track())
    # The same measurement again, received later: out of order, and no sign of life.
    assert table.ingest(track(), T0_S + 0.9, UTC0_NS + 900_000_000) is Reject.OUT_OF_ORDER
    assert table.source_age_s("radar1", T0_S + 0.9) == pytest.approx(0.9)


def test_the_track_source_adds_the_vehicle_radius_like_scripted_obstacles() -> None:
    from companion.tracks.source import TrackSource

    table = TrackTable(TableParams(covariance_sigmas=2.0))
    feed(table, track(radius_m=1.0, cov=(0.25, 0, 0, 0, 0.25, 0, 0, 0, 0.25)))
    snap = TrackSource(table, vehicle_radius_m=0.4).snapshot(T0_S)
    np.testing.assert_allclose(snap.obstacles.radius_m, [1.0 + 2.0 * 0.5 + 0.4])
    np.testing.assert_allclose(table.obstacles(T0_S).radius_m, [2.0])  # the table is unchanged
