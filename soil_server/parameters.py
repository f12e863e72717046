"""Soil-model parameters: frozen dataclasses parsed once from the configure mapping.

The configure ``model`` mapping of the soil server (SI units)::

    {"material":   {"E", "nu", "rho", "beta"} or a preset name ("soft", "medium", "hard"),
     "mesh":       {"element_size", "f_max", "elements_per_wavelength", "margin_x",
                    "half_width", "depth", "x_symmetry", "boundary", "memory_limit"},
     "track":      {"n_coupling", "spacing", "footprint": {"length_x", "width_y"}},
     "ballast":    {"k", "d"},
     "receivers":  {"distances", "x", "sample_every"},
     "integrator": {"kind": "explicit" | "hht", "safety", "alpha", "dt",
                    "linear_solver", "max_velocity"},
     "snapshots":  {"every", "directory"}}

Every key is optional (defaults beside each class: the paper's Table 2/3 values
and a mesh that lets PPV be read out to 20 m from the track); unknown keys are
refused by name. Material presets are the paper's Table 3 soils.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from railcosim.protocol.errors import InvalidArgument

__all__ = [
    "PRESETS",
    "BallastParameters",
    "Footprint",
    "IntegratorParameters",
    "Material",
    "MeshParameters",
    "ReceiverParameters",
    "SnapshotParameters",
    "SoilParameters",
    "TrackParameters",
]


@dataclass(frozen=True)
class Material:
    """Homogeneous isotropic linear elastic soil with stiffness-proportional damping C = beta*K.

    Defaults: the paper's medium soil (Table 3): E = 155 MPa, nu = 0.25,
    rho = 1540 kg/m^3, beta = 0.0004 s.
    """

    E: float = 155e6
    nu: float = 0.25
    rho: float = 1540.0
    beta: float = 4e-4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.E) and self.E > 0.0):
            raise InvalidArgument(
                "model.material.E", f"Young's modulus must be > 0 Pa, got {self.E!r}"
            )
        if not (math.isfinite(self.nu) and -1.0 < self.nu < 0.5):
            raise InvalidArgument(
                "model.material.nu", f"Poisson's ratio must be in (-1, 0.5), got {self.nu!r}"
            )
        if not (math.isfinite(self.rho) and self.rho > 0.0):
            raise InvalidArgument(
                "model.material.rho", f"density must be > 0 kg/m^3, got {self.rho!r}"
            )
        if not (math.isfinite(self.beta) and self.beta >= 0.0):
            raise InvalidArgument(
                "model.material.beta", f"stiffness damping must be >= 0 s, got {self.beta!r}"
            )

    @property
    def mu(self) -> float:
        """Shear modulus mu = E / (2 (1 + nu))."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def lam(self) -> float:
        """Lame's first parameter lambda = E nu / ((1 + nu)(1 - 2 nu))."""
        return self.E * self.nu / ((1.0 + self.nu) * (1.0 - 2.0 * self.nu))

    @property
    def c_s(self) -> float:
        """Shear-wave speed sqrt(mu / rho)."""
        return math.sqrt(self.mu / self.rho)

    @property
    def c_p(self) -> float:
        """Compression-wave speed sqrt((lambda + 2 mu) / rho)."""
        return math.sqrt((self.lam + 2.0 * self.mu) / self.rho)


#: The paper's Table 3 soils (named presets for ``model.material``).
PRESETS: dict[str, Material] = {
    "soft": Material(E=10e6),
    "medium": Material(E=155e6),
    "hard": Material(E=750e6),
}

#: Far faces and bottom: Lysmer-Kuhlemeyer dashpots, traction-free, or clamped.
BOUNDARY_KINDS = ("absorbing", "free", "fixed")

#: Default element size when neither ``element_size`` nor ``f_max`` is given (m):
#: half the sleeper spacing, so every sleeper centre is a node.
DEFAULT_ELEMENT_SIZE = 0.3


@dataclass(frozen=True)
class MeshParameters:
    """Structured box of 8-node hexahedra under the track (half model y >= 0).

    Box: x from the first coupling sleeper minus ``margin_x`` to the last plus
    ``margin_x`` (or from 0 when ``x_symmetry``: a quarter model with x = 0 a
    symmetry plane, used by the Lamb tests), y in [0, ``half_width``], z in
    [-``depth``, 0]. Element size h: ``element_size`` when given (a number, or
    [hx, hy, hz]); otherwise from ``f_max`` by the elements-per-wavelength rule
    h = c_s / (elements_per_wavelength * f_max) (10 elements per shear wavelength
    keeps the phase error of trilinear lumped-mass elements near 1 %), rounded
    down so that the sleeper spacing is a whole number of elements; otherwise
    ``DEFAULT_ELEMENT_SIZE``. The defaults (x margin 6 m, half-width 24 m,
    depth 15 m, h = 0.3 m) read PPV out to 20 m with 4 m to the absorbing face.
    ``memory_limit`` (bytes) caps the allocation; default 80 % of the free memory.

    Grading in depth (off by default): with ``grade_below`` = d (m), the element
    layers keep the thickness hz down to depth d, then each layer is
    ``grade_ratio`` (default 1.2) times thicker than the one above, up to about
    ``grade_max`` (m; default 4 hz), the graded layers scaled so that the box keeps the depth
    of the uniform one (the bottom boundary does not move). Waves that matter at the surface
    (Rayleigh waves, whose motion decays within about one wavelength of it)
    stay on the fine layers, and the box needs fewer DOF for the same depth;
    x and y stay uniform (the moving load and the footprints need the grid).
    The explicit microstep is set by the finest element, so it does not change.
    """

    element_size: float | tuple[float, float, float] | None = None
    f_max: float | None = None
    elements_per_wavelength: float = 10.0
    margin_x: float = 6.0
    half_width: float = 24.0
    depth: float = 15.0
    x_symmetry: bool = False
    boundary: str = "absorbing"
    memory_limit: float | None = None
    grade_below: float | None = None
    grade_ratio: float | None = None  # 1.2 when grading
    grade_max: float | None = None

    def __post_init__(self) -> None:
        h = self.element_size
        if h is not None:
            hs = (h, h, h) if isinstance(h, int | float) else tuple(h)
            if len(hs) != 3 or not all(
                isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in hs
            ):
                raise InvalidArgument(
                    "model.mesh.element_size", f"must be > 0 m (one number or three), got {h!r}"
                )
            object.__setattr__(self, "element_size", tuple(float(v) for v in hs))
        _positive("model.mesh.f_max", self.f_max, allow_none=True)
        _positive("model.mesh.elements_per_wavelength", self.elements_per_wavelength)
        _positive("model.mesh.half_width", self.half_width)
        _positive("model.mesh.depth", self.depth)
        if not (math.isfinite(self.margin_x) and self.margin_x >= 0.0):
            raise InvalidArgument("model.mesh.margin_x", f"must be >= 0 m, got {self.margin_x!r}")
        if self.boundary not in BOUNDARY_KINDS:
            raise InvalidArgument(
                "model.mesh.boundary",
                f"must be one of {list(BOUNDARY_KINDS)}, got {self.boundary!r}",
            )
        _positive("model.mesh.memory_limit", self.memory_limit, allow_none=True)
        _positive("model.mesh.grade_below", self.grade_below, allow_none=True)
        _positive("model.mesh.grade_max", self.grade_max, allow_none=True)
        for key in ("grade_ratio", "grade_max"):
            if self.grade_below is None and getattr(self, key) is not None:
                raise InvalidArgument(
                    f"model.mesh.{key}", "has no effect without model.mesh.grade_below (the "
                    "depth below which the layers grow); set it or drop this key")
        r = 1.2 if self.grade_ratio is None else self.grade_ratio
        if isinstance(r, bool) or not (
                isinstance(r, int | float) and math.isfinite(r) and 1.0 < r <= 2.0):
            raise InvalidArgument(
                "model.mesh.grade_ratio",
                f"must be a number in (1, 2] (thickness ratio of successive layers), got {r!r}")
        if self.grade_below is not None and self.grade_below >= self.depth:
            raise InvalidArgument(
                "model.mesh.grade_below",
                f"must be less than model.mesh.depth = {self.depth} m, got {self.grade_below!r}")


@dataclass(frozen=True)
class Footprint:
    """Half-sleeper footprint of one rigid surface: x in [x_i - length_x/2, x_i + length_x/2],
    y in [0, width_y] (the half model's share of a 2.6 m sleeper, 0.3 m wide)."""

    length_x: float = 0.3
    width_y: float = 1.3

    def __post_init__(self) -> None:
        _positive("model.track.footprint.length_x", self.length_x)
        _positive("model.track.footprint.width_y", self.width_y)


@dataclass(frozen=True)
class TrackParameters:
    """Coupling-zone sleepers (paper Table 1): n_c = 81 at L_s = 0.6 m.

    Sleeper i sits at x_i = (i - (n_c-1)/2) L_s.
    """

    n_coupling: int = 81
    spacing: float = 0.6
    footprint: Footprint = field(default_factory=Footprint)

    def __post_init__(self) -> None:
        if not (isinstance(self.n_coupling, int) and self.n_coupling >= 1):
            raise InvalidArgument(
                "model.track.n_coupling", f"must be an integer >= 1, got {self.n_coupling!r}"
            )
        _positive("model.track.spacing", self.spacing)

    def sleeper_positions(self) -> list[float]:
        n = self.n_coupling
        return [(i - (n - 1) / 2.0) * self.spacing for i in range(n)]


@dataclass(frozen=True)
class BallastParameters:
    """The soil's own copy of the ballast element in X-X (paper Table 2)."""

    k: float = 25.5e6
    d: float = 40e3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.k) and self.k >= 0.0):
            raise InvalidArgument("model.ballast.k", f"must be >= 0 N/m, got {self.k!r}")
        if not (math.isfinite(self.d) and self.d >= 0.0):
            raise InvalidArgument("model.ballast.d", f"must be >= 0 Ns/m, got {self.d!r}")


@dataclass(frozen=True)
class ReceiverParameters:
    """Surface receivers at (x, d, 0) for each distance d from the track centre line,
    plus the point under the mid-track sleeper; velocities sampled every
    ``sample_every`` microsteps."""

    distances: tuple[float, ...] = tuple(float(d) for d in range(21))
    x: float = 0.0
    sample_every: int = 1

    def __post_init__(self) -> None:
        try:
            ds = tuple(float(d) for d in self.distances)
        except (TypeError, ValueError) as exc:
            raise InvalidArgument("model.receivers.distances", f"must be numbers: {exc}") from exc
        if not all(math.isfinite(d) and d >= 0.0 for d in ds):
            raise InvalidArgument("model.receivers.distances", f"must be >= 0 m, got {ds!r}")
        object.__setattr__(self, "distances", ds)
        if not math.isfinite(self.x):
            raise InvalidArgument("model.receivers.x", f"must be finite, got {self.x!r}")
        if not (isinstance(self.sample_every, int) and self.sample_every >= 1):
            raise InvalidArgument(
                "model.receivers.sample_every",
                f"must be an integer >= 1, got {self.sample_every!r}",
            )


INTEGRATOR_KINDS = ("explicit", "hht")
LINEAR_SOLVERS = ("auto", "pardiso", "superlu")


@dataclass(frozen=True)
class IntegratorParameters:
    """Time integration.

    ``explicit``: central differences, lumped mass, stable microstep
    safety * 2/omega_max * (sqrt(1 + xi^2) - xi). ``hht``: HHT-alpha with
    ``alpha`` in [-1/3, 0] (ABAQUS/Standard default -0.05), constant microstep
    ``dt`` (default: 20 steps per period of the mesh's achievable frequency),
    effective matrix factorised once by ``linear_solver``. A velocity above
    ``max_velocity`` (m/s) anywhere is reported as a divergence.
    """

    kind: str = "explicit"
    safety: float = 0.9
    alpha: float = -0.05
    dt: float | None = None
    linear_solver: str = "auto"
    max_velocity: float = 100.0

    def __post_init__(self) -> None:
        if self.kind not in INTEGRATOR_KINDS:
            raise InvalidArgument(
                "model.integrator.kind",
                f"must be one of {list(INTEGRATOR_KINDS)}, got {self.kind!r}",
            )
        if not (math.isfinite(self.safety) and 0.0 < self.safety <= 1.0):
            raise InvalidArgument(
                "model.integrator.safety", f"must be in (0, 1], got {self.safety!r}"
            )
        if not (math.isfinite(self.alpha) and -1.0 / 3.0 <= self.alpha <= 0.0):
            raise InvalidArgument(
                "model.integrator.alpha", f"must be in [-1/3, 0], got {self.alpha!r}"
            )
        _positive("model.integrator.dt", self.dt, allow_none=True)
        if self.linear_solver not in LINEAR_SOLVERS:
            raise InvalidArgument(
                "model.integrator.linear_solver",
                f"must be one of {list(LINEAR_SOLVERS)}, got {self.linear_solver!r}",
            )
        _positive("model.integrator.max_velocity", self.max_velocity)


@dataclass(frozen=True)
class SnapshotParameters:
    """Surface velocity snapshots for ParaView every ``every`` macro steps (0 = off)."""

    every: int = 0
    directory: str = "soil_snapshots"

    def __post_init__(self) -> None:
        if not (isinstance(self.every, int) and self.every >= 0):
            raise InvalidArgument(
                "model.snapshots.every", f"must be an integer >= 0, got {self.every!r}"
            )


@dataclass(frozen=True)
class SoilParameters:
    """Everything the soil server needs, parsed from configure's ``model`` mapping."""

    material: Material = field(default_factory=Material)
    mesh: MeshParameters = field(default_factory=MeshParameters)
    track: TrackParameters = field(default_factory=TrackParameters)
    ballast: BallastParameters = field(default_factory=BallastParameters)
    receivers: ReceiverParameters = field(default_factory=ReceiverParameters)
    integrator: IntegratorParameters = field(default_factory=IntegratorParameters)
    snapshots: SnapshotParameters = field(default_factory=SnapshotParameters)

    @classmethod
    def from_mapping(cls, model: Mapping[str, Any] | None) -> SoilParameters:
        """Parse the configure ``model`` mapping; unknown keys are refused by name."""
        model = _as_mapping("model", model if model is not None else {})
        _reject_unknown("model", model, {f.name for f in fields(cls)})
        kw: dict[str, Any] = {}
        if "material" in model:
            mat = model["material"]
            if isinstance(mat, str):
                if mat not in PRESETS:
                    raise InvalidArgument(
                        "model.material", f"unknown preset {mat!r}; presets: {sorted(PRESETS)}"
                    )
                kw["material"] = PRESETS[mat]
            else:
                kw["material"] = _build(Material, mat, "model.material")
        if "mesh" in model:
            kw["mesh"] = _build(MeshParameters, model["mesh"], "model.mesh")
        if "track" in model:
            track = dict(_as_mapping("model.track", model["track"]))
            if "footprint" in track:
                track["footprint"] = _build(Footprint, track["footprint"], "model.track.footprint")
            kw["track"] = _build(TrackParameters, track, "model.track")
        for name, klass in (
            ("ballast", BallastParameters),
            ("receivers", ReceiverParameters),
            ("integrator", IntegratorParameters),
            ("snapshots", SnapshotParameters),
        ):
            if name in model:
                kw[name] = _build(klass, model[name], f"model.{name}")
        return cls(**kw)


# ---- helpers ----------------------------------------------------------------------


def _positive(name: str, value: float | None, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not (
            isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
        raise InvalidArgument(name, f"must be a number > 0, got {value!r}")


def _as_mapping(path: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise InvalidArgument(path, f"must be a mapping, got {type(value).__name__}")
    return value


def _reject_unknown(path: str, mapping: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(str(k) for k in mapping if k not in known)
    if unknown:
        raise InvalidArgument(
            f"{path}.{unknown[0]}", f"unknown key(s) {unknown}; known: {sorted(known)}"
        )


def _build(klass: type, value: Any, path: str) -> Any:
    """``klass(**value)`` with unknown keys refused by name and type errors named."""
    mapping = _as_mapping(path, value)
    known = {f.name for f in fields(klass)}
    _reject_unknown(path, mapping, known)
    kw = {}
    for f in fields(klass):
        if f.name not in mapping:
            continue
        v = mapping[f.name]
        if isinstance(v, list):
            v = tuple(v)
        default = getattr(klass(), f.name) if f.name != "footprint" else None
        # Coerce ints given for float fields; refuse wrong kinds with the dotted name.
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise InvalidArgument(f"{path}.{f.name}", f"must be true or false, got {v!r}")
        elif isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        elif isinstance(default, int) and isinstance(v, float) and v.is_integer():
            v = int(v)
        if isinstance(default, str) and not isinstance(v, str):
            raise InvalidArgument(f"{path}.{f.name}", f"must be a string, got {v!r}")
        kw[f.name] = v
    try:
        return klass(**kw)
    except InvalidArgument:
        raise
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(path, f"invalid value: {exc}") from exc
