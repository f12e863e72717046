"""Parameters of the two-mass oscillator, parsed once from the configure payload.

Defaults are the classic co-simulation benchmark: m1 = m2 = 1 kg, k1 = 10, kc = 100,
k2 = 1000 N/m, no damping, x0 = (0, 0) m, v0 = (100, -100) m/s.

:data:`MODEL_SCHEMA` is the JSON Schema the solver publishes in hello
(``capabilities.model_schema``): it says exactly what :meth:`OscillatorParams.from_mapping`
accepts and refuses, which the conformance kit checks by sending it every
counterexample the schema implies.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from railcosim.protocol import schema
from railcosim.protocol.errors import InvalidArgument

__all__ = ["MODEL_SCHEMA", "OscillatorParams"]

_NON_NEGATIVE = ("k1", "kc", "k2", "d1", "dc", "d2")
_POSITIVE = ("m1", "m2")


@dataclass(frozen=True)
class OscillatorParams:
    """Masses (kg), springs (N/m), dampers (N s/m), initial state (m, m/s).

    ``k1``/``d1`` tie mass 1 to the fixed frame, ``k2``/``d2`` mass 2, and
    ``kc``/``dc`` is the coupling element between them. x positive upward.
    """

    m1: float = 1.0
    m2: float = 1.0
    k1: float = 10.0
    kc: float = 100.0
    k2: float = 1000.0
    d1: float = 0.0
    dc: float = 0.0
    d2: float = 0.0
    x0: tuple[float, float] = (0.0, 0.0)
    v0: tuple[float, float] = (100.0, -100.0)

    @classmethod
    def from_mapping(cls, model: Mapping[str, Any], prefix: str = "model") -> OscillatorParams:
        """Validate a configure ``model`` map; errors name the field (``model.k2``)."""
        if not isinstance(model, Mapping):
            raise InvalidArgument(prefix, f"must be a map, got {type(model).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in model if k not in known)
        if unknown:
            raise InvalidArgument(
                f"{prefix}.{unknown[0]}", f"unknown parameter; known: {sorted(known)}"
            )
        kw: dict[str, Any] = {}
        for name, value in model.items():
            if name in ("x0", "v0"):
                kw[name] = _pair(value, f"{prefix}.{name}")
            else:
                kw[name] = _number(value, f"{prefix}.{name}")
        for name in _POSITIVE:
            if name in kw and not kw[name] > 0.0:
                raise InvalidArgument(f"{prefix}.{name}", f"must be > 0, got {kw[name]!r}")
        for name in _NON_NEGATIVE:
            if name in kw and kw[name] < 0.0:
                raise InvalidArgument(f"{prefix}.{name}", f"must be >= 0, got {kw[name]!r}")
        return cls(**kw)

    def to_mapping(self) -> dict[str, Any]:
        """The configure ``model`` map for these parameters (msgpack-friendly)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidArgument(field, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidArgument(field, f"must be finite, got {value!r}")
    return v


def _pair(value: Any, field: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InvalidArgument(field, f"must be a list of 2 numbers [mass 1, mass 2], got {value!r}")
    return (_number(value[0], f"{field}[0]"), _number(value[1], f"{field}[1]"))


_DEFAULTS = OscillatorParams().to_mapping()
_MASSES = {"m1": "mass 1 (the upper side)", "m2": "mass 2 (the lower side)"}
_ELEMENTS = {
    "k1": ("spring from mass 1 to the fixed frame", "N/m"),
    "kc": ("coupling spring between the masses", "N/m"),
    "k2": ("spring from mass 2 to the fixed frame", "N/m"),
    "d1": ("damper from mass 1 to the fixed frame", "N s/m"),
    "dc": ("coupling damper between the masses", "N s/m"),
    "d2": ("damper from mass 2 to the fixed frame", "N s/m"),
}


def _pair_schema(description: str, unit: str, default: list[float]) -> dict[str, Any]:
    return schema.array(schema.number(unit=unit), description, unit=unit, min_items=2,
                        max_items=2, default=default)


#: The configure ``model`` map (every key optional, defaults as above; x positive upward).
MODEL_SCHEMA = schema.obj(
    {
        **{k: schema.number(d, unit="kg", exclusive_minimum=0.0, default=_DEFAULTS[k])
           for k, d in _MASSES.items()},
        **{k: schema.number(d, unit=u, minimum=0.0, default=_DEFAULTS[k])
           for k, (d, u) in _ELEMENTS.items()},
        "x0": _pair_schema("initial displacements [mass 1, mass 2]", "m", _DEFAULTS["x0"]),
        "v0": _pair_schema("initial velocities [mass 1, mass 2]", "m/s", _DEFAULTS["v0"]),
    },
    "two-mass oscillator: masses, springs and dampers (SI), initial state",
)
