"""The OpenSees soil's own configure ``model``: its JSON Schema and its parse into frozen
dataclasses.

The schema is this server's, chosen for an OpenSees user; a railcosim scenario's
``[soil]`` section is this map as written, sent verbatim, plus the one table the
application composes from ``[outputs]``, ``receivers`` (SI units)::

    {"material":     "soft" | "medium" | "hard", or {"E", "nu", "rho", "beta"},
     "box":          {"element_size", "margin_x", "half_width", "depth", "boundary"},
     "footprint":    {"length_x", "width_y"},
     "analysis":     {"alpha", "dt", "linear_solver", "max_velocity"},
     "memory_limit": bytes,
     "receivers":    {"distances", "x", "sample_every"}}

Every key is optional (defaults beside each class: the paper's medium soil on the
CI-size box); unknown keys are refused by name. The coupling-zone sleepers and
the ballast element are not in the model: the vehicle declares them and
configure receives them as ``coupling.interface``
(:mod:`examples.opensees_soil.geometry`).

:data:`MODEL_SCHEMA` is published in hello (``capabilities.model_schema``) and
:meth:`OpenSeesSoilParameters.from_mapping` checks a model against that same
schema before anything else, so what the schema refuses is what the server
refuses, at the same dotted field (the conformance kit holds the two against
each other). What a schema cannot say, the box against the coupling points,
is checked by the geometry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.schema import (
    array,
    integer,
    number,
    obj,
    one_of,
    string,
    violations,
)

__all__ = [
    "BOUNDARIES",
    "LINEAR_SOLVERS",
    "MODEL_SCHEMA",
    "PRESETS",
    "Analysis",
    "BoxParameters",
    "Footprint",
    "Material",
    "OpenSeesSoilParameters",
    "Receivers",
]


@dataclass(frozen=True)
class Material:
    """Linear elastic isotropic soil, damping C = beta*K (paper Table 3; default: medium)."""

    E: float = 155e6
    nu: float = 0.25
    rho: float = 1540.0
    beta: float = 4e-4

    @property
    def mu(self) -> float:
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def lam(self) -> float:
        return self.E * self.nu / ((1.0 + self.nu) * (1.0 - 2.0 * self.nu))

    @property
    def c_s(self) -> float:
        return math.sqrt(self.mu / self.rho)

    @property
    def c_p(self) -> float:
        return math.sqrt((self.lam + 2.0 * self.mu) / self.rho)


#: The paper's Table 3 soils.
PRESETS: dict[str, Material] = {
    "soft": Material(E=10e6),
    "medium": Material(E=155e6),
    "hard": Material(E=750e6),
}

#: ``box.boundary``: what the far faces and the bottom are.
BOUNDARIES = ("absorbing", "free", "fixed")

DEFAULT_ELEMENT_SIZE = 0.6


@dataclass(frozen=True)
class BoxParameters:
    """The structured box under the coupling points (y >= 0 half model); how it is
    placed: :mod:`examples.opensees_soil.geometry`. ``element_size``: (hx, hy, hz)."""

    element_size: tuple[float, float, float] = (DEFAULT_ELEMENT_SIZE,) * 3
    margin_x: float = 3.0
    half_width: float = 8.0
    depth: float = 5.0
    boundary: str = "absorbing"

    def __post_init__(self) -> None:
        h = self.element_size
        if isinstance(h, int | float):  # one number: cubes
            object.__setattr__(self, "element_size", (float(h),) * 3)


@dataclass(frozen=True)
class Footprint:
    """Half-sleeper footprint of each coupling point x_r: x in [x_r - length_x/2,
    x_r + length_x/2], y in [0, width_y], rigid in vertical translation."""

    length_x: float = 0.3
    width_y: float = 1.3


#: ``analysis.linear_solver`` -> the OpenSees ``system`` command's arguments. "auto" is
#: SparseSPD (sparse Cholesky with its own fill-reducing ordering; with the Penalty handler,
#: see :mod:`examples.opensees_soil.domain`). SuperLU and ProfileSPD run with the exact
#: Transformation handler; ProfileSPD's skyline grows like N^(5/3) in 3D. UmfPack is not
#: offered: OpenSees refactorises it at every step even with ``-factorOnce``.
LINEAR_SOLVERS: dict[str, tuple[str | int, ...]] = {
    "auto": ("SparseSPD",),
    "sparsespd": ("SparseSPD",),
    "superlu": ("SuperLU",),
    "profilespd": ("ProfileSPD",),
}


@dataclass(frozen=True)
class Analysis:
    """OpenSees' transient analysis: HHT-alpha, constant microstep.

    ``alpha`` follows Hilber-Hughes-Taylor's sign, in [-1/3, 0] (0 = Newmark's
    average acceleration; ABAQUS/Standard's default -0.05); OpenSees writes the
    same method as ``integrator HHT (1 + alpha)``. ``dt``: the microstep aimed
    at, None for half the time a shear wave takes to cross the largest element;
    each macro step H takes ceil(H/dt) equal microsteps. A velocity above
    ``max_velocity`` at an observed node (receivers, rigid surfaces) is reported
    as a divergence.
    """

    alpha: float = -0.05
    dt: float | None = None
    linear_solver: str = "auto"
    max_velocity: float = 100.0


@dataclass(frozen=True)
class Receivers:
    """Surface points (x, d, 0) for each distance d, each on a surface node (the
    application composes this table from its ``[outputs]``)."""

    distances: tuple[float, ...] = (0.0,)
    x: float = 0.0
    sample_every: int = 1


def _positive(description: str, unit: str, default: Any) -> dict[str, Any]:
    return number(description, unit=unit, default=default, exclusive_minimum=0.0)


_MATERIAL_TABLE = obj(
    {
        "E": _positive("Young's modulus", "Pa", Material.E),
        "nu": number("Poisson's ratio", default=Material.nu, exclusive_minimum=-1.0,
                     exclusive_maximum=0.5),
        "rho": _positive("density", "kg/m^3", Material.rho),
        "beta": number("stiffness-proportional damping C = beta*K", unit="s",
                       default=Material.beta, minimum=0.0),
    },
    "a linear elastic soil (the medium soil's value for a key left out)",
)

#: The JSON Schema of the configure ``model`` (capabilities.model_schema).
MODEL_SCHEMA: dict[str, Any] = obj(
    {
        "material": one_of(
            string("a preset: the paper's Table 3 soils", enum=list(PRESETS)),
            _MATERIAL_TABLE,
            description="the soil", default="medium",
        ),
        "box": obj({
            "element_size": one_of(
                _positive("cube edge", "m", DEFAULT_ELEMENT_SIZE),
                array(_positive("edge", "m", DEFAULT_ELEMENT_SIZE), "[hx, hy, hz]",
                      unit="m", min_items=3, max_items=3),
                description="element size; the coupling points must be a whole number of "
                "hx apart", default=DEFAULT_ELEMENT_SIZE,
            ),
            "margin_x": number("soil beyond the outer footprints along the track", unit="m",
                               default=BoxParameters.margin_x, minimum=0.0),
            "half_width": _positive("extent from the track centre line (symmetry plane)",
                                    "m", BoxParameters.half_width),
            "depth": _positive("extent below the ground surface", "m", BoxParameters.depth),
            "boundary": string("the far faces and the bottom: Lysmer dashpots, free or fixed",
                               enum=BOUNDARIES, default=BoxParameters.boundary),
        }, "the structured box of 8-node bricks under the coupling points"),
        "footprint": obj({
            "length_x": _positive("along the track", "m", Footprint.length_x),
            "width_y": _positive("from the track centre line", "m", Footprint.width_y),
        }, "the rigid half-sleeper footprint of each coupling point"),
        "analysis": obj({
            "alpha": number("HHT-alpha (0: Newmark's average acceleration)",
                            default=Analysis.alpha, minimum=-1.0 / 3.0, maximum=0.0),
            "dt": number("microstep aimed at; null: half a shear wave's element crossing time",
                         unit="s", default=None, exclusive_minimum=0.0, nullable=True),
            "linear_solver": string("the OpenSees system", enum=list(LINEAR_SOLVERS),
                                    default=Analysis.linear_solver),
            "max_velocity": _positive("above it at an observed node: divergence", "m/s",
                                      Analysis.max_velocity),
        }, "OpenSees' transient analysis"),
        "memory_limit": number("refuse a model estimated to need more; null: 80 % of the "
                               "available memory", unit="B", default=None,
                               exclusive_minimum=0.0, nullable=True),
        "receivers": obj({
            "distances": array(number(unit="m", minimum=0.0), "receiver line: distances "
                               "from the track centre line, on surface nodes", unit="m",
                               default=list(Receivers.distances)),
            "x": number("the receiver line's x, on a surface node", unit="m",
                        default=Receivers.x),
            "sample_every": integer("microsteps between receiver samples",
                                    default=Receivers.sample_every, minimum=1),
        }, "surface receivers (a railcosim application composes them from [outputs])"),
    },
    "the OpenSees soil's model; the coupling points and the ballast element come with "
    "configure's coupling.interface",
)


@dataclass(frozen=True)
class OpenSeesSoilParameters:
    """Everything the OpenSees soil needs from configure's ``model`` map."""

    material: Material = field(default_factory=Material)
    box: BoxParameters = field(default_factory=BoxParameters)
    footprint: Footprint = field(default_factory=Footprint)
    analysis: Analysis = field(default_factory=Analysis)
    memory_limit: float | None = None
    receivers: Receivers = field(default_factory=Receivers)

    @classmethod
    def from_mapping(cls, model: Mapping[str, Any] | None) -> OpenSeesSoilParameters:
        """Parse ``model``: the first value :data:`MODEL_SCHEMA` refuses is an
        InvalidArgument naming its dotted field."""
        model = {} if model is None else model
        found = _violation(model, MODEL_SCHEMA, "model")
        if found is not None:
            raise InvalidArgument(*found)
        mat = model.get("material", "medium")
        kw: dict[str, Any] = {
            "material": PRESETS[mat] if isinstance(mat, str) else _build(Material, mat),
        }
        for name, klass in (("box", BoxParameters), ("footprint", Footprint),
                            ("analysis", Analysis), ("receivers", Receivers)):
            if name in model:
                kw[name] = _build(klass, model[name])
        if model.get("memory_limit") is not None:
            kw["memory_limit"] = float(model["memory_limit"])
        return cls(**kw)


def _violation(value: Any, schema: Mapping[str, Any], path: str) -> tuple[str, str] | None:
    """The first (dotted field, problem) of ``value`` against ``schema``, or None. Objects
    are walked here so that a oneOf of differently typed forms (a preset name or a table)
    is resolved by the value's type: a bad entry of the table is named
    (``model.material.E``), not the whole table."""
    if "oneOf" in schema:
        forms = [s for s in schema["oneOf"] if not violations(value, {"type": s["type"]}, path)]
        if len(forms) == 1:
            return _violation(value, forms[0], path)
        if not forms:
            return path, f"must be {' or '.join(map(_form, schema['oneOf']))}, got {value!r}"
    elif isinstance(value, Mapping) and "properties" in schema:
        props = schema["properties"]
        unknown = sorted(str(k) for k in value if k not in props)
        if unknown:
            return f"{path}.{unknown[0]}", f"unknown key; known: {sorted(props)}"
        for key, v in value.items():
            found = _violation(v, props[key], f"{path}.{key}")
            if found is not None:
                return found
        return None
    found = violations(value, schema, path)
    return found[0] if found else None


_KINDS = {"object": "a table", "array": "a list", "number": "a number", "string": "a string"}


def _form(schema: Mapping[str, Any]) -> str:
    """One form of a oneOf, for a message: its choices or its kind."""
    if "enum" in schema:
        return f"one of {schema['enum']}"
    return _KINDS.get(schema["type"], str(schema["type"]))


def _build(klass: type, mapping: Mapping[str, Any]) -> Any:
    """``klass(**mapping)`` for a schema-checked mapping, each value in the type of its
    field's default (TOML and msgpack senders write 2 for 2.0 and 2.0 for 2)."""
    kw: dict[str, Any] = {}
    for f in fields(klass):
        if f.name not in mapping:
            continue
        v = mapping[f.name]
        if isinstance(v, list | tuple):
            v = tuple(float(x) for x in v)
        elif isinstance(f.default, int) and not isinstance(f.default, bool):
            v = int(v)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            v = float(v)
        kw[f.name] = v
    return klass(**kw)
