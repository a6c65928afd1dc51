"""sitl_mock as a process of its own on loopback, and what a flight against it needs.

`MockProcess` starts ``python -m sitl_mock`` on a free loopback port and returns its
ground-truth report when stopped; `mock_config` is the same mock in-process (tests);
`zenoh_demo_setup` wires the mock's obstacle tracks to a daemon over loopback Zenoh only.
"""

from __future__ import annotations

import json
import select
import signal
import socket
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.errors import CompanionError

__all__ = [
    "MOCK_ZENOH_JSON5",
    "SETUP_PARAMS",
    "MockProcess",
    "free_tcp_port",
    "mock_config",
    "zenoh_demo_setup",
]

# The mock's Zenoh session is started before the daemon's listener exists: retry its connect
# quickly (Zenoh's default starts at 1 s and backs off to 4 s). And listen nowhere: a peer's
# default is tcp/[::]:0, every interface, and the demo stays on loopback.
MOCK_ZENOH_JSON5 = (
    "{ listen: { endpoints: [] }, connect: { retry: { period_init_ms: 100, "
    "period_max_ms: 500, period_increase_factor: 2 } } }"
)

def free_tcp_port() -> int:
    """A TCP port free on loopback right now (bind to 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zenoh_demo_setup(
    tmp_dir: Path, port: int | None = None, source: str = "sim"
) -> tuple[list[str], dict[str, Any]]:
    """Mock flags and mission overrides for obstacles delivered only over loopback Zenoh.

    The daemon listens on ``tcp/127.0.0.1:PORT`` (multicast off); the mock connects, publishes
    the scenario's obstacles as source ``source`` on the ``at-start`` scenario clock.

    Returns:
        (extra sitl_mock arguments, mission overrides).
    """
    endpoint = f"tcp/127.0.0.1:{port or free_tcp_port()}"
    conf = tmp_dir / "mock_zenoh.json5"
    conf.write_text(MOCK_ZENOH_JSON5, encoding="utf-8")
    mock_args = [
        "--zenoh-config", str(conf), "--zenoh-connect", endpoint, "--zenoh-multicast", "off",
        "--track-source", source, "--scenario-clock", "at-start",
    ]  # fmt: skip
    overrides: dict[str, Any] = {
        "obstacles_from": "tracks",
        "zenoh": {"mode": "peer", "listen_endpoints": [endpoint], "multicast_scouting": False},
        "tracks": {"required_sources": [source]},
    }
    return mock_args, overrides

SETUP_PARAMS: dict[str, dict[str, float]] = {
    "px4": {"COM_OBL_RC_ACT": 5.0},  # Hold when the setpoints stop (default 0 flies the sticks)
    "ardupilot": {"GUID_TIMEOUT": 1.0},  # fly on at most 1 s (default 3 s)
}
"""The autopilot set-up the README asks for (the daemon's pre-flight check refuses the firmware
defaults): the demo's mock vehicle is set up that way, as a user's vehicle would be."""


def mock_config(scenario_path: str | Path, autopilot: str, **overrides: Any) -> Any:
    """The sitl_mock config of a scenario on a free loopback port (overrides: MockConfig fields)."""
    from sitl_mock.config import MockConfig
    from sitl_mock.scenario_loader import load_scenario

    base = MockConfig(
        autopilot=autopilot,  # type: ignore[arg-type]
        udp_listen=("127.0.0.1", 0),
        udp_targets=(),
        params=SETUP_PARAMS[autopilot] | dict(overrides.pop("params", {})),
    )
    return replace(base.with_scenario(load_scenario(scenario_path)), **overrides)

class MockProcess:
    """sitl_mock as its own process on a free loopback port, like a real vehicle on the link.

    Its own process, not a thread: the mock's physics must not share the daemon's GIL, or the
    demo would measure the two fighting over it.
    """

    def __init__(
        self,
        scenario_path: str | Path,
        autopilot: str,
        report_path: Path,
        max_s: float,
        extra_args: Sequence[str] = (),
    ) -> None:
        self.report_path = report_path
        # Closed in stop(); the mock's own log is kept next to its report.
        self._stderr = (report_path.parent / "sitl_mock.log").open("w+")
        self.proc = subprocess.Popen(
            [
                sys.executable, "-m", "sitl_mock", "--autopilot", autopilot,
                "--scenario", str(scenario_path), "--udp-listen", "127.0.0.1:0",
                "--no-udp-target", "--no-stdin", "--report", str(report_path),
                "--log-level", "warning",
                # An upper bound, so a mock orphaned by a killed demo still ends by itself.
                "--duration", f"{max_s:.0f}",
                *(f"--param={k}={v:g}" for k, v in SETUP_PARAMS[autopilot].items()),
                *extra_args,
            ],
            stdout=subprocess.PIPE, stderr=self._stderr, text=True,
        )  # fmt: skip
        self.udp_port = self._read_port(timeout_s=15.0)

    def _read_port(self, timeout_s: float) -> int:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        try:
            return int(json.loads(line)["udp_port"])
        except (ValueError, KeyError, TypeError):
            self.proc.kill()
            self.proc.wait()
            raise CompanionError(f"sitl_mock did not start: {self._errors() or line!r}") from None

    def _errors(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read()[-2000:].strip()

    def stop(self) -> dict[str, Any]:
        """Stop the mock (SIGTERM: it writes its report) and return the ground-truth report."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._stderr.close()
        try:
            report: dict[str, Any] = json.loads(self.report_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise CompanionError(f"sitl_mock wrote no flight report: {exc}") from exc
        return report
