"""The ``controller:`` section shared by scenario files and mission files.

Law parameters are the laws' own frozen dataclasses, validated field by field by pydantic (an
unknown key or a wrong type names its path, e.g. ``controller.holonomic.c2``), so a parameter
is defined once, next to the law that uses it. Gains that must be positive are checked here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from pydantic import Field, model_validator

from companion.config import Strict
from companion.control.base import ControlLaw, VehicleLimits
from companion.control.holonomic import HolonomicParams
from companion.control.keepin import KeepIn
from companion.control.paper import PaperParams
from companion.control.registry import build_law
from companion.control.safety import SafetyParams

LawName = Literal["default", "holonomic", "paper_exact", "paper_limited"]
Backend = Literal["auto", "python", "compiled"]

_POSITIVE = {
    "holonomic": ("c1", "c2", "speed_gain", "cruise_speed_m_s", "capture_radius_m"),
    "paper": ("k_rho", "k_alpha", "k_theta", "c1", "c2", "capture_radius_m"),
}


class ControllerConfig(Strict):
    """Which law flies the vehicle, and its parameters.

    Attributes:
        law: ``default`` (holonomic BLF + lag-aware safety filter), ``holonomic`` (BLF with
            limits only), ``paper_exact`` (the paper's law as published, corrected),
            ``paper_limited`` (the paper's law clipped to the vehicle's limits).
        holonomic: Parameters of the holonomic BLF (``default`` and ``holonomic``).
        safety: Parameters of the lag-aware safety filter (``default``).
        paper: Parameters of the paper's law (``paper_*``; ``variant`` follows ``law``).
        backend: How ``default`` and ``holonomic`` are evaluated (`kernel.kernel_for`):
            ``python`` (plain Python), ``compiled`` (numba; needs ``blf-companion[fast]``, else
            start-up fails), ``auto`` (compiled where numba is installed). None: the caller's
            default, ``python`` in the daemon and ``auto`` in the simulation and campaign.
    """

    law: LawName = "default"
    backend: Backend | None = Field(
        default=None,
        description=(
            "auto | python | compiled (numba, blf-companion[fast]); "
            "null: python in the daemon, auto in sim, campaign and benchmarks"
        ),
    )
    holonomic: HolonomicParams = Field(default_factory=HolonomicParams)
    safety: SafetyParams = Field(default_factory=SafetyParams)
    paper: PaperParams = Field(default_factory=PaperParams)

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data: Any) -> Any:
        safety = data.get("safety") if isinstance(data, dict) else None
        if isinstance(safety, dict) and "compiled" in safety:
            raise ValueError(
                "controller.safety.compiled was replaced by controller.backend "
                "(auto | python | compiled): compiled: true is backend: auto, false is python"
            )
        return data

    @model_validator(mode="after")
    def _gains_positive(self) -> ControllerConfig:
        for section, names in _POSITIVE.items():
            params = getattr(self, section)
            for name in names:
                value = getattr(params, name)
                if not (math.isfinite(value) and value > 0):
                    raise ValueError(f"{section}.{name} must be a finite number > 0, got {value}")
        return self

    def build(
        self,
        limits: VehicleLimits,
        *,
        default_backend: Backend = "auto",
        keep_in: KeepIn | None = None,
    ) -> ControlLaw[Any]:
        """Return a fresh control law for a vehicle with ``limits``.

        Args:
            limits: The vehicle's limits.
            default_backend: The backend when ``backend`` is not set.
            keep_in: Keep-in limits for the default law's filter (the other laws ignore them).

        Raises:
            DependencyError: ``backend: compiled`` and numba is not importable.
        """
        if self.law in ("paper_exact", "paper_limited"):
            from companion.control.paper import PaperLaw

            params = dataclasses.replace(
                self.paper, variant="exact" if self.law == "paper_exact" else "limited"
            )
            return PaperLaw(params, limits)
        return build_law(
            self.law,
            limits,
            holonomic=self.holonomic,
            safety=self.safety,
            backend=self.backend or default_backend,
            keep_in=keep_in,
        )
