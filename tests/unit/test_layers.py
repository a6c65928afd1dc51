"""The layering of docs/layers.md holds: import-linter's contracts in pyproject.toml pass.

A new import that runs back up a layer (a codec importing the daemon, the config importing the
loop, a flavour importing the flavour table) fails here, and so does a new module of companion
that no layer names (it would be outside every rule).
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import tomllib
from pathlib import Path

from importlinter import configuration
from importlinter.application.use_cases import lint_imports

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = ROOT / "pyproject.toml"


def layer_modules() -> list[str]:
    config = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))["tool"]["importlinter"]
    (layers,) = [c["layers"] for c in config["contracts"] if c["id"] == "layers"]
    return [m.strip() for layer in layers for m in re.split(r"[|:]", layer)]


def companion_modules() -> list[str]:
    package = importlib.import_module("companion")
    found = ["companion"]
    for info in pkgutil.walk_packages(package.__path__, prefix="companion."):
        found.append(info.name)
    return found


def test_every_import_contract_is_kept() -> None:
    configuration.configure()  # what the lint-imports command does first (readers, graph builder)
    # On failure import-linter's report (printed, captured by pytest) names each import chain.
    assert lint_imports(config_filename=str(PYPROJECT), cache_dir=None, no_logo=True)


def test_every_module_of_companion_is_in_a_layer() -> None:
    listed = layer_modules()

    def covered(module: str) -> bool:
        return any(
            module == m or module.startswith(m + ".") or m.startswith(module + ".")
            for m in listed
        )

    assert [m for m in companion_modules() if not covered(m)] == []


def test_the_layers_name_only_modules_that_exist() -> None:
    known = set(companion_modules())
    assert [m for m in layer_modules() if m not in known] == []
