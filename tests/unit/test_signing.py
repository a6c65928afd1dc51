"""The signing key file and the signing timestamp kept across restarts (no sockets)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.cli import main
from companion.mavlink.signing import (
    RESTART_MARGIN,
    SigningError,
    SigningSetup,
    TimestampStore,
    default_timestamp_path,
    load_key,
    parse_key,
    start_timestamp,
    timestamp_from_unix,
)

KEY = bytes(range(32))


def key_file(tmp_path: Path, content: bytes, mode: int = 0o600) -> Path:
    path = tmp_path / "signing.key"
    path.write_bytes(content)
    path.chmod(mode)
    return path


@pytest.mark.parametrize("content", [KEY.hex().encode(), KEY.hex().upper().encode() + b"\n", KEY])
def test_a_private_key_file_loads_as_hex_or_raw(tmp_path: Path, content: bytes) -> None:
    assert load_key(key_file(tmp_path, content)) == KEY


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620, 0o660])
def test_a_key_file_others_can_read_or_write_is_refused_with_the_fix(
    tmp_path: Path, mode: int
) -> None:
    path = key_file(tmp_path, KEY.hex().encode(), mode)
    with pytest.raises(SigningError, match=f"mode {mode:04o}.*chmod 600"):
        load_key(path)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (KEY.hex()[:63].encode(), "expected 64 hex digits"),  # a truncated copy
        (b"correct horse battery staple", "expected 64 hex digits"),  # a passphrase
        (b"z" * 64, "expected 64 hex digits"),
        (b"", "found 0 bytes"),
        (bytes(32).hex().encode(), "all zeros"),
    ],
)
def test_malformed_keys_are_refused(tmp_path: Path, content: bytes, why: str) -> None:
    with pytest.raises(SigningError, match=why):
        load_key(key_file(tmp_path, content))


def test_a_missing_key_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(SigningError, match=r"cannot read signing key .*nope.key"):
        load_key(tmp_path / "nope.key")


def test_parse_key_rejects_33_bytes() -> None:
    with pytest.raises(SigningError):
        parse_key(KEY + b"\n")


def test_the_timestamp_survives_a_restart_and_never_goes_back(tmp_path: Path) -> None:
    store = TimestampStore(tmp_path / "ts")
    assert store.load() == (None, "no timestamp file yet")
    now = 1_800_000_000.0  # 2027
    first = start_timestamp(None, now)
    assert first == timestamp_from_unix(now)
    store.save(first + 12_345)
    assert store.load() == (first + 12_345, "")
    assert (tmp_path / "ts").stat().st_mode & 0o777 == 0o600
    # A board that boots with its clock in 1970 still signs past what it signed before.
    assert start_timestamp(first + 12_345, 0.0) == first + 12_345 + RESTART_MARGIN
    # A clock ahead of the stored value wins.
    assert start_timestamp(first, now + 3600) == timestamp_from_unix(now + 3600)


@pytest.mark.parametrize("content", ["", "garbage", "-5", str(1 << 48)])
def test_an_unusable_timestamp_file_is_reported_not_trusted(tmp_path: Path, content: str) -> None:
    (tmp_path / "ts").write_text(content)
    value, why = TimestampStore(tmp_path / "ts").load()
    assert value is None and why


def test_saving_where_no_file_can_be_made_raises(tmp_path: Path) -> None:
    (tmp_path / "not-a-dir").write_text("")
    with pytest.raises(OSError):
        TimestampStore(tmp_path / "not-a-dir" / "ts").save(1)


def test_the_default_timestamp_file_is_in_systemds_state_directory_else_by_the_key() -> None:
    key = "/etc/blf-companion/signing.key"
    assert default_timestamp_path(key, {}) == Path("/etc/blf-companion/signing.key.timestamp")
    env = {"STATE_DIRECTORY": "/var/lib/blf-companion:/var/lib/other"}
    assert default_timestamp_path(key, env) == Path("/var/lib/blf-companion/signing.timestamp")


def test_the_setup_never_prints_its_key(tmp_path: Path) -> None:
    setup = SigningSetup(KEY, tmp_path / "ts", 2)
    assert KEY.hex() not in repr(setup) and "link_id=2" in repr(setup)


def mission_file(tmp_path: Path, signing: str) -> str:
    path = tmp_path / "mission.yaml"
    path.write_text(
        "version: 1\n"
        "connection: {url: 'udpout:127.0.0.1:9', connect_timeout_s: 1, signing: " + signing + "}\n"
        "goals: [{pos_ned_m: [0, 0, -2]}]\n"
    )
    return str(path)


@pytest.mark.parametrize(
    ("content", "mode", "why"),
    [
        (KEY.hex(), 0o644, "accessible by group or others (mode 0644); run: chmod 600"),
        ("not a key", 0o600, "expected 64 hex digits or 32 raw bytes"),
    ],
)
def test_companion_run_refuses_a_bad_key_with_exit_2_and_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, mode: int, why: str
) -> None:
    key_file(tmp_path, content.encode(), mode)
    code = main(["run", mission_file(tmp_path, "{key_file: signing.key}")])
    err = capsys.readouterr().err
    assert code == 2 and "connection.signing.key_file" in err and why in err
    assert "Traceback" not in err


def test_companion_run_refuses_to_sign_without_a_place_to_keep_the_timestamp(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key_file(tmp_path, KEY.hex().encode())
    (tmp_path / "not-a-dir").write_text("")
    signing = "{key_file: signing.key, timestamp_file: not-a-dir/ts}"
    code = main(["run", mission_file(tmp_path, signing)])
    err = capsys.readouterr().err
    assert code == 2 and "cannot write the signing timestamp file" in err
