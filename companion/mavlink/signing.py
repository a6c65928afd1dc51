"""MAVLink 2 signing at the edge: the key file, and a signing timestamp that survives restarts.

The key is 32 bytes, given as 64 hexadecimal digits (``openssl rand -hex 32``) or as the 32 raw
bytes. A key file anyone else on the board can read is no secret, so `load_key` refuses a file
with any group or other permission bit, and a file that is neither form (a truncated hex key
would otherwise silently become a different key).

The signing timestamp (10 us units since 2015-01-01 UTC) must increase for every packet of a
stream, across restarts too: the autopilot remembers the last timestamp of our stream and drops
anything older as a replay. A companion board may boot without a real-time clock, so the last
timestamp is kept in a small state file (`TimestampStore`) and a restart starts one minute past
it, as ArduPilot does with its own (``GCS_Signing.cpp``: stored + 60 s, saved every 30 s).
"""

from __future__ import annotations

import contextlib
import os
import stat
import threading
from collections.abc import Mapping
from pathlib import Path

from companion.errors import CompanionError

__all__ = [
    "RESTART_MARGIN",
    "SIGNING_EPOCH_S",
    "SigningError",
    "SigningSetup",
    "TimestampStore",
    "default_timestamp_path",
    "load_key",
    "parse_key",
    "start_timestamp",
    "timestamp_from_unix",
]

SIGNING_EPOCH_S = 1_420_070_400
"""2015-01-01T00:00:00Z, the MAVLink signing epoch, in Unix seconds."""
TICKS_PER_S = 100_000
"""Signing timestamps count 10 us ticks."""
RESTART_MARGIN = 60 * TICKS_PER_S
"""A restart signs from one minute past the stored timestamp (it is saved every 10 s)."""


class SigningError(CompanionError, ValueError):
    """The signing key or its timestamp file cannot be used."""


def parse_key(raw: bytes, source: str = "key") -> bytes:
    """The 32-byte key in ``raw``: 64 hex digits (surrounding whitespace ignored) or 32 bytes.

    Raises:
        SigningError: ``raw`` is neither (naming ``source``).
    """
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise SigningError(
        f"{source} is not a MAVLink signing key: expected 64 hex digits or 32 raw bytes, "
        f"found {len(raw)} bytes"
    )


def load_key(path: str | Path) -> bytes:
    """Read and check the key file at ``path``.

    Raises:
        SigningError: the file is missing or unreadable, readable or writable by group or
            others, or not a key.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            mode = os.fstat(fh.fileno()).st_mode
            raw = fh.read(4096)
    except OSError as exc:
        raise SigningError(f"cannot read signing key {p}: {exc.strerror or exc}") from exc
    if not stat.S_ISREG(mode):
        raise SigningError(f"signing key {p} is not a regular file")
    if mode & 0o077:
        raise SigningError(
            f"signing key {p} is accessible by group or others (mode {stat.S_IMODE(mode):04o}); "
            f"run: chmod 600 {p}"
        )
    key = parse_key(raw, f"signing key {p}")
    if key == bytes(32):
        # An all-zero key in SETUP_SIGNING means "signing off" to the autopilot.
        raise SigningError(f"signing key {p} is all zeros (that disables signing)")
    return key


def timestamp_from_unix(unix_s: float) -> int:
    """The signing timestamp of a Unix time (0 before the signing epoch)."""
    return max(0, int((unix_s - SIGNING_EPOCH_S) * TICKS_PER_S))


def start_timestamp(stored: int | None, unix_s: float) -> int:
    """The first timestamp to sign with: past the stored one by a margin, and not behind now."""
    floor = stored + RESTART_MARGIN if stored is not None else 0
    return max(floor, timestamp_from_unix(unix_s))


class TimestampStore:
    """The last signing timestamp, one decimal integer in a small file, replaced atomically.

    Args:
        path: The state file (its directory must exist and be writable).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> tuple[int | None, str]:
        """The stored timestamp (None if there is none or it is unreadable) and why not."""
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            return None, "no timestamp file yet"
        except (OSError, UnicodeDecodeError) as exc:
            return None, f"unreadable timestamp file: {exc}"
        try:
            value = int(text)
        except ValueError:
            return None, f"timestamp file holds {text[:20]!r}, not a number"
        if not 0 <= value < 1 << 48:
            return None, f"timestamp {value} is outside 48 bits"
        return value, ""

    def save(self, timestamp: int) -> None:
        """Write ``timestamp`` (temporary file, then rename: a crash leaves the old value).

        Raises:
            OSError: the directory is not writable, the disk is full...
        """
        # A name of its own per writer: the periodic save (a worker thread) may overlap the one
        # at exit; whichever lands last is at most 10 s old, well inside the restart margin.
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, f"{int(timestamp)}\n".encode("ascii"))
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.replace(tmp, self.path)
        except OSError:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise


def default_timestamp_path(key_file: str | Path, environ: Mapping[str, str] | None = None) -> Path:
    """Where the timestamp goes unless configured: systemd's state directory, else by the key.

    ``$STATE_DIRECTORY`` is set by systemd for a unit with ``StateDirectory=`` (the only
    writable place under ``ProtectSystem=strict``); without it the file sits next to the key
    as ``<key>.timestamp``.
    """
    env = os.environ if environ is None else environ
    state = env.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return Path(state) / "signing.timestamp"
    key = Path(key_file)
    return key.with_name(key.name + ".timestamp")


class SigningSetup:
    """What the daemon signs with: the key, our link id, and where the timestamp is kept.

    Args:
        key: The 32-byte key (`load_key`).
        timestamp_path: The state file of `TimestampStore`.
        link_id: Our link id in every signature (0-255).
    """

    def __init__(self, key: bytes, timestamp_path: str | Path, link_id: int = 0) -> None:
        if len(key) != 32:
            raise SigningError("a MAVLink signing key has 32 bytes")
        self.key = key
        self.store = TimestampStore(timestamp_path)
        self.link_id = link_id

    def __repr__(self) -> str:  # never print the key
        return f"SigningSetup(timestamp_path={str(self.store.path)!r}, link_id={self.link_id})"
