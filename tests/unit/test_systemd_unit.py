"""The shipped systemd unit: `systemd-analyze verify` passes and the hardening is there."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "blf-companion.service"
INSTALLED = "/opt/blf-companion/bin/companion"


def service_section() -> dict[str, list[str]]:
    """Key -> every value it is given in [Service] (systemd keys may repeat)."""
    out: dict[str, list[str]] = {}
    section = ""
    for raw in UNIT.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line
            continue
        if section == "[Service]":
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


@pytest.fixture
def analyze() -> str:
    found = shutil.which("systemd-analyze")
    if found is None:
        pytest.skip("systemd-analyze is not installed on this machine (apt-get install systemd)")
    return found


def test_systemd_analyze_verify_passes_without_a_single_warning(
    analyze: str, tmp_path: Path
) -> None:
    # verify checks that ExecStart's program exists: point it at this checkout's companion
    # (the board's /opt path does not exist here); every other line is the shipped unit's.
    text = UNIT.read_text(encoding="utf-8")
    assert f"ExecStart={INSTALLED} run" in text
    companion = Path(sys.executable).with_name("companion")
    assert companion.exists()
    unit = tmp_path / UNIT.name
    unit.write_text(text.replace(f"ExecStart={INSTALLED}", f"ExecStart={companion}"))
    proc = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True,
                          timeout=60, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    # A bad value is only a warning for systemd ("Failed to parse ..., ignoring"): none at all.
    assert [ln for ln in proc.stderr.splitlines() if UNIT.name in ln] == []


def test_a_broken_unit_fails_the_same_check(analyze: str, tmp_path: Path) -> None:
    unit = tmp_path / UNIT.name
    text = UNIT.read_text(encoding="utf-8").replace("WatchdogSec=2s", "WatchdogSec=soon")
    unit.write_text(text.replace(f"ExecStart={INSTALLED}", "ExecStart=/bin/true"))
    proc = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True,
                          timeout=60, check=False)  # fmt: skip
    assert "soon" in proc.stderr


def test_the_unit_is_a_notify_service_with_a_watchdog_and_no_restart() -> None:
    s = service_section()
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    assert re.fullmatch(r"\d+s", s["WatchdogSec"][0])
    assert s["Restart"] == ["no"]
    assert s["KillSignal"] == ["SIGTERM"]
    assert s["ExecStart"] == [f"{INSTALLED} run"]
    assert "BLF_MISSION=/etc/blf-companion/mission.yaml" in s["Environment"]
    for key in ("StateDirectory", "LogsDirectory", "RuntimeDirectory", "CacheDirectory"):
        assert s[key] == ["blf-companion"], key


def test_the_hardening_keys_are_present() -> None:
    s = service_section()
    expected = {
        "NoNewPrivileges": "yes", "ProtectSystem": "strict", "ProtectHome": "yes",
        "PrivateTmp": "yes", "ProtectKernelTunables": "yes", "ProtectKernelModules": "yes",
        "ProtectKernelLogs": "yes", "ProtectControlGroups": "yes", "ProtectClock": "yes",
        "ProtectHostname": "yes", "RestrictNamespaces": "yes", "RestrictRealtime": "yes",
        "RestrictSUIDSGID": "yes", "LockPersonality": "yes", "CapabilityBoundingSet": "",
        "SystemCallArchitectures": "native", "SystemCallFilter": "@system-service",
        "DevicePolicy": "closed", "User": "companion",
    }  # fmt: skip
    for key, value in expected.items():
        assert s.get(key) == [value], key
    # Devices: serial ports only, read-write, nothing else.
    allowed = s["DeviceAllow"]
    assert allowed and all(re.fullmatch(r"char-tty(USB|ACM|AMA|S|THS) rw", a) for a in allowed)
    assert "PrivateDevices" not in s  # would hide the serial port
    assert "MemoryDenyWriteExecute" not in s  # numba's compiled kernel needs W+X pages
    assert s["SupplementaryGroups"] == ["dialout"]


def test_the_exposure_score_stays_low(analyze: str) -> None:
    proc = subprocess.run([analyze, "security", "--offline=true", str(UNIT)],
                          capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", proc.stdout)
    if m is None:
        pytest.skip(f"this systemd-analyze has no offline security check: {proc.stderr[:200]}")
    assert float(m.group(1)) <= 2.5, proc.stdout



def test_the_example_environment_names_only_variables_the_daemon_reads() -> None:
    from companion.config.overrides import ENV_FIELDS, MISSION_ENV

    example = UNIT.with_name("environment.example").read_text(encoding="utf-8")
    names = re.findall(r"^#?(BLF_[A-Z_]+)=", example, flags=re.MULTILINE)
    assert sorted(names) == sorted([MISSION_ENV, *ENV_FIELDS])
