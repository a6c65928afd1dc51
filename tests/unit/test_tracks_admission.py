"""Who may take a place in the track table, and a receiver clock that steps (issues 10 and 11).

Allowed sources and vehicles, per-source quotas, required sources that others cannot evict,
plausibility limits with their own reasons, a bounded table of last-heard sources, and the
future/stale checks surviving a step of the receiver's UTC clock (injected clock readings).
"""

from __future__ import annotations

import pytest

from companion.tracks.codec import encode_track
from companion.tracks.keys import KeyKind, KeySpace
from companion.tracks.schema import LocalNed, Reject, Track
from companion.tracks.table import TableParams, TrackTable
from companion.tracks.utcref import UtcReference

UTC0_NS = 1_765_652_400_000_000_000
T0_S = 1000.0
KEYS = KeySpace("blf")


def track(
    track_id: str = "a",
    source: str = "radar1",
    north_m: float = 10.0,
    *,
    dt_s: float = 0.0,
    radius_m: float = 1.0,
    vel: tuple[float, float, float] | None = (0.0, 0.0, 0.0),
    cov: tuple[float, ...] | None = None,
) -> Track:
    stamp = UTC0_NS + round(dt_s * 1e9)
    return Track(
        track_id, source, stamp, LocalNed("home", (north_m, 0.0, -5.0)), radius_m, vel, cov
    )


def feed(
    table: TrackTable, t: Track, dt_s: float = 0.0, kind: KeyKind = KeyKind.OBSTACLE
) -> Reject | None:
    return table.ingest(t, T0_S + dt_s, UTC0_NS + round(dt_s * 1e9), kind)


# ------------------------------------------------------------------ allowed sources, vehicles


def test_only_allowed_sources_are_accepted_and_the_rest_is_refused_before_decoding() -> None:
    table = TrackTable(TableParams(allowed_sources=frozenset({"radar1"})))
    assert feed(table, track(source="radar1")) is None
    assert feed(table, track(source="sim")) is Reject.SOURCE_NOT_ALLOWED
    # On the wire the key alone refuses it: even a payload that is not JSON.
    verdict = table.ingest_payload(KEYS, KEYS.obstacle("sim", "x"), b"{oops", T0_S, UTC0_NS)
    assert verdict == (Reject.SOURCE_NOT_ALLOWED, "sim")
    assert table.counters["rejected.source_not_allowed"] == 2
    assert "rejected.not_json" not in table.counters
    assert table.track_ids() == ("radar1/a",)
    assert set(table.source_last_recv_mono_s()) == {"radar1"}


def test_only_allowed_vehicles_state_tracks_are_accepted() -> None:
    table = TrackTable(TableParams(allowed_vehicles=frozenset({"uav2"})))
    for vid in ("uav2", "uav9"):
        payload = encode_track(track(vid, vid))
        table.ingest_payload(KEYS, KEYS.vehicle_state(vid), payload, T0_S, UTC0_NS)
    assert table.track_ids() == ("uav2/uav2",)
    assert table.counters["rejected.vehicle_not_allowed"] == 1
    # The vehicle list does not restrict obstacle sources, nor the other way round.
    assert feed(table, track(source="uav9")) is None


def test_empty_allow_lists_accept_any_source_and_vehicle() -> None:
    table = TrackTable()
    assert feed(table, track(source="anyone")) is None
    assert feed(table, track("v", "v"), kind=KeyKind.VEHICLE_STATE) is None
    assert table.rejected_total() == 0


# ----------------------------------------------------------------------------- quotas


def test_a_source_beyond_its_quota_displaces_only_its_own_farthest_track() -> None:
    table = TrackTable(TableParams(max_tracks=10, max_tracks_per_source=2))
    table.set_vehicle_position((0.0, 0.0, -5.0))
    assert feed(table, track("other", "radar2", 50.0)) is None
    assert feed(table, track("a", "flood", 10.0)) is None
    assert feed(table, track("b", "flood", 20.0)) is None
    assert feed(table, track("c", "flood", 30.0)) is Reject.SOURCE_QUOTA  # farther than both
    assert feed(table, track("d", "flood", 5.0)) is None  # nearer: replaces flood/b
    assert table.track_ids() == ("flood/a", "flood/d", "radar2/other")
    assert table.counters["rejected.source_quota"] == 1 and table.counters["evicted"] == 1


def test_updates_of_a_stored_track_never_count_against_the_quota() -> None:
    table = TrackTable(TableParams(max_tracks=10, max_tracks_per_source=1))
    assert feed(table, track("a")) is None
    assert feed(table, track("a", north_m=11.0, dt_s=0.1), 0.1) is None
    assert table.counters["accepted"] == 2


# ------------------------------------------------------------ required sources keep places


def full_of_near_fakes(required: frozenset[str]) -> TrackTable:
    table = TrackTable(
        TableParams(max_tracks=4, max_tracks_per_source=4, required_sources=required)
    )
    table.set_vehicle_position((0.0, 0.0, -5.0))
    assert feed(table, track("real", "sim", 30.0)) is None
    for i in range(3):
        assert feed(table, track(f"f{i}", "evil", 1.0 + i)) is None
    return table


def test_nearer_tracks_of_other_sources_never_evict_a_required_sources_track() -> None:
    table = full_of_near_fakes(frozenset({"sim"}))
    assert feed(table, track("f9", "evil", 0.5)) is None  # evicts its own farthest
    assert feed(table, track("x", "evil2", 0.1)) is None  # evicts an evil one
    assert "sim/real" in table.track_ids() and len(table) == 4
    # A table holding only required tracks has no place for anyone else, however near.
    only_required = TrackTable(
        TableParams(max_tracks=2, max_tracks_per_source=2, required_sources=frozenset({"sim"}))
    )
    feed(only_required, track("a", "sim", 30.0))
    feed(only_required, track("b", "sim", 40.0))
    assert feed(only_required, track("x", "evil", 0.1)) is Reject.TABLE_FULL
    assert only_required.track_ids() == ("sim/a", "sim/b")


def test_without_the_required_mark_the_same_fakes_do_evict_it() -> None:
    # The control experiment: the protection above is the required mark's doing.
    table = full_of_near_fakes(frozenset())
    assert feed(table, track("f9", "evil", 0.5)) is None
    assert "sim/real" not in table.track_ids()


def test_a_new_track_of_a_required_source_takes_a_place_however_near_the_fakes_are() -> None:
    table = full_of_near_fakes(frozenset({"sim"}))  # full of tracks nearer than 4 m
    assert feed(table, track("late", "sim", 80.0)) is None  # farther than all, still admitted
    assert {"sim/real", "sim/late"} <= set(table.track_ids()) and len(table) == 4


# ------------------------------------------------------------------------ plausibility


def test_a_radius_beyond_the_plausible_limit_has_its_own_reason() -> None:
    table = TrackTable(TableParams(max_radius_m=50.0))
    assert feed(table, track(radius_m=50.0)) is None
    assert feed(table, track("b", radius_m=1000.0)) is Reject.IMPLAUSIBLE_RADIUS
    assert table.counters["rejected.implausible_radius"] == 1


def test_a_huge_covariance_counts_as_a_huge_radius() -> None:
    table = TrackTable(TableParams(max_radius_m=50.0, covariance_sigmas=3.0))
    big = (400.0, 0.0, 0.0, 0.0, 400.0, 0.0, 0.0, 0.0, 400.0)  # sigma 20 m -> radius 61 m
    assert feed(table, track(radius_m=1.0, cov=big)) is Reject.IMPLAUSIBLE_RADIUS


def test_a_speed_beyond_the_plausible_limit_has_its_own_reason() -> None:
    table = TrackTable(TableParams(max_speed_m_s=30.0))
    assert feed(table, track(vel=(30.0, 0.0, 0.0))) is None
    assert feed(table, track("b", vel=(0.0, 40.0, 0.0))) is Reject.IMPLAUSIBLE_SPEED
    assert table.counters["rejected.implausible_speed"] == 1


@pytest.mark.parametrize(
    "params", [{"max_radius_m": 0.0}, {"max_speed_m_s": 500.0}, {"max_sources": 0}]
)
def test_bad_admission_parameters_are_refused(params: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="TableParams"):
        TableParams(**params)  # type: ignore[arg-type]


# ----------------------------------------------------------------- the source table


def test_the_source_table_is_bounded_and_forgets_the_least_recently_heard_first() -> None:
    table = TrackTable(TableParams(max_sources=3, required_sources=frozenset({"sim"})))
    feed(table, track(source="sim"))
    for i in range(10):
        feed(table, track(source=f"s{i}"), 0.01 * i)
    assert set(table.source_last_recv_mono_s()) == {"sim", "s7", "s8", "s9"}
    assert table.counters["sources_forgotten"] == 7
    assert table.source_age_s("sim", T0_S) == 0.0  # a required source is never crowded out


def test_a_silent_source_is_forgotten_after_the_horizon_but_a_required_one_stays() -> None:
    table = TrackTable(TableParams(source_forget_s=60.0, required_sources=frozenset({"sim"})))
    feed(table, track(source="sim"))
    feed(table, track(source="radar1"))
    table.obstacles(T0_S + 59.0)
    assert set(table.source_last_recv_mono_s()) == {"sim", "radar1"}
    table.obstacles(T0_S + 61.0)
    assert set(table.source_last_recv_mono_s()) == {"sim"}
    assert table.silent_sources(["sim", "radar1"], T0_S + 61.0, 1.0) == ("radar1", "sim")


# ------------------------------------------------------------- a step of our UTC clock


def stream(table: TrackTable, start_s: float, n: int, utc_step_s: float) -> list[Reject | None]:
    """Tracks every 0.1 s on a producer whose clock is right; our UTC reads ``utc_step_s`` off."""
    out = []
    for k in range(n):
        t_s = start_s + 0.1 * k
        stamp = UTC0_NS + round(t_s * 1e9)
        t = Track("a", "radar1", stamp, LocalNed("home", (10.0, 0.0, -5.0)), 1.0, (0.0, 0.0, 0.0))
        out.append(table.ingest(t, T0_S + t_s, UTC0_NS + round((t_s + utc_step_s) * 1e9)))
    return out


@pytest.mark.parametrize("step_s", [3600.0, -3600.0, 5.0, -2.5])
def test_a_step_of_our_utc_clock_that_stays_wrong_does_not_reject_tracks_for_good(
    step_s: float,
) -> None:
    table = TrackTable()
    assert stream(table, 0.0, 10, 0.0) == [None] * 10
    assert stream(table, 1.0, 50, step_s) == [None] * 50  # judged on the old time base
    counters = table.counters
    assert counters["utc_steps"] == 1 and counters["utc_steps_ignored"] == 1
    assert table.rejected_total() == 0
    # Freshness never used UTC: the source is fresh, the track alive.
    assert table.silent_sources(["radar1"], T0_S + 6.0, 1.0) == ()
    # A stale producer is still stale against the kept time base.
    old = Track("b", "radar1", UTC0_NS, LocalNed("home", (1.0, 0.0, 0.0)), 1.0)
    assert table.ingest(old, T0_S + 10.0, UTC0_NS + round((10.0 + step_s) * 1e9)) is Reject.STALE


def test_a_step_that_corrects_our_clock_is_followed() -> None:
    # We started an hour ahead (a board without a real-time clock): everything is stale...
    table = TrackTable()
    assert set(stream(table, 0.0, 10, 3600.0)) == {Reject.STALE}
    # ... until NTP steps our clock right: from then on every track is timely again.
    assert stream(table, 1.0, 20, 0.0) == [None] * 20
    assert table.counters["utc_steps_followed"] == 1
    assert stream(table, 3.0, 5, 0.0) == [None] * 5


def test_a_replay_is_still_rejected_right_after_a_step() -> None:
    table = TrackTable()
    stream(table, 0.0, 10, 0.0)
    stream(table, 1.0, 1, 3600.0)  # the step, unsettled yet
    replay = Track("r", "radar1", UTC0_NS - 30 * 10**9, LocalNed("home", (1.0, 0.0, 0.0)), 1.0)
    assert table.ingest(replay, T0_S + 1.05, UTC0_NS + round(3601.05e9)) is Reject.STALE


def test_the_reference_follows_slewing_and_counts_nothing_below_the_step_threshold() -> None:
    ref = UtcReference(step_s=0.5)
    for k in range(100):
        t_s = float(k)
        utc = UTC0_NS + round((t_s + 0.004 * k) * 1e9)  # 4 ms/s drift, 0.4 s in total
        assert ref.references(t_s, utc) == (utc, None)
    assert ref.steps == 0
