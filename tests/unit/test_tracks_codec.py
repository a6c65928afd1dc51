"""The v1 track codec: round trips, and every way a payload can be bad is named and counted."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from companion.tracks.codec import DecodeError, EncodeError, decode_track, encode_track
from companion.tracks.keys import KeyKind, KeySpace
from companion.tracks.schema import MAX_PAYLOAD_BYTES, LocalNed, Reject, Track, Wgs84

STAMP = 1_765_652_400_123_456_789

FULL = Track(
    id="intruder-7",
    source="radar1",
    stamp_utc_ns=STAMP,
    position=LocalNed("home", (12.0, -3.5, -20.0)),
    radius_m=1.5,
    vel_ned_m_s=(1.0, 0.0, -0.25),
    pos_cov_ned_m2=(0.04, 0.01, 0.0, 0.01, 0.04, 0.0, 0.0, 0.0, 0.09),
    object_class="uav",
)
GEO = Track(
    id="a1b2c3",
    source="adsb",
    stamp_utc_ns=STAMP,
    position=Wgs84(47.397742, 8.545594, 488.0),
    radius_m=30.0,
    vel_ned_m_s=(50.0, -3.0, 1.0),
    object_class="aircraft",
)
MINIMAL = Track("b", "sim", STAMP, LocalNed("home", (0.0, 0.0, -5.0)), 0.5)


def valid_obj() -> dict[str, Any]:
    return json.loads(encode_track(FULL))


def payload(obj: object) -> bytes:
    return json.dumps(obj).encode()


@pytest.mark.parametrize("track", [FULL, GEO, MINIMAL], ids=["full", "wgs84", "minimal"])
def test_a_track_survives_a_json_round_trip(track: Track) -> None:
    assert decode_track(encode_track(track)) == track


def test_a_diagonal_covariance_is_sent_as_three_variances_and_read_back_as_a_matrix() -> None:
    diag = Track(
        "d",
        "s",
        STAMP,
        LocalNed("home", (1.0, 2.0, 3.0)),
        1.0,
        pos_cov_ned_m2=(1.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 9.0),
    )
    obj = json.loads(encode_track(diag))
    assert obj["pos_cov_ned_m2"] == [1.0, 4.0, 9.0]
    assert decode_track(encode_track(diag)) == diag


def test_the_example_payload_of_the_docs_decodes() -> None:
    text = (
        b'{"v": 1, "id": "intruder-7", "source": "radar1", "stamp_utc_ns": 1765652400123456789,'
        b' "frame": "local_ned", "origin": "home", "pos_ned_m": [12.0, -3.5, -20.0],'
        b' "vel_ned_m_s": [1.0, 0.0, 0.0], "radius_m": 1.5,'
        b' "pos_cov_ned_m2": [0.04, 0.04, 0.09], "class": "uav"}'
    )
    track = decode_track(text)
    assert track.position == LocalNed("home", (12.0, -3.5, -20.0))
    assert track.pos_cov_ned_m2 == (0.04, 0, 0, 0, 0.04, 0, 0, 0, 0.09)


def test_integers_are_accepted_where_numbers_are_expected() -> None:
    obj = valid_obj() | {"pos_ned_m": [1, 2, 3], "radius_m": 2}
    track = decode_track(payload(obj))
    assert isinstance(track.position, LocalNed)
    assert track.position.pos_ned_m == (1.0, 2.0, 3.0)
    assert track.radius_m == 2.0


def test_extension_fields_prefixed_x_are_ignored() -> None:
    obj = valid_obj() | {"x_vendor": {"snr_db": 12}}
    assert decode_track(payload(obj)) == FULL


def test_a_null_optional_field_means_absent() -> None:
    obj = valid_obj() | {"vel_ned_m_s": None, "pos_cov_ned_m2": None, "class": None}
    track = decode_track(payload(obj))
    assert track.vel_ned_m_s is None and track.pos_cov_ned_m2 is None
    assert track.object_class is None


def _without(key: str) -> dict[str, Any]:
    obj = valid_obj()
    del obj[key]
    return obj


ROTATED_NON_PSD = [1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # eigenvalues 3, -1, 1

BAD: list[tuple[str, bytes, Reject]] = [
    ("oversize", b" " * (MAX_PAYLOAD_BYTES + 1), Reject.OVERSIZE),
    ("garbage", b"\xff\xfe\x00garbage", Reject.NOT_JSON),
    ("truncated", encode_track(FULL)[:-7], Reject.NOT_JSON),
    ("empty", b"", Reject.NOT_JSON),
    ("deeply nested", b"[" * 2000 + b"]" * 2000, Reject.NOT_JSON),
    ("array", b"[1, 2, 3]", Reject.NOT_OBJECT),
    ("string", b'"track"', Reject.NOT_OBJECT),
    ("no version", payload(_without("v")), Reject.MISSING_FIELD),
    ("version 2", payload(valid_obj() | {"v": 2}), Reject.UNKNOWN_VERSION),
    ("version as string", payload(valid_obj() | {"v": "1"}), Reject.WRONG_TYPE),
    ("version as bool", payload(valid_obj() | {"v": True}), Reject.WRONG_TYPE),
    ("no frame", payload(_without("frame")), Reject.MISSING_FIELD),
    ("frame number", payload(valid_obj() | {"frame": 3}), Reject.WRONG_TYPE),
    ("frame unknown", payload(valid_obj() | {"frame": "ecef"}), Reject.OUT_OF_RANGE),
    ("no radius", payload(_without("radius_m")), Reject.MISSING_FIELD),
    ("no id", payload(_without("id")), Reject.MISSING_FIELD),
    ("no origin", payload(_without("origin")), Reject.MISSING_FIELD),
    ("typo field", payload(valid_obj() | {"vel_ned_ms": [0, 0, 0]}), Reject.UNKNOWN_FIELD),
    ("lat in local", payload(valid_obj() | {"lat_deg": 1.0}), Reject.UNKNOWN_FIELD),
    ("id number", payload(valid_obj() | {"id": 7}), Reject.WRONG_TYPE),
    ("id with slash", payload(valid_obj() | {"id": "a/b"}), Reject.BAD_ID),
    ("id wildcard", payload(valid_obj() | {"id": "**"}), Reject.BAD_ID),
    ("source empty", payload(valid_obj() | {"source": ""}), Reject.BAD_ID),
    ("origin long", payload(valid_obj() | {"origin": "h" * 65}), Reject.BAD_ID),
    ("stamp float", payload(valid_obj() | {"stamp_utc_ns": 1.5e18}), Reject.WRONG_TYPE),
    ("stamp negative", payload(valid_obj() | {"stamp_utc_ns": -1}), Reject.OUT_OF_RANGE),
    ("stamp 2**63", payload(valid_obj() | {"stamp_utc_ns": 2**63}), Reject.OUT_OF_RANGE),
    ("radius zero", payload(valid_obj() | {"radius_m": 0}), Reject.OUT_OF_RANGE),
    ("radius huge", payload(valid_obj() | {"radius_m": 1e4}), Reject.OUT_OF_RANGE),
    ("radius string", payload(valid_obj() | {"radius_m": "1"}), Reject.WRONG_TYPE),
    ("radius bool", payload(valid_obj() | {"radius_m": True}), Reject.WRONG_TYPE),
    (
        "radius NaN",
        encode_track(FULL).replace(b'"radius_m":1.5', b'"radius_m":NaN'),
        Reject.NOT_FINITE,
    ),
    ("pos Infinity", encode_track(FULL).replace(b"12.0", b"Infinity"), Reject.NOT_FINITE),
    ("pos -Infinity", encode_track(FULL).replace(b"12.0", b"-Infinity"), Reject.NOT_FINITE),
    ("pos 1e999", encode_track(FULL).replace(b"12.0", b"1e999"), Reject.NOT_FINITE),
    ("pos far away", payload(valid_obj() | {"pos_ned_m": [1e6, 0, 0]}), Reject.OUT_OF_RANGE),
    ("pos two numbers", payload(valid_obj() | {"pos_ned_m": [1, 2]}), Reject.WRONG_TYPE),
    ("pos dict", payload(valid_obj() | {"pos_ned_m": {"n": 1}}), Reject.WRONG_TYPE),
    ("pos with null", payload(valid_obj() | {"pos_ned_m": [1, None, 2]}), Reject.WRONG_TYPE),
    (
        "huge int coordinate",
        payload(valid_obj() | {"pos_ned_m": [10**400, 0, 0]}),
        Reject.OUT_OF_RANGE,
    ),
    (
        "speed of sound x2",
        payload(valid_obj() | {"vel_ned_m_s": [300, 300, 0]}),
        Reject.OUT_OF_RANGE,
    ),
    ("lat 91", payload(json.loads(encode_track(GEO)) | {"lat_deg": 91.0}), Reject.OUT_OF_RANGE),
    ("lon -181", payload(json.loads(encode_track(GEO)) | {"lon_deg": -181}), Reject.OUT_OF_RANGE),
    ("alt to space", payload(json.loads(encode_track(GEO)) | {"alt_m": 1e6}), Reject.OUT_OF_RANGE),
    ("cov 4 entries", payload(valid_obj() | {"pos_cov_ned_m2": [1, 1, 1, 1]}), Reject.WRONG_TYPE),
    (
        "cov negative variance",
        payload(valid_obj() | {"pos_cov_ned_m2": [1, -1, 1]}),
        Reject.BAD_COVARIANCE,
    ),
    (
        "cov asymmetric",
        payload(valid_obj() | {"pos_cov_ned_m2": [1, 0.5, 0, 0, 1, 0, 0, 0, 1]}),
        Reject.BAD_COVARIANCE,
    ),
    (
        "cov indefinite",
        payload(valid_obj() | {"pos_cov_ned_m2": ROTATED_NON_PSD}),
        Reject.BAD_COVARIANCE,
    ),
    ("cov absurd", payload(valid_obj() | {"pos_cov_ned_m2": [1e7, 1, 1]}), Reject.OUT_OF_RANGE),
    ("class number", payload(valid_obj() | {"class": 3}), Reject.WRONG_TYPE),
    ("class shouting", payload(valid_obj() | {"class": "UAV!"}), Reject.OUT_OF_RANGE),
]


@pytest.mark.parametrize(
    ("data", "reason"), [(d, r) for _, d, r in BAD], ids=[n for n, _, _ in BAD]
)
def test_a_bad_payload_raises_decode_error_naming_its_reason(data: bytes, reason: Reject) -> None:
    with pytest.raises(DecodeError) as info:
        decode_track(data)
    assert info.value.reason is reason
    assert info.value.detail


def test_every_payload_level_reason_has_a_case() -> None:
    transport_or_table = {
        Reject.BAD_KEY,
        Reject.KEY_MISMATCH,
        Reject.ORIGIN_MISMATCH,
        Reject.NO_GEO_ORIGIN,
        Reject.FUTURE,
        Reject.STALE,
        Reject.OUT_OF_ORDER,
        Reject.TABLE_FULL,
        Reject.SOURCE_QUOTA,
        Reject.SOURCE_NOT_ALLOWED,
        Reject.VEHICLE_NOT_ALLOWED,
        Reject.IMPLAUSIBLE_RADIUS,
        Reject.IMPLAUSIBLE_SPEED,
    }
    assert {r for _, _, r in BAD} == set(Reject) - transport_or_table


def test_decode_error_is_a_value_error_of_the_project() -> None:
    from companion.errors import CompanionError

    err = DecodeError(Reject.NOT_JSON, "x")
    assert isinstance(err, CompanionError) and isinstance(err, ValueError)
    assert str(err) == "not_json: x"


def test_the_encoder_refuses_what_the_decoder_would_drop() -> None:
    nan_track = Track("a", "s", STAMP, LocalNed("home", (math.nan, 0.0, 0.0)), 1.0)
    with pytest.raises(EncodeError):
        encode_track(nan_track)
    with pytest.raises(EncodeError):
        encode_track(Track("a/b", "s", STAMP, LocalNed("home", (0.0, 0.0, 0.0)), 1.0))


def test_an_integer_beyond_pythons_digit_limit_is_not_json() -> None:
    data = b'{"v": 1' + b"0" * 5000 + b"}"
    with pytest.raises(DecodeError) as info:
        decode_track(data, max_bytes=10_000)
    assert info.value.reason is Reject.NOT_JSON


def test_the_payload_size_limit_is_configurable() -> None:
    data = encode_track(FULL)
    with pytest.raises(DecodeError) as info:
        decode_track(data, max_bytes=len(data) - 1)
    assert info.value.reason is Reject.OVERSIZE
    assert decode_track(data, max_bytes=len(data)) == FULL


def test_key_expressions_follow_the_documented_layout() -> None:
    keys = KeySpace("site3/blf")
    assert keys.obstacle("radar1", "7") == "site3/blf/@v1/obstacles/radar1/7"
    assert keys.obstacles_wildcard() == "site3/blf/@v1/obstacles/**"
    assert keys.vehicle_state("uav1") == "site3/blf/@v1/vehicles/uav1/state"
    assert keys.vehicle_telemetry("uav1") == "site3/blf/@v1/vehicles/uav1/telemetry"
    parsed = keys.parse("site3/blf/@v1/obstacles/radar1/7")
    assert parsed is not None and (parsed.kind, parsed.source, parsed.id) == (
        KeyKind.OBSTACLE,
        "radar1",
        "7",
    )
    state = keys.parse("site3/blf/@v1/vehicles/uav2/state")
    assert state is not None and (state.kind, state.source, state.id) == (
        KeyKind.VEHICLE_STATE,
        "uav2",
        "uav2",
    )


@pytest.mark.parametrize(
    "key",
    [
        "blf/@v1/obstacles/radar1/7",
        "site3/blf/@v2/obstacles/a/b",
        "site3/blf/@v1/obstacles/a",
        "site3/blf/@v1/obstacles/a/b/c",
        "site3/blf/@v1/vehicles/u/pose",
        "site3/blf/@v1/other/a/b",
    ],
)
def test_foreign_keys_do_not_parse(key: str) -> None:
    assert KeySpace("site3/blf").parse(key) is None


@pytest.mark.parametrize("prefix", ["", "a//b", "/a", "a/", "a/*", "a/**", "a/@v1", "a b"])
def test_a_prefix_with_wildcards_or_empty_chunks_is_refused(prefix: str) -> None:
    with pytest.raises(ValueError, match="prefix"):
        KeySpace(prefix)


def test_key_chunks_are_checked_when_building_keys() -> None:
    with pytest.raises(ValueError, match="chunk"):
        KeySpace().obstacle("radar/1", "7")
