"""The JSON Schema of the soil's configure ``model`` map (``capabilities.model_schema``).

Built with :mod:`railcosim.protocol.schema` from the defaults, units and ranges of
:mod:`railcosim.soil_server.parameters`, key for key: every value the schema refuses,
:meth:`~railcosim.soil_server.parameters.SoilParameters.from_mapping` refuses at the
same dotted path, which is what the conformance kit holds the two to. What depends on
more than one value is the solver's alone, and said in the descriptions: the grading
keys need ``mesh.grade_below`` (< ``mesh.depth``), the footprints and the receivers
must fit the mesh (a receiver on a surface node), the mesh the memory (estimated from
the box and the element sizes before anything is built, against the server's limit);
and with a coupling interface from the upper solver, ``ballast`` is the interface's and
must not be given, while ``track.n_coupling`` and ``track.spacing``, given together, are
the soil's own coupling points, which the master maps onto the interface's (X-T only).
"""

from __future__ import annotations

from typing import Any

from railcosim.protocol.schema import array, boolean, integer, number, obj, one_of, string

from .parameters import (
    BOUNDARY_KINDS,
    INTEGRATOR_KINDS,
    LINEAR_SOLVERS,
    MAX_COUPLING_POINTS,
    MAX_MICROSTEPS,
    MAX_RECEIVERS,
    PRESETS,
    BallastParameters,
    Footprint,
    IntegratorParameters,
    Material,
    MeshParameters,
    ReceiverParameters,
    SnapshotParameters,
    TrackParameters,
)

__all__ = ["MODEL_SCHEMA"]

_FROM_INTERFACE = ("; given by the coupling interface when the upper solver declares one "
                   "(then not allowed here)")


def _positive(description: str, unit: str, default: Any, *, nullable: bool = False
              ) -> dict[str, Any]:
    return number(description, unit=unit, default=default, exclusive_minimum=0.0,
                  nullable=nullable)


def _material() -> dict[str, Any]:
    m = Material()
    table = obj({
        "E": _positive("Young's modulus", "Pa", m.E),
        "nu": number("Poisson's ratio", unit="1", default=m.nu, exclusive_minimum=-1.0,
                     exclusive_maximum=0.5),
        "rho": _positive("density", "kg/m^3", m.rho),
        "beta": number("stiffness-proportional damping, C = beta K", unit="s",
                       default=m.beta, minimum=0.0),
    }, "homogeneous isotropic linear elastic soil")
    presets = string("a preset of the paper's Table 3: "
                     + ", ".join(f"{k} (E = {v.E:g} Pa)" for k, v in PRESETS.items()),
                     enum=sorted(PRESETS))
    return one_of(presets, table, description="soil material: a preset or a table",
                  default="medium")


def _mesh() -> dict[str, Any]:
    m = MeshParameters()
    size = number("one element size for all axes", unit="m", exclusive_minimum=0.0,
                  nullable=True)
    sizes = array(number("element size", unit="m", exclusive_minimum=0.0),
                  "element sizes (hx, hy, hz)", unit="m", min_items=3, max_items=3)
    return obj({
        "element_size": one_of(size, sizes, default=None,
                               description="element size; null: from f_max, else 0.3 m"),
        "f_max": _positive("highest frequency to resolve, sets h = c_s / "
                           "(elements_per_wavelength f_max) rounded down to a divisor of the "
                           "sleeper spacing; null: not used", "Hz", m.f_max, nullable=True),
        "elements_per_wavelength": _positive("elements per shear wavelength of the f_max rule",
                                             "1", m.elements_per_wavelength),
        "margin_x": number("soil beyond the first and the last footprint along x", unit="m",
                           default=m.margin_x, minimum=0.0),
        "half_width": _positive("box half-width, y in [0, half_width]", "m", m.half_width),
        "depth": _positive("box depth, z in [-depth, 0]", "m", m.depth),
        "x_symmetry": boolean("quarter model: x = 0 a symmetry plane", default=m.x_symmetry),
        "boundary": string("far faces and bottom", enum=BOUNDARY_KINDS, default=m.boundary),
        "memory_limit": _positive("cap on the integrator's memory, below the server's own "
                                  "(its --memory-cap, else 80 % of the available memory), "
                                  "which it can only lower; null: the server's", "B",
                                  m.memory_limit, nullable=True),
        "grade_below": _positive("depth below which the element layers grow; null: uniform; "
                                 "< depth", "m", m.grade_below, nullable=True),
        "grade_ratio": number("thickness ratio of successive graded layers; needs "
                              "grade_below; null: 1.2", unit="1", default=m.grade_ratio,
                              exclusive_minimum=1.0, maximum=2.0, nullable=True),
        "grade_max": _positive("target thickness of the coarsest graded layer; needs "
                               "grade_below, >= hz; null: 4 hz", "m", m.grade_max,
                               nullable=True),
    }, "structured box of 8-node hexahedra under the track (half model y >= 0)")


def _footprint() -> dict[str, Any]:
    f = Footprint()
    return obj({
        "length_x": _positive("footprint length along x (the sleeper's width)", "m",
                              f.length_x),
        "width_y": _positive("footprint width along y from the centre line (half the "
                             "sleeper's length); <= mesh.half_width", "m", f.width_y),
    }, "half-sleeper footprint of each rigid surface")


_OWN_POINTS = ("; beside a coupling interface from the upper solver (absent: the "
               "interface's points) the soil's own points, given with the other key, which "
               "the master maps onto the interface's (x-t only)")


def _track() -> dict[str, Any]:
    t = TrackParameters()
    return obj({
        "n_coupling": integer("coupling points (rigid surfaces), point i at x_i = "
                              "(i - (n - 1)/2) spacing: the coupling-zone sleepers"
                              + _OWN_POINTS, default=t.n_coupling, minimum=1,
                              maximum=MAX_COUPLING_POINTS),
        "spacing": _positive("coupling point spacing" + _OWN_POINTS, "m", t.spacing),
    }, "the soil's coupling points, one rigid surface each: without a coupling interface "
       "the coupling-zone sleepers" + _OWN_POINTS)


def _ballast() -> dict[str, Any]:
    b = BallastParameters()
    return obj({
        "k": number("stiffness", unit="N/m", default=b.k, minimum=0.0),
        "d": number("damping", unit="N s/m", default=b.d, minimum=0.0),
    }, "the soil's own copy of the ballast element in X-X" + _FROM_INTERFACE)


def _receivers() -> dict[str, Any]:
    r = ReceiverParameters()
    return obj({
        "distances": array(number("distance from the track centre line", unit="m",
                                  minimum=0.0),
                           "receiver line at (x, d, 0), each a surface node (a multiple of "
                           "hy, <= mesh.half_width)", unit="m", default=list(r.distances),
                           max_items=MAX_RECEIVERS),
        "x": number("x of the receiver line, a surface node (a multiple of hx)", unit="m",
                    default=r.x),
        "sample_every": integer("microsteps between receiver samples",
                                default=r.sample_every, minimum=1),
    }, "surface receivers (plus the point under the mid-track sleeper)")


def _integrator() -> dict[str, Any]:
    i = IntegratorParameters()
    return obj({
        "kind": string("explicit: central differences, lumped mass; hht: HHT-alpha, "
                       "factorised once", enum=INTEGRATOR_KINDS, default=i.kind),
        "safety": number("fraction of the stable explicit microstep", unit="1",
                         default=i.safety, exclusive_minimum=0.0, maximum=1.0),
        "alpha": number("HHT alpha", unit="1", default=i.alpha, minimum=-1.0 / 3.0,
                        maximum=0.0),
        "dt": _positive("HHT microstep; null: 20 steps per period of the mesh's achievable "
                        "frequency", "s", i.dt, nullable=True),
        "linear_solver": string("HHT's sparse solver", enum=LINEAR_SOLVERS,
                                default=i.linear_solver),
        "max_velocity": _positive("a velocity above it anywhere is a divergence", "m/s",
                                  i.max_velocity),
        "max_microsteps": integer("most microsteps one macro step may take; a step that "
                                  "would need more is refused before it starts "
                                  "(INVALID_ARGUMENT naming H)", default=i.max_microsteps,
                                  minimum=1, maximum=MAX_MICROSTEPS),
    }, "time integration")


def _snapshots() -> dict[str, Any]:
    s = SnapshotParameters()
    return obj({
        "every": integer("macro steps between surface snapshots; 0: none", default=s.every,
                         minimum=0),
        "directory": string("where the ParaView files go: relative to the server's snapshot "
                            "root (serve soil --snapshot-root), inside it", default=s.directory),
        "volume": boolean("also the whole box, not only the ground surface",
                          default=s.volume),
    }, "displacement and velocity snapshots for ParaView")


def model_schema() -> dict[str, Any]:
    """The schema of the whole ``model`` map (every key optional)."""
    return obj({
        "material": _material(),
        "mesh": _mesh(),
        "footprint": _footprint(),
        "track": _track(),
        "ballast": _ballast(),
        "receivers": _receivers(),
        "integrator": _integrator(),
        "snapshots": _snapshots(),
    }, "3D finite-element soil half model (lower subsystem); SI units, z up")


#: Published in the soil's capabilities (hello).
MODEL_SCHEMA: dict[str, Any] = model_schema()
