"""The configure ``model`` mapping of the OpenSees soil, parsed once into frozen dataclasses.

The schema is the one the railcosim master sends to any soil server (the
scenario's ``[soil]`` section with the coupling-zone track, the X-X ballast
copy and the receivers filled in), read here from its documentation, not
from the built-in soil's code::

    {"material":   {"E", "nu", "rho", "beta"} or a preset "soft" | "medium" | "hard",
     "mesh":       {"element_size", "f_max", "elements_per_wavelength", "margin_x",
                    "half_width", "depth", "x_symmetry", "boundary", "memory_limit"},
     "track":      {"n_coupling", "spacing", "footprint": {"length_x", "width_y"}},
     "ballast":    {"k", "d"},
     "receivers":  {"distances", "x", "sample_every"},
     "integrator": {"kind": "hht" | "explicit", "alpha", "dt", "linear_solver",
                    "safety", "max_velocity"},
     "snapshots":  {"every": 0, "directory"}}

Every key is optional; unknown keys are refused by name. This server
integrates implicitly (OpenSees' transient analysis): ``integrator.kind =
"explicit"`` (the built-in soil's central differences, which the shipped
scenarios name) runs HHT-alpha with a warning in configure's ``info``, or is
refused when the server was started with ``--refuse-explicit``;
``integrator.safety`` (the explicit stability factor) has no effect. Surface
snapshots (``snapshots.every > 0``) are refused: this server writes none.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from railcosim.protocol.errors import InvalidArgument, Unsupported

__all__ = [
    "LINEAR_SOLVERS",
    "PRESETS",
    "Ballast",
    "Footprint",
    "Integrator",
    "Material",
    "Mesh",
    "OpenSeesSoilParameters",
    "Receivers",
    "Track",
]


def _positive(name: str, value: Any, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not (
        isinstance(value, int | float) and math.isfinite(value) and value > 0.0
    ):
        raise InvalidArgument(name, f"must be a number > 0, got {value!r}")


def _non_negative(name: str, value: Any, unit: str) -> None:
    if isinstance(value, bool) or not (
        isinstance(value, int | float) and math.isfinite(value) and value >= 0.0
    ):
        raise InvalidArgument(name, f"must be >= 0 {unit}, got {value!r}")


@dataclass(frozen=True)
class Material:
    """Linear elastic isotropic soil, damping C = beta*K (paper Table 3; default: medium)."""

    E: float = 155e6
    nu: float = 0.25
    rho: float = 1540.0
    beta: float = 4e-4

    def __post_init__(self) -> None:
        _positive("model.material.E", self.E)
        if not (isinstance(self.nu, int | float) and -1.0 < self.nu < 0.5):
            raise InvalidArgument("model.material.nu", f"must be in (-1, 0.5), got {self.nu!r}")
        _positive("model.material.rho", self.rho)
        _non_negative("model.material.beta", self.beta, "s")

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

BOUNDARIES = ("absorbing", "free", "fixed")


@dataclass(frozen=True)
class Mesh:
    """The box under the coupling zone (y >= 0 half model); element size rule in
    :func:`examples.opensees_soil.geometry.element_size`."""

    element_size: float | tuple[float, float, float] | None = None
    f_max: float | None = None
    elements_per_wavelength: float = 10.0
    margin_x: float = 6.0
    half_width: float = 24.0
    depth: float = 15.0
    x_symmetry: bool = False
    boundary: str = "absorbing"
    memory_limit: float | None = None

    def __post_init__(self) -> None:
        h = self.element_size
        if h is not None:
            hs = (h, h, h) if isinstance(h, int | float) and not isinstance(h, bool) else h
            try:
                hs = tuple(hs)  # type: ignore[arg-type]
            except TypeError:
                hs = ()
            if len(hs) != 3 or any(
                isinstance(v, bool) or not isinstance(v, int | float) or not v > 0 for v in hs
            ):
                raise InvalidArgument(
                    "model.mesh.element_size", f"must be > 0 m (one number or three), got {h!r}"
                )
            object.__setattr__(self, "element_size", tuple(float(v) for v in hs))
        _positive("model.mesh.f_max", self.f_max, allow_none=True)
        _positive("model.mesh.elements_per_wavelength", self.elements_per_wavelength)
        _non_negative("model.mesh.margin_x", self.margin_x, "m")
        _positive("model.mesh.half_width", self.half_width)
        _positive("model.mesh.depth", self.depth)
        if not isinstance(self.x_symmetry, bool):
            raise InvalidArgument(
                "model.mesh.x_symmetry", f"must be true or false, got {self.x_symmetry!r}"
            )
        if self.boundary not in BOUNDARIES:
            raise InvalidArgument(
                "model.mesh.boundary", f"must be one of {list(BOUNDARIES)}, got {self.boundary!r}"
            )
        _positive("model.mesh.memory_limit", self.memory_limit, allow_none=True)


@dataclass(frozen=True)
class Footprint:
    """Half-sleeper footprint: x in [x_r - length_x/2, x_r + length_x/2], y in [0, width_y]."""

    length_x: float = 0.3
    width_y: float = 1.3

    def __post_init__(self) -> None:
        _positive("model.track.footprint.length_x", self.length_x)
        _positive("model.track.footprint.width_y", self.width_y)


@dataclass(frozen=True)
class Track:
    """Coupling sleepers: sleeper i at x_i = (i - (n_coupling - 1)/2) * spacing."""

    n_coupling: int = 81
    spacing: float = 0.6
    footprint: Footprint = field(default_factory=Footprint)

    def __post_init__(self) -> None:
        if isinstance(self.n_coupling, bool) or not (
            isinstance(self.n_coupling, int) and self.n_coupling >= 1
        ):
            raise InvalidArgument(
                "model.track.n_coupling", f"must be an integer >= 1, got {self.n_coupling!r}"
            )
        _positive("model.track.spacing", self.spacing)

    def positions(self) -> list[float]:
        n = self.n_coupling
        return [(i - (n - 1) / 2.0) * self.spacing for i in range(n)]


@dataclass(frozen=True)
class Ballast:
    """The soil's own ballast spring-damper in X-X (N/m, N s/m)."""

    k: float = 25.5e6
    d: float = 40e3

    def __post_init__(self) -> None:
        _non_negative("model.ballast.k", self.k, "N/m")
        _non_negative("model.ballast.d", self.d, "N s/m")


@dataclass(frozen=True)
class Receivers:
    """Surface points (x, d, 0) per distance d, plus the mid-sleeper centre point."""

    distances: tuple[float, ...] = tuple(float(d) for d in range(21))
    x: float = 0.0
    sample_every: int = 1

    def __post_init__(self) -> None:
        ds = self.distances
        if isinstance(ds, str) or not all(
            isinstance(d, int | float) and not isinstance(d, bool) and math.isfinite(d) and d >= 0
            for d in ds
        ):
            raise InvalidArgument(
                "model.receivers.distances", f"must be a list of numbers >= 0 m, got {ds!r}"
            )
        object.__setattr__(self, "distances", tuple(float(d) for d in ds))
        if isinstance(self.x, bool) or not (
            isinstance(self.x, int | float) and math.isfinite(self.x)
        ):
            raise InvalidArgument("model.receivers.x", f"must be a finite number, got {self.x!r}")
        if isinstance(self.sample_every, bool) or not (
            isinstance(self.sample_every, int) and self.sample_every >= 1
        ):
            raise InvalidArgument(
                "model.receivers.sample_every",
                f"must be an integer >= 1, got {self.sample_every!r}",
            )


#: ``integrator.linear_solver`` -> the OpenSees ``system`` command's arguments. "auto" is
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


#: "explicit" is the built-in soil's central differences: this server integrates implicitly,
#: so it runs HHT-alpha instead (with a warning) or refuses it (``explicit="refuse"``).
INTEGRATOR_KINDS = ("hht", "explicit")


@dataclass(frozen=True)
class Integrator:
    """HHT-alpha (alpha in [-1/3, 0]; 0 = Newmark average acceleration), constant microstep.

    ``alpha`` follows Hilber-Hughes-Taylor's sign (ABAQUS/Standard: -0.05);
    OpenSees writes the same method as ``integrator HHT (1 + alpha)``.
    ``dt``: the microstep aimed at (default 20 steps per period of the mesh's
    achievable frequency); each macro step H takes ceil(H/dt) equal microsteps.
    A velocity above ``max_velocity`` (m/s) at an observed node (receivers,
    rigid surfaces) is reported as a divergence. ``kind = "explicit"`` (the
    built-in soil's central differences, the shipped scenarios' choice) is
    integrated by HHT-alpha here, see :meth:`OpenSeesSoilParameters.from_mapping`.
    """

    kind: str = "hht"
    alpha: float = -0.05
    dt: float | None = None
    linear_solver: str = "auto"
    safety: float = 0.9
    max_velocity: float = 100.0

    def __post_init__(self) -> None:
        if self.kind not in INTEGRATOR_KINDS:
            raise InvalidArgument(
                "model.integrator.kind",
                f"must be one of {list(INTEGRATOR_KINDS)}, got {self.kind!r}",
            )
        if not (isinstance(self.alpha, int | float) and -1.0 / 3.0 <= self.alpha <= 0.0):
            raise InvalidArgument(
                "model.integrator.alpha", f"must be in [-1/3, 0], got {self.alpha!r}"
            )
        _positive("model.integrator.dt", self.dt, allow_none=True)
        if self.linear_solver not in LINEAR_SOLVERS:
            raise InvalidArgument(
                "model.integrator.linear_solver",
                f"must be one of {list(LINEAR_SOLVERS)}, got {self.linear_solver!r}",
            )
        if not (isinstance(self.safety, int | float) and 0.0 < self.safety <= 1.0):
            raise InvalidArgument(
                "model.integrator.safety", f"must be in (0, 1], got {self.safety!r}"
            )
        _positive("model.integrator.max_velocity", self.max_velocity)


@dataclass(frozen=True)
class Snapshots:
    """Surface snapshots are not produced by this server: only ``every = 0`` is accepted."""

    every: int = 0
    directory: str = "soil_snapshots"

    def __post_init__(self) -> None:
        if self.every != 0:
            raise Unsupported(
                "model.snapshots.every",
                f"the OpenSees soil writes no surface snapshots; must be 0, got {self.every!r}",
            )


@dataclass(frozen=True)
class OpenSeesSoilParameters:
    """Everything the OpenSees soil needs, parsed from configure's ``model`` mapping."""

    material: Material = field(default_factory=Material)
    mesh: Mesh = field(default_factory=Mesh)
    track: Track = field(default_factory=Track)
    ballast: Ballast = field(default_factory=Ballast)
    receivers: Receivers = field(default_factory=Receivers)
    integrator: Integrator = field(default_factory=Integrator)
    snapshots: Snapshots = field(default_factory=Snapshots)

    @classmethod
    def from_mapping(
        cls, model: Mapping[str, Any] | None, *, explicit: str = "hht"
    ) -> OpenSeesSoilParameters:
        """Parse ``model``. ``explicit``: what ``integrator.kind = "explicit"`` gets —
        "hht" (integrated by HHT-alpha; :meth:`warnings` says so) or "refuse"
        (UNSUPPORTED naming the field)."""
        model = _mapping("model", {} if model is None else model)
        _known("model", model, {f.name for f in fields(cls)})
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
        if "track" in model:
            track = dict(_mapping("model.track", model["track"]))
            if "footprint" in track:
                track["footprint"] = _build(Footprint, track["footprint"], "model.track.footprint")
            kw["track"] = _build(Track, track, "model.track")
        for name, klass in (
            ("mesh", Mesh),
            ("ballast", Ballast),
            ("receivers", Receivers),
            ("integrator", Integrator),
            ("snapshots", Snapshots),
        ):
            if name in model:
                kw[name] = _build(klass, model[name], f"model.{name}")
        params = cls(**kw)
        if params.integrator.kind == "explicit" and explicit == "refuse":
            raise Unsupported(
                "model.integrator.kind",
                "the OpenSees soil integrates implicitly (OpenSees transient analysis); "
                "'explicit' (central differences) is not available: use 'hht' (alpha = 0 "
                "gives Newmark's average acceleration)",
            )
        return params

    def warnings(self) -> list[str]:
        """What was asked for and is done differently here (configure ``info.warnings``)."""
        out = []
        if self.integrator.kind == "explicit":
            out.append(
                "model.integrator.kind = 'explicit' (the built-in soil's central differences) "
                f"is integrated by OpenSees' HHT-alpha, alpha = {self.integrator.alpha:g}, "
                "the same semi-discrete model; differences are the integrators' (O(dt^2))"
            )
        return out


def _mapping(path: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise InvalidArgument(path, f"must be a mapping, got {type(value).__name__}")
    return value


def _known(path: str, mapping: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(str(k) for k in mapping if k not in known)
    if unknown:
        raise InvalidArgument(
            f"{path}.{unknown[0]}", f"unknown key(s) {unknown}; known: {sorted(known)}"
        )


def _build(klass: type, value: Any, path: str) -> Any:
    """``klass(**value)``: unknown keys refused by name, ints accepted for floats,
    integral floats for ints (msgpack senders differ), strings required for strings."""
    mapping = _mapping(path, value)
    _known(path, mapping, {f.name for f in fields(klass)})
    defaults = {f.name: getattr(klass(), f.name) for f in fields(klass) if f.name != "footprint"}
    kw: dict[str, Any] = {}
    for name, v in mapping.items():
        d = defaults.get(name)
        if isinstance(v, list):
            v = tuple(v)
        if isinstance(d, str) and not isinstance(v, str):
            raise InvalidArgument(f"{path}.{name}", f"must be a string, got {v!r}")
        if isinstance(d, int) and not isinstance(d, bool) and isinstance(v, float):
            if not v.is_integer():
                raise InvalidArgument(f"{path}.{name}", f"must be an integer, got {v!r}")
            v = int(v)
        elif isinstance(d, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        kw[name] = v
    return klass(**kw)
