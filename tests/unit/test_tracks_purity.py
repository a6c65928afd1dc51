"""The track layer's pure modules load no I/O, no clocks and no logging at run time.

What each module imports is the `pure-core` and `foreign-at-the-edge` contracts' job
(docs/layers.md, tests/unit/test_layers.py); this checks what importing them actually loads,
third-party packages' own imports included.
"""

from __future__ import annotations

import subprocess
import sys

PURE = ["schema", "keys", "codec", "table", "source"]


def test_importing_the_pure_modules_loads_no_zenoh_asyncio_socket_or_logging() -> None:
    modules = ", ".join(f"companion.tracks.{n}" for n in PURE)
    code = (
        f"import sys, {modules}; "
        "print(sorted({'zenoh', 'asyncio', 'socket', 'logging', 'threading'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
