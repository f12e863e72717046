"""Run configuration: frozen dataclasses parsed once at the edge (CLI, scenario file).

Unknown keys are rejected by name; every value is checked here so that the
run loop receives objects it can trust.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from railcosim.protocol.signals import MAX_ORDER
from railcosim.protocol.solver import COUPLING_ROLES

from .config_error import ConfigError, known_keys_only
from .couplings import COUPLING_TYPES
from .extrapolation import EXTRAPOLATIONS
from .iteration import IterationConfig
from .mappings import MAPPINGS, NO_MAPPING
from .schemes import SCHEMES

__all__ = ["ConfigError", "CosimConfig", "known_keys_only"]

STARTUP_POLICIES = ("auto", "iterate", "reduced")


def _frozen_models(models: Mapping[str, Any]) -> Mapping[str, Mapping[str, Any]]:
    return MappingProxyType({str(k): MappingProxyType(dict(v)) for k, v in models.items()})


@dataclass(frozen=True)
class CosimConfig:
    """One co-simulation run: time grid, coupling, scheme, extrapolation, models.

    * ``H``: the macro step (s); ``t_end - t0`` must be an integer multiple of
      it (to 1e-9 relative), and the k-th step starts at exactly
      ``t0 + k*H`` (no accumulated drift).
    * ``coupling``: a key of :data:`railcosim.master.couplings.COUPLING_TYPES`;
      ``scheme``: a key of :data:`railcosim.master.schemes.SCHEMES`; ``order``: the
      input polynomial order, a key of :data:`railcosim.master.extrapolation.EXTRAPOLATIONS`.
    * ``first``: the role stepped first by Gauss-Seidel ("upper" = vehicle,
      the paper's choice).
    * ``startup``: "iterate" repeats the first macro steps (save/restore)
      while the output history is too short for ``order`` so that the start
      does not lower the global order (see :mod:`railcosim.master.cosimulation`), and
      is refused at set-up when a solver declares no rollback; "reduced" just
      extrapolates with the points available; "auto" (default) iterates when
      both solvers can roll back and otherwise starts reduced, with a warning.
    * ``iteration``: None (the paper's explicit coupling: one pass per macro
      step) or a :class:`railcosim.master.iteration.IterationConfig` (or its map):
      every macro step iterated to convergence with save/restore and an
      acceleration; needs rollback on both solvers.
    * ``mapping``: how coupling variables cross between the two sides when the lower
      solver declares coupling points of its own that are not the upper's: a key of
      :data:`railcosim.master.mappings.MAPPINGS` ("linear", default: consistent for
      motions, conservative for forces, total force and moment exact) or "none" (such
      points are refused at set-up). Matching points are never mapped.
    * ``models``: the configure ``model`` map sent to each role.
    """

    t_end: float
    H: float
    t0: float = 0.0
    coupling: str = "x-t"
    scheme: str = "gauss-seidel"
    order: int = 0
    first: str = "upper"
    startup: str = "auto"
    iteration: IterationConfig | None = None
    mapping: str = "linear"
    models: Mapping[str, Mapping[str, Any]] = field(
        default_factory=lambda: _frozen_models({r: {} for r in COUPLING_ROLES})
    )

    def __post_init__(self) -> None:
        for name in ("t0", "t_end", "H"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"config.{name}: must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not self.H > 0.0:
            raise ConfigError(f"config.H: macro step must be > 0, got {self.H!r}")
        if not self.t_end > self.t0:
            raise ConfigError(f"config.t_end: must be > t0 = {self.t0!r}, got {self.t_end!r}")
        n = (self.t_end - self.t0) / self.H
        if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
            raise ConfigError(
                f"config.H: t_end - t0 = {self.t_end - self.t0!r} s is not an integer "
                f"multiple of H = {self.H!r} s ({n!r} steps)"
            )
        _choice("coupling", self.coupling, COUPLING_TYPES)
        _choice("scheme", self.scheme, SCHEMES)
        if isinstance(self.order, bool) or not isinstance(self.order, int):
            raise ConfigError(f"config.order: must be an integer, got {self.order!r}")
        _choice("order", self.order, EXTRAPOLATIONS)
        if self.order > MAX_ORDER:
            raise ConfigError(f"config.order: at most {MAX_ORDER}, got {self.order}")
        _choice("first", self.first, COUPLING_ROLES)
        _choice("startup", self.startup, STARTUP_POLICIES)
        _choice("mapping", self.mapping, (*MAPPINGS, NO_MAPPING))
        self._check_iteration()
        if not isinstance(self.models, Mapping):
            raise ConfigError(f"config.models: must be a map role -> model, got {self.models!r}")
        for role in self.models:
            if role not in COUPLING_ROLES:
                raise ConfigError(
                    f"config.models.{role}: unknown role; roles are {list(COUPLING_ROLES)}"
                )
            if not isinstance(self.models[role], Mapping):
                raise ConfigError(f"config.models.{role}: must be a map")
        full = {r: dict(self.models.get(r, {})) for r in COUPLING_ROLES}
        object.__setattr__(self, "models", _frozen_models(full))

    def _check_iteration(self) -> None:
        if isinstance(self.iteration, Mapping):
            object.__setattr__(self, "iteration", IterationConfig.from_mapping(self.iteration))
        elif self.iteration is not None and not isinstance(self.iteration, IterationConfig):
            raise ConfigError(
                f"config.iteration: must be a map or IterationConfig, got {self.iteration!r}"
            )

    @property
    def n_steps(self) -> int:
        """Number of macro steps, exact."""
        return round((self.t_end - self.t0) / self.H)

    def time(self, n: int) -> float:
        """Start time of macro step n: t0 + n*H (computed, never accumulated)."""
        return self.t0 + n * self.H

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], prefix: str = "config") -> CosimConfig:
        """Parse a plain map (scenario file, CLI); unknown keys rejected by name."""
        known_keys_only(d, cls, prefix)
        for key in ("t_end", "H"):
            if key not in d:
                raise ConfigError(f"{prefix}.{key}: required")
        return cls(**dict(d))

    def to_mapping(self) -> dict[str, Any]:
        """Plain-data view (results metadata)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "models":
                v = {r: dict(m) for r, m in v.items()}
            elif f.name == "iteration":
                v = None if v is None else v.to_mapping()
            out[f.name] = v
        return out


def _choice(name: str, value: Any, allowed: Any) -> None:
    if value not in allowed:
        raise ConfigError(f"config.{name}: {value!r} is not one of {sorted(allowed)}")
