"""The daemon's status on a local Unix socket: connect, read one JSON line, done.

``companion status`` reads the daemon's telemetry over Zenoh when the mission uses Zenoh; this
socket is the local way, which works with Zenoh off too. It is read-only: the daemon writes one
line, ``{"v": 1, "vehicle_id": ..., "pid": ..., "age_s": ..., "summary": {...}}`` (the same
shape as the Zenoh telemetry, plus ``pid`` and ``age_s``, the age of the tick the summary was
built from), closes the connection and never reads what the client sends. The server runs on
the daemon's event loop, so a stalled loop answers nothing: the client's timeout says so.

The socket is created mode 0660 (the daemon's user and group); a stale socket file from a
crashed daemon is replaced, but a live one is an error: two daemons must not fly one vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import socket
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from companion.errors import CompanionError

__all__ = ["StatusServer", "encode_status", "read_status_socket"]

logger = logging.getLogger(__name__)


def encode_status(status: Mapping[str, Any]) -> bytes:
    """One JSON line (non-finite floats become null)."""

    def clean(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, Mapping):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(status), separators=(",", ":"), default=str).encode() + b"\n"


def _in_use(path: Path) -> bool:
    """True if a server answers on the socket at ``path``."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(0.5)
    try:
        probe.connect(str(path))
    except OSError:
        return False
    finally:
        probe.close()
    return True


class StatusServer:
    """Serves ``snapshot()`` as one JSON line to every client of a Unix socket.

    Args:
        path: The socket path (its directory must exist).
        snapshot: Builds the current status (called on the event loop, per connection).
    """

    def __init__(self, path: str | Path, snapshot: Callable[[], Mapping[str, Any]]) -> None:
        self.path = Path(path)
        self._snapshot = snapshot
        self._server: asyncio.AbstractServer | None = None
        self.served = 0
        self.errors = 0

    async def start(self) -> None:
        """Bind and listen.

        Raises:
            CompanionError: another daemon serves this socket, or it cannot be created.
        """
        if self.path.exists() or self.path.is_symlink():
            if _in_use(self.path):
                raise CompanionError(
                    f"another daemon is running: its status socket {self.path} answers "
                    "(two daemons must not fly one vehicle)"
                )
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        try:
            self._server = await asyncio.start_unix_server(self._serve, path=str(self.path))
            os.chmod(self.path, 0o660)
        except OSError as exc:
            raise CompanionError(
                f"cannot create the status socket {self.path}: {exc.strerror or exc}"
            ) from exc
        logger.info("status on %s", self.path)

    async def _serve(self, _reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            writer.write(encode_status(self._snapshot()))
            await asyncio.wait_for(writer.drain(), 1.0)
            self.served += 1
        except Exception:
            self.errors += 1
            logger.debug("status client", exc_info=True)
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 1.0)

    async def close(self) -> None:
        """Stop serving and remove the socket file."""
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(server.wait_closed(), 1.0)
        with contextlib.suppress(OSError):
            self.path.unlink()


def read_status_socket(path: str | Path, timeout_s: float = 2.0) -> dict[str, Any]:
    """Read one status line from the daemon's socket at ``path``.

    Raises:
        CompanionError: no daemon there, it did not answer within ``timeout_s``, or the answer
            is not a status.
    """
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    chunks: list[bytes] = []
    try:
        sock.connect(str(path))
        while True:
            chunk = sock.recv(65536)
            if not chunk:
                break
            chunks.append(chunk)
    except FileNotFoundError as exc:
        raise CompanionError(f"no daemon status socket at {path} (is the daemon running?)") from exc
    except TimeoutError as exc:
        raise CompanionError(
            f"the daemon at {path} did not answer within {timeout_s:g} s (is its loop stalled?)"
        ) from exc
    except OSError as exc:
        raise CompanionError(f"cannot read {path}: {exc.strerror or exc}") from exc
    finally:
        sock.close()
    try:
        data = json.loads(b"".join(chunks))
    except ValueError as exc:
        raise CompanionError(f"{path} did not answer with a status (not JSON)") from exc
    if not isinstance(data, dict) or not isinstance(data.get("summary"), dict):
        raise CompanionError(f"{path} did not answer with a status")
    return data
