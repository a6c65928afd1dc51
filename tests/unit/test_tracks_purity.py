"""The track layer's pure modules import no I/O, no clocks and no logging (ARCHITECTURE.md)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

TRACKS = Path(__file__).resolve().parents[2] / "companion" / "tracks"
PURE = ["schema.py", "keys.py", "codec.py", "table.py", "source.py"]
FORBIDDEN = {"zenoh", "asyncio", "socket", "selectors", "threading", "time", "logging", "datetime"}


def imported_roots(path: Path) -> set[str]:
    roots: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("name", PURE)
def test_a_pure_module_imports_no_io_clock_or_logging(name: str) -> None:
    assert not imported_roots(TRACKS / name) & FORBIDDEN


def test_geodesy_imports_no_io_clock_or_logging() -> None:
    assert not imported_roots(TRACKS.parent / "geodesy.py") & FORBIDDEN


def test_importing_the_pure_modules_loads_no_zenoh_asyncio_socket_or_logging() -> None:
    modules = ", ".join(f"companion.tracks.{n[:-3]}" for n in PURE)
    code = (
        f"import sys, {modules}; "
        "print(sorted({'zenoh', 'asyncio', 'socket', 'logging', 'threading'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_only_the_adapter_imports_zenoh() -> None:
    users = {p.name for p in TRACKS.glob("*.py") if "zenoh" in imported_roots(p)}
    assert users == {"zenoh_io.py"}
