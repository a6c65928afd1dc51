"""Build a control law by name (for the CLI, the campaign and benchmarks).

Names:
    ``default``        holonomic BLF + lag-aware CBF filter + limits (the README's default)
    ``holonomic``      holonomic BLF with speed and yaw-rate limits only
    ``paper_exact``    the paper's cylindrical law, unlimited (once `companion.control.paper`
                       provides ``PaperLaw``)
    ``paper_limited``  the paper's law with realistic speed and rate limits

Baselines for the campaign's comparison (`baseline_laws`; not offered to the daemon's config):
    ``apf``            Khatib-style potential field with the obstacles' velocities
    ``nmpc``           nonlinear MPC, CasADi + IPOPT (the ``bench`` extra)
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

from companion.control.base import ControlLaw, VehicleLimits
from companion.control.holonomic import HolonomicBLF, HolonomicParams
from companion.control.keepin import KeepIn
from companion.control.safety import DefaultLaw, SafetyParams

LOCAL_LAWS = ("default", "holonomic")
PAPER_LAWS = ("paper_exact", "paper_limited")
BASELINE_LAWS = ("apf", "nmpc")


def _paper_module() -> Any:
    """The paper-law module if it is importable and provides ``PaperLaw``, else None."""
    try:
        module = importlib.import_module("companion.control.paper")
    except ImportError:
        return None
    return module if hasattr(module, "PaperLaw") else None


def available_laws() -> tuple[str, ...]:
    """Names `build_law` accepts in this installation."""
    return LOCAL_LAWS + (PAPER_LAWS if _paper_module() is not None else ())


def baseline_laws() -> tuple[str, ...]:
    """The baselines `build_law` accepts (``nmpc`` only where CasADi is importable)."""
    return tuple(n for n in BASELINE_LAWS if n != "nmpc" or _has_casadi())


def _has_casadi() -> bool:
    return importlib.util.find_spec("casadi") is not None


def build_law(
    name: str,
    limits: VehicleLimits | None = None,
    *,
    holonomic: HolonomicParams | None = None,
    safety: SafetyParams | None = None,
    backend: str = "auto",
    keep_in: KeepIn | None = None,
) -> ControlLaw[Any]:
    """Return a fresh law.

    Args:
        name: One of `available_laws()` or `baseline_laws()`.
        limits: Vehicle limits (defaults: `VehicleLimits()`).
        holonomic: Parameters of the holonomic law (defaults: `HolonomicParams()`).
        safety: Parameters of the safety filter (defaults: `SafetyParams()`).
        backend: ``auto``, ``python`` or ``compiled`` for ``default`` and ``holonomic`` (see
            `companion.control.kernel.kernel_for`); the paper's laws have one implementation.
        keep_in: Keep-in limits (minimum height, geofence) for the default law's filter; the
            other laws have no filter and fly without them (the daemon's failsafes remain).

    Raises:
        ValueError: For an unknown or unavailable name.
        DependencyError: ``compiled`` without numba.
    """
    lim = limits or VehicleLimits()
    if name == "holonomic":
        return HolonomicBLF(holonomic, lim, backend=backend)
    if name == "default":
        return DefaultLaw(holonomic, safety, lim, keep_in=keep_in, backend=backend)
    if name == "apf":
        from companion.control.apf import APFLaw

        return APFLaw(None, lim)
    if name == "nmpc":
        from companion.control.nmpc import NMPCLaw

        return NMPCLaw(None, lim)
    if name in PAPER_LAWS:
        module = _paper_module()
        if module is None:
            raise ValueError(f"law {name!r} needs companion.control.paper.PaperLaw")
        return _build_paper(module, name, lim)
    raise ValueError(f"unknown law {name!r}; choose from {', '.join(available_laws())}")


def _build_paper(module: Any, name: str, limits: VehicleLimits) -> ControlLaw[Any]:
    """Construct the paper law's exact or limited variant (its API is owned by paper.py)."""
    variant = "exact" if name == "paper_exact" else "limited"
    law: ControlLaw[Any] = module.PaperLaw(module.PaperParams(variant=variant), limits)
    return law
