"""Soil-model parameters: frozen dataclasses parsed once from the configure mapping.

The configure ``model`` mapping of the soil server (SI units)::

    {"material":   {"E", "nu", "rho", "beta"} or a preset name ("soft", "medium", "hard"),
     "mesh":       {"element_size", "f_max", "elements_per_wavelength", "margin_x",
                    "half_width", "depth", "x_symmetry", "boundary", "memory_limit"},
     "footprint":  {"length_x", "width_y"},
     "track":      {"n_coupling", "spacing"}   (with a coupling interface: the soil's own points),
     "ballast":    {"k", "d"},
     "receivers":  {"distances", "x", "sample_every"},
     "integrator": {"kind": "explicit" | "hht", "safety", "alpha", "dt",
                    "linear_solver", "max_velocity", "max_microsteps"},
     "snapshots":  {"every", "directory", "volume"}}

Every key is optional (defaults beside each class: the paper's Table 2/3 values
and a mesh that lets PPV be read out to 20 m from the track); unknown keys are
refused by name, and a value of the wrong type or out of range at its own dotted
path (``model.receivers.distances[2]``), as :mod:`.schema` states. Material presets
are the paper's Table 3 soils.

The coupling-zone sleepers and the X-X ballast copy are shared with the upper solver.
An upper that declares its coupling points (``coupling.interface``) says them once:
:meth:`SoilParameters.from_mapping` then takes ``track.n_coupling`` and
``track.spacing`` from the interface's points and ``ballast`` from its element, and
refuses ``ballast``, which would repeat it; without an interface (a master that does not
pass one) the model keys say them, as before.

Own points. A model that sets ``track`` (both ``n_coupling`` and ``spacing``) while an
interface is given keeps its own coupling points: one rigid surface at each x_i = (i -
(n-1)/2) spacing, which the solver declares as its interface, and the master maps
between them and the sleepers (railcosim.master.mappings). This is for X-T only
(:func:`own_points` and the solver's check): in X-X the soil holds a copy of the ballast
element per coupling point, and the element belongs to the sleepers — a copy per soil
point would put another number of ballast springs, elsewhere, between the soil and the
sleepers' motion (twice the stiffness for points twice as dense), which is not the
track's ballast; in X-T the element stays the upper's alone and only its force and the
ground motion are mapped.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from numbers import Real
from typing import TYPE_CHECKING, Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .confined_path import snapshot_directory

if TYPE_CHECKING:
    from railcosim.protocol.solver import Interface

__all__ = [
    "MAX_COUPLING_POINTS",
    "MAX_MICROSTEPS",
    "MAX_RECEIVERS",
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
    "own_points",
]


#: The smallest normal double: a quantity below it has lost its precision.
_TINY = sys.float_info.min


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
        # E and rho may each be in range while E / rho is not a number (1e300 / 1e-300):
        # the element size rule and both microsteps divide by the wave speeds.
        speeds = (self.mu / self.rho, (self.lam + 2.0 * self.mu) / self.rho)
        if not all(math.isfinite(c2) and c2 >= _TINY for c2 in speeds):
            field_ = "model.material.E" if _log_distance(self.E, Material.E) >= _log_distance(
                self.rho, Material.rho) else "model.material.rho"
            raise InvalidArgument(
                field_, f"E = {self.E!r} Pa with rho = {self.rho!r} kg/m^3 gives a wave speed "
                "sqrt(E / rho) outside double precision")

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
    ``memory_limit`` (bytes) lowers the server's memory limit for this model (its
    ``--memory-cap``, else 80 % of the available memory; it cannot raise it).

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
            hs = (h, h, h) if _is_number(h) else tuple(h) if isinstance(h, tuple | list) else ()
            if len(hs) != 3 or (_is_number(h) and not (math.isfinite(h) and h > 0)):
                raise InvalidArgument(
                    "model.mesh.element_size", f"must be > 0 m (one number or three), got {h!r}"
                )
            for i, v in enumerate(hs):
                if not (_is_number(v) and math.isfinite(v) and v > 0):
                    raise InvalidArgument(
                        f"model.mesh.element_size[{i}]", f"must be a number > 0 m, got {v!r}")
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
        _positive("model.footprint.length_x", self.length_x)
        _positive("model.footprint.width_y", self.width_y)


#: Most coupling points (rigid surfaces) a soil takes, the vehicle's own bound on its
#: coupling sleepers: every point is a footprint searched on the mesh and a rigid DOF.
MAX_COUPLING_POINTS = 100_000


@dataclass(frozen=True)
class TrackParameters:
    """Coupling-zone sleepers (paper Table 1): n_c = 81 at L_s = 0.6 m.

    Sleeper i sits at x_i = (i - (n_c-1)/2) L_s.
    """

    n_coupling: int = 81
    spacing: float = 0.6
    footprint: Footprint = field(default_factory=Footprint)

    def __post_init__(self) -> None:
        if isinstance(self.n_coupling, bool) or not (
                isinstance(self.n_coupling, int) and 1 <= self.n_coupling <= MAX_COUPLING_POINTS):
            raise InvalidArgument(
                "model.track.n_coupling",
                f"must be an integer in [1, {MAX_COUPLING_POINTS}], got {self.n_coupling!r}"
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


#: Default receiver line: every 1.2 m out to 19.2 m, on the nodes of the default mesh
#: (h = 0.3 m) and of the paper's (hy = 0.6 m); a receiver must sit on a surface node.
DEFAULT_DISTANCES = tuple(round(1.2 * i, 10) for i in range(17))


#: Most receiver distances: each step's samples are (microsteps, receivers, 3) floats, so
#: with ``integrator.max_microsteps`` this bounds what one step returns (24 MB at most).
MAX_RECEIVERS = 1000


@dataclass(frozen=True)
class ReceiverParameters:
    """Surface receivers at (x, d, 0) for each distance d from the track centre line,
    plus the point under the mid-track sleeper; velocities sampled every
    ``sample_every`` microsteps. Every point must be a surface node of the mesh (the
    solver refuses one that is not, rather than move it to the nearest node)."""

    distances: tuple[float, ...] = DEFAULT_DISTANCES
    x: float = 0.0
    sample_every: int = 1

    def __post_init__(self) -> None:
        ds = self.distances
        if isinstance(ds, np.ndarray):
            ds = tuple(ds.tolist())
        if not isinstance(ds, tuple | list):
            raise InvalidArgument(
                "model.receivers.distances", f"must be a list of distances (m), got {ds!r}")
        if len(ds) > MAX_RECEIVERS:
            raise InvalidArgument(
                "model.receivers.distances",
                f"takes at most {MAX_RECEIVERS} distances (every step returns every "
                f"receiver's velocity at every sample), got {len(ds)}")
        for i, d in enumerate(ds):
            if not (_is_number(d) and math.isfinite(d) and d >= 0.0):
                raise InvalidArgument(
                    f"model.receivers.distances[{i}]", f"must be a number >= 0 m, got {d!r}")
        object.__setattr__(self, "distances", tuple(float(d) for d in ds))
        if not math.isfinite(self.x):
            raise InvalidArgument("model.receivers.x", f"must be finite, got {self.x!r}")
        if isinstance(self.sample_every, bool) or not (
                isinstance(self.sample_every, int) and self.sample_every >= 1):
            raise InvalidArgument(
                "model.receivers.sample_every",
                f"must be an integer >= 1, got {self.sample_every!r}",
            )


INTEGRATOR_KINDS = ("explicit", "hht")
#: The highest ``integrator.max_microsteps`` a model may set.
MAX_MICROSTEPS = 1_000_000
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

    ``max_microsteps``: the most microsteps one macro step may take; a step that would
    need more is refused before it starts (INVALID_ARGUMENT naming ``H``: the count is
    H / microstep, known from the request alone). The default, 1000, is a hundred times
    what the paper's cases need (H = 1e-3 s: one to eight microsteps) and bounds a step
    to about 1000 x 40 ns per DOF (40 s at a million DOF, explicit), so that no step
    request can hold the server for hours.
    """

    kind: str = "explicit"
    safety: float = 0.9
    alpha: float = -0.05
    dt: float | None = None
    linear_solver: str = "auto"
    max_velocity: float = 100.0
    max_microsteps: int = 1000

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
        m = self.max_microsteps
        if isinstance(m, bool) or not (isinstance(m, int) and 1 <= m <= MAX_MICROSTEPS):
            raise InvalidArgument(
                "model.integrator.max_microsteps",
                f"must be an integer in [1, {MAX_MICROSTEPS}], got {m!r}")


@dataclass(frozen=True)
class SnapshotParameters:
    """ParaView snapshots every ``every`` macro steps (0 = off): the ground surface, and
    with ``volume`` the whole box (:mod:`railcosim.soil_server.snapshots`), into
    ``directory``, relative to the server's snapshot root and inside it."""

    every: int = 0
    directory: str = "soil_snapshots"
    volume: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not (isinstance(self.every, int) and self.every >= 0):
            raise InvalidArgument(
                "model.snapshots.every", f"must be an integer >= 0, got {self.every!r}"
            )
        if not isinstance(self.volume, bool):
            raise InvalidArgument("model.snapshots.volume",
                                  f"must be true or false, got {self.volume!r}")
        snapshot_directory(".", self.directory)  # relative, inside: refused at validate too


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
    def from_mapping(cls, model: Mapping[str, Any] | None, interface: Interface | None = None,
                     *, owns_ballast: bool = True) -> SoilParameters:
        """Parse the configure ``model`` mapping; unknown keys are refused by name.

        With ``interface`` (the upper solver's coupling points), the sleepers and the
        ballast come from it (module doc); ``owns_ballast``: the soil holds its own copy
        of the ballast element (X-X, and a parameter set built outside a coupling), so
        the interface must give it in full."""
        params = cls._parse(model)
        if interface is None:
            return params
        return _with_interface(params, model or {}, interface, owns_ballast)

    @classmethod
    def _parse(cls, model: Mapping[str, Any] | None) -> SoilParameters:
        model = _as_mapping("model", model if model is not None else {})
        _reject_unknown("model", model, {f.name for f in fields(cls)} | {"footprint"})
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
        track = dict(_as_mapping("model.track", model["track"])) if "track" in model else {}
        _reject_unknown("model.track", track, {"n_coupling", "spacing"})
        if "footprint" in model:
            track["footprint"] = _build(Footprint, model["footprint"], "model.footprint")
        if track:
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


# ---- the upper solver's coupling interface -----------------------------------------

#: How far (m) an interface point may lie from where this soil puts its sleeper.
INTERFACE_TOLERANCE = 1e-9
_REPEATED = "given by the coupling interface; do not repeat it"
#: The model keys that give the soil its own coupling points beside an interface.
_OWN_POINT_KEYS = ("n_coupling", "spacing")
_SUPPORTED = ("this soil takes equally spaced points on y = 0, z = 0, centred on x = 0: "
              "x_i = (i - (n - 1)/2) * spacing")


def own_points(model: Mapping[str, Any] | None, interface: Interface | None) -> bool:
    """True when ``model`` sets the soil's own coupling points beside an ``interface``
    (module doc): its ``track`` gives ``n_coupling`` or ``spacing``."""
    if interface is None or not isinstance(model, Mapping):
        return False
    track = model.get("track")
    return isinstance(track, Mapping) and any(k in track for k in _OWN_POINT_KEYS)


def _with_interface(params: SoilParameters, model: Mapping[str, Any], interface: Interface,
                    owns_ballast: bool) -> SoilParameters:
    """``params`` with the sleepers and the ballast of ``interface``; ``model.ballast``,
    which would say it again, is refused. The track keeps the model's footprint (the
    soil's own modelling choice) and holds exactly the interface's count and spacing, so
    the mesh and the rigid surfaces are those of the same sleepers given by the model;
    unless the model gives its own points (:func:`own_points`), which it then keeps."""
    if "ballast" in model:
        raise InvalidArgument("model.ballast", _REPEATED)
    ballast = _interface_ballast(interface.element, owns_ballast)
    if own_points(model, interface):
        track = model["track"]
        for key, other in zip(_OWN_POINT_KEYS, _OWN_POINT_KEYS[::-1], strict=True):
            if key not in track:
                raise InvalidArgument(
                    f"model.track.{key}", f"required with model.track.{other} beside a "
                    "coupling interface: the soil's own coupling points are "
                    "x_i = (i - (n_coupling - 1)/2) * spacing, which the master maps onto "
                    "the interface's; give both, or neither to build on the interface's "
                    "points")
        return dataclasses.replace(params, ballast=ballast)
    n, spacing = _interface_points(interface)
    return dataclasses.replace(
        params,
        track=TrackParameters(n_coupling=n, spacing=spacing, footprint=params.track.footprint),
        ballast=ballast,
    )


def _interface_points(interface: Interface) -> tuple[int, float]:
    """(n_coupling, spacing) of the interface's points, refused unless this soil can build
    its sleepers exactly there."""
    path = "coupling.interface"
    spacing = interface.spacing
    if spacing is None:
        raise InvalidArgument(f"{path}.spacing", f"required: {_SUPPORTED}; give the spacing (m)")
    if not (_is_number(spacing) and math.isfinite(spacing) and spacing > 0.0):
        raise InvalidArgument(f"{path}.spacing", f"must be a number > 0 m, got {spacing!r}")
    spacing = float(spacing)
    c = np.asarray(interface.coordinates, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] != 3 or not np.isfinite(c).all():
        raise InvalidArgument(f"{path}.coordinates",
                              f"must be n >= 1 finite points (x, y, z) in m, got shape {c.shape}")
    n = int(c.shape[0])
    if n > MAX_COUPLING_POINTS:
        raise InvalidArgument(f"{path}.coordinates", f"{n} points, more than the "
                              f"{MAX_COUPLING_POINTS} coupling points this soil takes")
    want = (np.arange(n) - (n - 1) / 2.0) * spacing
    off = np.abs(c - np.column_stack([want, np.zeros(n), np.zeros(n)])).max(axis=1)
    bad = np.nonzero(off > INTERFACE_TOLERANCE)[0]
    if bad.size:
        i = int(bad[0])
        raise InvalidArgument(
            f"{path}.coordinates",
            f"point {i} is at ({c[i, 0]:.12g}, {c[i, 1]:.12g}, {c[i, 2]:.12g}) m, expected "
            f"({want[i]:.12g}, 0, 0) m to within {INTERFACE_TOLERANCE:g} m: {_SUPPORTED} "
            f"(n = {n}, spacing = {spacing:g} m)")
    return n, spacing


def _interface_ballast(element: Mapping[str, Any], owns_ballast: bool) -> BallastParameters:
    """The ballast spring-damper of the interface's element: this soil's own copy in X-X
    (it must then be given in full), reported only otherwise."""
    path = "coupling.interface.element"
    keys = {"stiffness": ("k", "N/m"), "damping": ("d", "N s/m")}
    if owns_ballast:
        unknown = sorted(str(k) for k in element if k not in keys)
        if unknown:
            raise InvalidArgument(
                f"{path}.{unknown[0]}", "this soil's copy of the coupling element is a linear "
                f"spring-damper; known: {sorted(keys)}")
    kw: dict[str, float] = {}
    for key, (name, unit) in keys.items():
        if key not in element:
            if owns_ballast:
                raise InvalidArgument(f"{path}.{key}", "required: the soil holds its own copy "
                                      f"of the coupling element ({unit})")
            continue
        v = element[key]
        if not (_is_number(v) and math.isfinite(v) and v >= 0.0):
            raise InvalidArgument(f"{path}.{key}", f"must be a number >= 0 {unit}, got {v!r}")
        kw[name] = float(v)
    return BallastParameters(**kw)


# ---- helpers ----------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    """A real number, not a boolean (True is an int in Python, never a number on the wire)."""
    return isinstance(value, Real) and not isinstance(value, bool | np.bool_)


def _log_distance(value: float, default: float) -> float:
    """How far ``value`` lies from ``default`` in orders of magnitude (both > 0)."""
    return abs(math.log10(value) - math.log10(default))


def _positive(name: str, value: float | None, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if not (_is_number(value) and math.isfinite(value) and value > 0.0):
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
    defaults = klass()
    for f in fields(klass):
        if f.name not in mapping:
            continue
        v = mapping[f.name]
        if isinstance(v, list):
            v = tuple(v)
        default = getattr(defaults, f.name) if f.name != "footprint" else None
        kw[f.name] = _coerce(f"{path}.{f.name}", default, v)
    try:
        return klass(**kw)
    except InvalidArgument:
        raise
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(path, f"invalid value: {exc}") from exc


def _coerce(path: str, default: Any, v: Any) -> Any:
    """``v`` as the kind of ``default`` (int given for a float, 2.0 for an int), or refused
    with its dotted path; fields whose default is None check themselves."""
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise InvalidArgument(path, f"must be true or false, got {v!r}")
    elif isinstance(default, float):
        if not _is_number(v):
            raise InvalidArgument(path, f"must be a number, got {v!r}")
        v = float(v)
    elif isinstance(default, int):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int):
            raise InvalidArgument(path, f"must be an integer, got {v!r}")
    elif isinstance(default, str) and not isinstance(v, str):
        raise InvalidArgument(path, f"must be a string, got {v!r}")
    return v
