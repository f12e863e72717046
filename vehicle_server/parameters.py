"""Parameters of the vehicle/track (upper) subsystem, parsed once at configure.

Defaults are the paper's Tables 1-2, SI units:

=========  ===========================================  =====================
section    parameter                                    default
=========  ===========================================  =====================
wheelset   mass m_v (kg), speed v0 (m/s), x0 (m)        10 000, 300/3.6, auto
contact    k_hz (N/m^1.5), model                        92.86e9, "hertz"
rail       A (m^2), I (m^4), E (Pa), rho (kg/m^3),      63.8e-4, 1987.8e-8,
           elements_per_bay                             210e9, 7800, 2
railpad    k (N/m), d (N s/m)                           180e6, 28e3
sleeper    mass (kg), spacing L_s (m),                  90.84, 0.6,
           n_start, n_coupling, n_end                   10, 81, 10
ballast    k (N/m), d (N s/m)                           25.5e6, 40e3
gravity    g (m/s^2)                                    9.81
=========  ===========================================  =====================

The 2D model carries one rail line; ``wheelset.mass`` is the mass acting on
that line (the paper's Table 1 value is used as is). ``wheelset.x0`` defaults
to 1 m after the first sleeper (x = -29 m for the paper's track: 5 m, about
six decay lengths of the track, before the coupling zone, so the coupling
zone sees no static load; the 0.7 s pass at 300 km/h then ends 0.67 m before
the rail's end).

Every parameter is checked here; a bad one raises
:class:`~railcosim.protocol.errors.InvalidArgument` naming it (``model.rail.E``) and its
allowed range. Unknown keys are refused by name.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from railcosim.protocol.errors import InvalidArgument

__all__ = [
    "CONTACT_MODELS",
    "MAX_DOF",
    "BallastParams",
    "ContactParams",
    "DefectParams",
    "IntegratorParams",
    "ProfileParams",
    "RailParams",
    "RailpadParams",
    "SleeperParams",
    "UnevennessParams",
    "VehicleParams",
    "WheelsetParams",
    "memory_estimate",
]

#: Contact laws: "hertz" is the paper's f = k_Hz * delta^1.5 (delta > 0);
#: "moving_force" replaces the contact by the constant static wheel load
#: m_v * g moving at the wheel speed (the moving-load problem).
CONTACT_MODELS = ("hertz", "moving_force")

#: Spectra of the random rail unevenness (:mod:`.unevenness`) and their classes.
SPECTRA = ("iso8608", "fra")
ISO8608_CLASSES = ("A", "B", "C", "D", "E", "F", "G", "H")
FRA_CLASSES = (1, 6)
#: Local defect kinds (:mod:`.defects`).
DEFECT_KINDS = ("joint_dip",)
#: The unevenness grid's spacing is at most wavelength_min / SAMPLES_PER_WAVELENGTH: the
#: not-a-knot cubic spline through 6 samples a period reproduces a cosine to within
#: 5/384 (2 pi / 6)^4 = 1.6 % of its amplitude.
SAMPLES_PER_WAVELENGTH = 6
#: The most samples the unevenness grid may have (128 MiB of doubles).
MAX_PROFILE_SAMPLES = 1 << 24

#: Integer ranges, [low, high], shared with the model schema (:mod:`.schema`).
ELEMENTS_PER_BAY = (1, 64)
ZONE_SLEEPERS = (0, 100_000)  # n_start, n_end; n_coupling needs at least 1
HALVINGS = (0, 30)  # max_halvings; min_halvings in [0, max_halvings]
NEWTON_ITERATIONS = (1, 1000)
#: newton_tolerance lies in (0, NEWTON_TOLERANCE_MAX).
NEWTON_TOLERANCE_MAX = 1e-3
#: max_microsteps lies in [1, MICROSTEPS_MAX] (2^30: every level of the finest halving).
MICROSTEPS_MAX = 1 << 30
#: The most DOF a model may have (w and theta per rail node, one per sleeper, the wheel).
#: The model holds about 600 + 40 (max_halvings + 1) bytes per DOF (band matrices, the
#: cached factor of every level, scratch): 1.2 GB at this bound with the default levels
#: (0.99 GB measured, resident-set growth of a configure and two steps), 1.8 GB with all
#: 31; a microstep then takes some 60 ms (2 shared cores). A million DOF is a rail of
#: 200,000 sleepers (120 km) at two elements per bay, far beyond any pass; the schema's
#: counts allow more (3 x 100,000 sleepers, 64 elements per bay: 39 million DOF, 50 GB),
#: so the count is checked, from the parameters, before anything is assembled.
MAX_DOF = 1_000_000
#: Bytes per DOF of an assembled model besides the cached factors (:func:`memory_estimate`).
BYTES_PER_DOF = 600.0


# ---- scalar checks ----------------------------------------------------------------


def _number(path: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidArgument(path, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidArgument(path, f"must be finite, got {value!r}")
    return v


def _integer(path: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer | float):
        raise InvalidArgument(path, f"must be an integer, got {value!r}")
    if isinstance(value, float) and not value.is_integer():
        raise InvalidArgument(path, f"must be an integer, got {value!r}")
    return int(value)


def _positive(path: str, value: float) -> None:
    if not value > 0.0:
        raise InvalidArgument(path, f"must be > 0 (allowed range (0, inf)), got {value!r}")


def _non_negative(path: str, value: float) -> None:
    if not value >= 0.0:
        raise InvalidArgument(path, f"must be >= 0 (allowed range [0, inf)), got {value!r}")


def _int_range(path: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise InvalidArgument(
            path, f"must be an integer in [{low}, {high}], got {value!r}"
        )


def _section(cls: type, mapping: Any, path: str) -> Any:
    """Build dataclass ``cls`` from ``mapping``; unknown keys refused by name."""
    if not isinstance(mapping, Mapping):
        raise InvalidArgument(path, f"must be a map, got {type(mapping).__name__}")
    known = {f.name: f for f in fields(cls)}
    kw: dict[str, Any] = {}
    for key, value in mapping.items():
        if key not in known:
            raise InvalidArgument(f"{path}.{key}", f"unknown parameter; known: {sorted(known)}")
        kind = getattr(cls, "KINDS", {}).get(key, "float")
        p = f"{path}.{key}"
        if kind == "float":
            kw[key] = _number(p, value)
        elif kind == "int":
            kw[key] = _integer(p, value)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise InvalidArgument(p, f"must be true or false, got {value!r}")
            kw[key] = value
        elif kind == "str":
            if not isinstance(value, str):
                raise InvalidArgument(p, f"must be a string, got {value!r}")
            kw[key] = value
        elif kind == "optional_float":
            kw[key] = None if value is None else _number(p, value)
    return cls(**kw)


def _as_mapping(obj: Any) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def memory_estimate(params: VehicleParams) -> float:
    """Bytes the assembled model holds (estimated from the parameters): the band matrices,
    scratch and state (:data:`BYTES_PER_DOF`) and the cached factor of every microstep
    level, (max_halvings + 1) x 5 doubles per DOF."""
    levels = params.integrator.max_halvings + 1
    return (BYTES_PER_DOF + 40.0 * levels) * params.n_dof


# ---- sections ---------------------------------------------------------------------


@dataclass(frozen=True)
class WheelsetParams:
    """Wheelset: mass m_v (kg), speed v0 (m/s, > 0, along +x), start x0 (m).

    ``x0 = None`` means the default start (see the module docstring); the
    position range is checked by :class:`VehicleParams` (it needs the track).
    """

    KINDS: ClassVar[dict[str, str]] = {"x0": "optional_float"}
    mass: float = 10_000.0
    speed: float = 300.0 / 3.6
    x0: float | None = None

    def __post_init__(self) -> None:
        _positive("model.wheelset.mass", self.mass)
        _positive("model.wheelset.speed", self.speed)


@dataclass(frozen=True)
class ContactParams:
    """Wheel/rail contact: Hertz constant k_hz (N/m^1.5) and the contact law."""

    KINDS: ClassVar[dict[str, str]] = {"model": "str"}
    k_hz: float = 92.86e9
    model: str = "hertz"

    def __post_init__(self) -> None:
        _positive("model.contact.k_hz", self.k_hz)
        if self.model not in CONTACT_MODELS:
            raise InvalidArgument(
                "model.contact.model", f"must be one of {list(CONTACT_MODELS)}, got {self.model!r}"
            )


@dataclass(frozen=True)
class RailParams:
    """Euler-Bernoulli rail: A (m^2), I (m^4), E (Pa), rho (kg/m^3), elements per bay."""

    KINDS: ClassVar[dict[str, str]] = {"elements_per_bay": "int"}
    A: float = 63.8e-4
    I: float = 1987.8e-8
    E: float = 210e9
    rho: float = 7800.0
    elements_per_bay: int = 2

    def __post_init__(self) -> None:
        for name in ("A", "I", "E", "rho"):
            _positive(f"model.rail.{name}", getattr(self, name))
        _int_range("model.rail.elements_per_bay", self.elements_per_bay, *ELEMENTS_PER_BAY)

    @property
    def EI(self) -> float:  # noqa: N802 (bending stiffness, the usual symbol)
        return self.E * self.I

    @property
    def mass_per_length(self) -> float:
        return self.rho * self.A


@dataclass(frozen=True)
class RailpadParams:
    """Railpad spring-damper between a rail node and its sleeper: k (N/m), d (N s/m)."""

    k: float = 180e6
    d: float = 28e3

    def __post_init__(self) -> None:
        _positive("model.railpad.k", self.k)
        _non_negative("model.railpad.d", self.d)


@dataclass(frozen=True)
class SleeperParams:
    """Sleepers: lumped mass (kg), spacing L_s (m), counts in the three zones."""

    KINDS: ClassVar[dict[str, str]] = {"n_start": "int", "n_coupling": "int", "n_end": "int"}
    mass: float = 90.84
    spacing: float = 0.6
    n_start: int = 10
    n_coupling: int = 81
    n_end: int = 10

    def __post_init__(self) -> None:
        _positive("model.sleeper.mass", self.mass)
        _positive("model.sleeper.spacing", self.spacing)
        _int_range("model.sleeper.n_start", self.n_start, *ZONE_SLEEPERS)
        _int_range("model.sleeper.n_end", self.n_end, *ZONE_SLEEPERS)
        # At least one coupling sleeper: otherwise there is nothing to co-simulate.
        _int_range("model.sleeper.n_coupling", self.n_coupling, 1, ZONE_SLEEPERS[1])
        if self.count < 2:
            raise InvalidArgument(
                "model.sleeper.n_coupling",
                "the track needs at least 2 sleepers in all (one rail bay); "
                f"got n_start + n_coupling + n_end = {self.count}",
            )

    @property
    def count(self) -> int:
        return self.n_start + self.n_coupling + self.n_end

    def positions(self) -> np.ndarray:
        """x of every sleeper (m): coupling sleeper i at (i - (n_c - 1)/2) * L_s."""
        k = np.arange(self.count, dtype=np.float64)
        return (k - self.n_start - 0.5 * (self.n_coupling - 1)) * self.spacing


@dataclass(frozen=True)
class BallastParams:
    """Ballast spring-damper between each sleeper and the ground: k (N/m), d (N s/m)."""

    k: float = 25.5e6
    d: float = 40e3

    def __post_init__(self) -> None:
        _positive("model.ballast.k", self.k)
        _non_negative("model.ballast.d", self.d)


@dataclass(frozen=True)
class IntegratorParams:
    """Newmark (beta = 1/4, gamma = 1/2) with an adaptive microstep h = H / 2^m.

    ``tolerance`` (m): bound on the estimated local displacement error of one
    microstep, e = h^2/12 * |a_{n+1} - a_n| (Zienkiewicz & Xie 1991, for
    beta = 1/4), in the max norm over all DOFs with rotations scaled by the
    rail element length. The level m runs over [min_halvings, max_halvings];
    a step that needs more than max_halvings fails. ``adaptive = False``
    fixes h = H / 2^min_halvings. The contact equation is solved by Newton
    to a relative change of ``newton_tolerance`` in the compression, at most
    ``newton_max_iterations`` iterations.

    ``max_microsteps`` bounds the microsteps one macro step may try, accepted and rejected
    together: the adaptive stepping stops there and the step fails (SOLVER_FAILURE, the
    state as before the step), so that no step, whatever H, holds the solver for long.
    The default, 2^16, is never reached with ``max_halvings`` <= 15 (a step tries at most
    2^(m+1) + m microsteps: 2^m accepted, each rejection one level finer and each
    coarsening one level up); the fixed stepping of ``adaptive = False`` takes
    2^min_halvings, which must not exceed it.
    """

    KINDS: ClassVar[dict[str, str]] = {
        "max_halvings": "int",
        "min_halvings": "int",
        "newton_max_iterations": "int",
        "adaptive": "bool",
        "max_microsteps": "int",
    }
    tolerance: float = 1e-8
    max_halvings: int = 14
    min_halvings: int = 0
    adaptive: bool = True
    newton_tolerance: float = 1e-12
    newton_max_iterations: int = 50
    max_microsteps: int = 1 << 16

    def __post_init__(self) -> None:
        _positive("model.integrator.tolerance", self.tolerance)
        _int_range("model.integrator.max_halvings", self.max_halvings, *HALVINGS)
        _int_range("model.integrator.min_halvings", self.min_halvings, 0, self.max_halvings)
        if not 0.0 < self.newton_tolerance < NEWTON_TOLERANCE_MAX:
            raise InvalidArgument(
                "model.integrator.newton_tolerance",
                f"must be in (0, {NEWTON_TOLERANCE_MAX:g}), got {self.newton_tolerance!r}",
            )
        _int_range("model.integrator.newton_max_iterations", self.newton_max_iterations,
                   *NEWTON_ITERATIONS)
        _int_range("model.integrator.max_microsteps", self.max_microsteps, 1, MICROSTEPS_MAX)
        if 1 << self.min_halvings > self.max_microsteps:
            raise InvalidArgument(
                "model.integrator.min_halvings",
                f"a macro step takes at least 2^{self.min_halvings} microsteps, more than "
                f"model.integrator.max_microsteps = {self.max_microsteps}")


@dataclass(frozen=True)
class ProfileParams:
    """Rail vertical profile (irregularity) r(x), m, positive upward.

    Samples ``x`` (strictly increasing, m) and ``r`` (m); r(x) between them is
    the not-a-knot cubic spline, outside them the end value is held. A raised
    rail head (r > 0) compresses the contact: delta = w(x) + r(x) - z_v.
    """

    x: tuple[float, ...]
    r: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.x) < 2:
            raise InvalidArgument("model.profile.x", "needs at least 2 samples")
        if len(self.x) != len(self.r):
            raise InvalidArgument(
                "model.profile.r", f"needs as many samples as x ({len(self.x)}), got {len(self.r)}"
            )
        if not np.all(np.diff(np.asarray(self.x)) > 0.0):
            raise InvalidArgument("model.profile.x", "must be strictly increasing")

    @classmethod
    def from_mapping(cls, mapping: Any, path: str = "model.profile") -> ProfileParams:
        if not isinstance(mapping, Mapping):
            raise InvalidArgument(path, f"must be a map {{x: [...], r: [...]}}, got {mapping!r}")
        for key in mapping:
            if key not in ("x", "r"):
                raise InvalidArgument(f"{path}.{key}", "unknown parameter; known: ['r', 'x']")
        out = {}
        for key in ("x", "r"):
            if key not in mapping:
                raise InvalidArgument(f"{path}.{key}", "missing")
            seq = mapping[key]
            if isinstance(seq, np.ndarray):
                seq = seq.tolist()
            if not isinstance(seq, list | tuple):
                raise InvalidArgument(f"{path}.{key}", f"must be a list of numbers, got {seq!r}")
            out[key] = tuple(_number(f"{path}.{key}[{i}]", v) for i, v in enumerate(seq))
        return cls(**out)


@dataclass(frozen=True)
class UnevennessParams:
    """Random vertical rail unevenness from a standard PSD (:mod:`.unevenness`).

    ``spectrum`` "iso8608" (``class`` "A".."H") or "fra" (``class`` 1..6); ``seed``
    (integer >= 0) of numpy's PCG64 generator; the wavelength band
    [``wavelength_min``, ``wavelength_max``] (m); ``dx`` (m) the sample spacing, at
    most wavelength_min / 6, default wavelength_min / 8.
    """

    spectrum: str
    klass: str | int
    seed: int
    wavelength_min: float
    wavelength_max: float
    dx: float

    KEYS: ClassVar[tuple[str, ...]] = ("spectrum", "class", "seed", "wavelength_min",
                                       "wavelength_max", "dx")

    def __post_init__(self) -> None:
        p = "model.unevenness"
        if self.spectrum not in SPECTRA:
            raise InvalidArgument(f"{p}.spectrum",
                                  f"must be one of {list(SPECTRA)}, got {self.spectrum!r}")
        if self.spectrum == "iso8608" and self.klass not in ISO8608_CLASSES:
            raise InvalidArgument(f"{p}.class", "an ISO 8608 class must be one of "
                                  f"{list(ISO8608_CLASSES)}, got {self.klass!r}")
        if self.spectrum == "fra" and not (
                isinstance(self.klass, int) and not isinstance(self.klass, bool)
                and FRA_CLASSES[0] <= self.klass <= FRA_CLASSES[1]):
            raise InvalidArgument(f"{p}.class", "an FRA track class must be an integer in "
                                  f"[{FRA_CLASSES[0]}, {FRA_CLASSES[1]}], got {self.klass!r}")
        _int_range(f"{p}.seed", self.seed, 0, (1 << 63) - 1)
        _positive(f"{p}.wavelength_min", self.wavelength_min)
        if not self.wavelength_max > self.wavelength_min:
            raise InvalidArgument(f"{p}.wavelength_max", "must be > wavelength_min "
                                  f"({self.wavelength_min!r} m), got {self.wavelength_max!r}")
        _positive(f"{p}.dx", self.dx)
        limit = self.wavelength_min / SAMPLES_PER_WAVELENGTH
        if self.dx > limit:
            raise InvalidArgument(f"{p}.dx", f"too coarse for wavelength_min: must be <= "
                                  f"wavelength_min / {SAMPLES_PER_WAVELENGTH} = {limit:g} m, "
                                  f"got {self.dx!r}")

    @classmethod
    def from_mapping(cls, mapping: Any, path: str = "model.unevenness") -> UnevennessParams:
        if not isinstance(mapping, Mapping):
            raise InvalidArgument(path, f"must be a map, got {type(mapping).__name__}")
        for key in mapping:
            if key not in cls.KEYS:
                raise InvalidArgument(f"{path}.{key}",
                                      f"unknown parameter; known: {sorted(cls.KEYS)}")
        for key in ("spectrum", "class", "seed", "wavelength_min", "wavelength_max"):
            if key not in mapping:
                raise InvalidArgument(f"{path}.{key}", "missing")
        spectrum = mapping["spectrum"]
        if not isinstance(spectrum, str):
            raise InvalidArgument(f"{path}.spectrum", f"must be a string, got {spectrum!r}")
        klass = mapping["class"]
        if isinstance(klass, np.integer):
            klass = int(klass)
        if isinstance(klass, bool) or not isinstance(klass, str | int):
            raise InvalidArgument(f"{path}.class",
                                  f"must be a string (ISO 8608) or an integer (FRA), got {klass!r}")
        lmin = _number(f"{path}.wavelength_min", mapping["wavelength_min"])
        dx = mapping.get("dx")
        return cls(spectrum=spectrum, klass=klass,
                   seed=_integer(f"{path}.seed", mapping["seed"]), wavelength_min=lmin,
                   wavelength_max=_number(f"{path}.wavelength_max", mapping["wavelength_max"]),
                   dx=lmin / 8.0 if dx is None else _number(f"{path}.dx", dx))

    def to_mapping(self) -> dict[str, Any]:
        return {"spectrum": self.spectrum, "class": self.klass, "seed": self.seed,
                "wavelength_min": self.wavelength_min, "wavelength_max": self.wavelength_max,
                "dx": self.dx}


@dataclass(frozen=True)
class DefectParams:
    """One local rail defect (:mod:`.defects`): ``kind`` "joint_dip", a dip of ``depth``
    (m, > 0, downward) over ``length`` (m, > 0) centred at ``x`` (m); the whole dip must
    lie on the rail (checked by :class:`VehicleParams`)."""

    KINDS: ClassVar[dict[str, str]] = {"kind": "str"}
    kind: str = ""
    x: float = math.nan
    depth: float = math.nan
    length: float = math.nan

    def __post_init__(self) -> None:
        if self.kind not in DEFECT_KINDS:
            raise InvalidArgument(f"{self.path}.kind",
                                  f"must be one of {list(DEFECT_KINDS)}, got {self.kind!r}")
        _positive(f"{self.path}.depth", self.depth)
        _positive(f"{self.path}.length", self.length)

    path: str = "model.defects"

    @classmethod
    def from_mapping(cls, mapping: Any, path: str) -> DefectParams:
        if not isinstance(mapping, Mapping):
            raise InvalidArgument(path, f"must be a map, got {type(mapping).__name__}")
        known = ("kind", "x", "depth", "length")
        for key in mapping:
            if key not in known:
                raise InvalidArgument(f"{path}.{key}", f"unknown parameter; known: {sorted(known)}")
        for key in known:
            if key not in mapping:
                raise InvalidArgument(f"{path}.{key}", "missing")
        kind = mapping["kind"]
        if not isinstance(kind, str):
            raise InvalidArgument(f"{path}.kind", f"must be a string, got {kind!r}")
        return cls(kind=kind, x=_number(f"{path}.x", mapping["x"]),
                   depth=_number(f"{path}.depth", mapping["depth"]),
                   length=_number(f"{path}.length", mapping["length"]), path=path)

    def to_mapping(self) -> dict[str, Any]:
        return {"kind": self.kind, "x": self.x, "depth": self.depth, "length": self.length}


@dataclass(frozen=True)
class VehicleParams:
    """The whole upper subsystem. Build from a configure ``model`` map with
    :meth:`from_mapping`; :meth:`to_mapping` gives it back in wire form."""

    wheelset: WheelsetParams = field(default_factory=WheelsetParams)
    contact: ContactParams = field(default_factory=ContactParams)
    rail: RailParams = field(default_factory=RailParams)
    railpad: RailpadParams = field(default_factory=RailpadParams)
    sleeper: SleeperParams = field(default_factory=SleeperParams)
    ballast: BallastParams = field(default_factory=BallastParams)
    integrator: IntegratorParams = field(default_factory=IntegratorParams)
    gravity: float = 9.81
    profile: ProfileParams | None = None
    unevenness: UnevennessParams | None = None
    defects: tuple[DefectParams, ...] = ()

    SECTIONS: ClassVar[dict[str, type]] = {
        "wheelset": WheelsetParams,
        "contact": ContactParams,
        "rail": RailParams,
        "railpad": RailpadParams,
        "sleeper": SleeperParams,
        "ballast": BallastParams,
        "integrator": IntegratorParams,
    }

    def __post_init__(self) -> None:
        _non_negative("model.gravity", self.gravity)
        self._check_size()
        self._check_scales()
        x_lo, x_hi = self.rail_extent
        x0 = self.wheelset.x0
        if x0 is not None and not x_lo <= x0 <= x_hi:
            raise InvalidArgument(
                "model.wheelset.x0",
                f"wheel start must lie on the rail, allowed range [{x_lo:g}, {x_hi:g}] m, "
                f"got {x0!r}",
            )
        for d in self.defects:
            if not (x_lo <= d.x - 0.5 * d.length and d.x + 0.5 * d.length <= x_hi):
                raise InvalidArgument(
                    f"{d.path}.x", f"the defect [x - length/2, x + length/2] = "
                    f"[{d.x - 0.5 * d.length:g}, {d.x + 0.5 * d.length:g}] m must lie on the "
                    f"rail, [{x_lo:g}, {x_hi:g}] m")
        if self.unevenness is not None:
            n = math.ceil(max(x_hi - x_lo, 8.0 * self.unevenness.wavelength_max)
                          / self.unevenness.dx) + 1
            if n > MAX_PROFILE_SAMPLES:
                raise InvalidArgument(
                    "model.unevenness.dx", f"the unevenness grid would take {n} samples, more "
                    f"than {MAX_PROFILE_SAMPLES} (its length is the larger of the rail and 8 "
                    "wavelength_max)")

    def _check_size(self) -> None:
        """The DOF count against :data:`MAX_DOF`, in closed form, before anything is
        assembled; refused at the largest sleeper zone (at most 64 elements per bay, only
        thousands of sleepers reach the bound)."""
        if self.n_dof <= MAX_DOF:
            return
        s = self.sleeper
        zones = {"n_start": s.n_start, "n_coupling": s.n_coupling, "n_end": s.n_end}
        key = "model.sleeper." + max(zones, key=lambda k: zones[k])
        raise InvalidArgument(
            key, f"{s.count} sleepers at {self.rail.elements_per_bay} elements per bay make "
            f"{self.n_dof} DOF, more than the {MAX_DOF} this vehicle takes (about "
            f"{memory_estimate(self) / 1e9:.3g} GB)", dofs=self.n_dof, max_dofs=MAX_DOF)

    def _check_scales(self) -> None:
        """Every coefficient of the rail's element matrices a normal double (closed form):
        E I / L^3 ... rho A L^3 overflow or vanish for an element length L or a beam
        property many orders of magnitude off (a spacing of 1e300 m, E = 1e300 Pa), and
        the assembly (L**3 raises) or the mass matrix's factorisation would fail on them.
        Named at the input furthest from its default in orders of magnitude."""
        r, L = self.rail, self.sleeper.spacing / self.rail.elements_per_bay
        with np.errstate(over="ignore", under="ignore", divide="ignore"):
            cube = np.float64(L) ** 3
            ei, rho_a = np.float64(r.E) * r.I, np.float64(r.rho) * r.A
            terms = (cube, ei, rho_a, 12.0 * ei / cube, 4.0 * ei / L, 156.0 / 420.0 * rho_a * L,
                     4.0 / 420.0 * rho_a * cube)
        if all(np.isfinite(v) and v >= np.finfo(np.float64).tiny for v in terms):
            return
        given = {"model.sleeper.spacing": (self.sleeper.spacing, SleeperParams().spacing),
                 **{f"model.rail.{k}": (getattr(r, k), getattr(RailParams(), k))
                    for k in ("E", "I", "rho", "A")}}
        key = max(given, key=lambda k: abs(math.log10(given[k][0] / given[k][1])))
        raise InvalidArgument(
            key, f"the rail's element matrices leave double precision (element length "
            f"{L:.6g} m, E I = {float(ei):.6g} N m^2, rho A = {float(rho_a):.6g} kg/m): "
            f"{key} = {given[key][0]!r} is {abs(math.log10(given[key][0] / given[key][1])):.0f} "
            "orders of magnitude off its default")

    # ---- derived geometry ----

    @property
    def rail_extent(self) -> tuple[float, float]:
        """x of the rail's two ends (m): the first and the last sleeper."""
        s = self.sleeper
        first = -(s.n_start + 0.5 * (s.n_coupling - 1)) * s.spacing
        return first, first + (s.count - 1) * s.spacing

    @property
    def start_position(self) -> float:
        """The wheel's position at t0 (m): ``wheelset.x0`` or its default."""
        if self.wheelset.x0 is not None:
            return self.wheelset.x0
        lo, hi = self.rail_extent
        return lo + min(1.0, 0.5 * (hi - lo))

    @property
    def coupling_positions(self) -> np.ndarray:
        """x of the coupling-zone sleepers (m): the coupling points, in sleeper order."""
        s = self.sleeper
        return s.positions()[s.n_start : s.n_start + s.n_coupling]

    @property
    def n_dof(self) -> int:
        """DOF count of the assembled model (:mod:`.track`): w and theta at every rail
        node, one per sleeper, the wheel."""
        s = self.sleeper
        return 2 * (self.rail.elements_per_bay * (s.count - 1) + 1) + s.count + 1

    @property
    def static_wheel_load(self) -> float:
        """P = m_v * g (N)."""
        return self.wheelset.mass * self.gravity

    # ---- wire form ----

    @classmethod
    def from_mapping(cls, model: Any, prefix: str = "model") -> VehicleParams:
        """Validate a configure ``model`` map; errors name the field (``model.rail.E``)."""
        if not isinstance(model, Mapping):
            raise InvalidArgument(prefix, f"must be a map, got {type(model).__name__}")
        known = [*cls.SECTIONS, "gravity", "profile", "unevenness", "defects"]
        kw: dict[str, Any] = {}
        for key, value in model.items():
            if key in cls.SECTIONS:
                kw[key] = _section(cls.SECTIONS[key], value, f"{prefix}.{key}")
            elif key == "gravity":
                kw[key] = _number(f"{prefix}.gravity", value)
            elif key == "profile":
                kw[key] = None if value is None else ProfileParams.from_mapping(value)
            elif key == "unevenness":
                kw[key] = None if value is None else UnevennessParams.from_mapping(value)
            elif key == "defects":
                if isinstance(value, np.ndarray | str) or not isinstance(value, list | tuple):
                    raise InvalidArgument(f"{prefix}.defects",
                                          f"must be a list of maps, got {value!r}")
                kw[key] = tuple(DefectParams.from_mapping(v, f"{prefix}.defects[{i}]")
                                for i, v in enumerate(value))
            else:
                raise InvalidArgument(f"{prefix}.{key}", f"unknown section; known: {known}")
        return cls(**kw)

    def to_mapping(self) -> dict[str, Any]:
        """The configure ``model`` map for these parameters (msgpack-friendly)."""
        out: dict[str, Any] = {name: _as_mapping(getattr(self, name)) for name in self.SECTIONS}
        out["gravity"] = self.gravity
        if self.profile is not None:
            out["profile"] = {"x": list(self.profile.x), "r": list(self.profile.r)}
        if self.unevenness is not None:
            out["unevenness"] = self.unevenness.to_mapping()
        if self.defects:
            out["defects"] = [d.to_mapping() for d in self.defects]
        return out
