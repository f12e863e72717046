"""The JSON Schema of the vehicle's configure ``model`` map (``capabilities.model_schema``).

Built with :mod:`railcosim.protocol.schema` from the defaults, units and ranges of
:mod:`railcosim.vehicle_server.parameters`, so that a master, a user or a tool sees
every parameter without reading the parser. It states exactly the per-field checks
:meth:`~railcosim.vehicle_server.parameters.VehicleParams.from_mapping` makes (types,
bounds, enums, unknown keys refused at every level): every value the schema refuses,
the parser refuses at the same dotted path, which is what the conformance kit holds
the two to. Checks that tie fields together are the parser's alone, and said in the
descriptions: ``integrator.min_halvings <= integrator.max_halvings`` (and 2^min_halvings
<= ``integrator.max_microsteps``), at least two sleepers in all and at most
:data:`~railcosim.vehicle_server.parameters.MAX_DOF` DOF, element matrices in double
precision, ``wheelset.x0`` on the rail, ``profile.x`` strictly increasing with as many
``profile.r``, ``unevenness.class`` of its spectrum's kind,
``unevenness.wavelength_min < unevenness.wavelength_max``, ``unevenness.dx`` <=
wavelength_min / 6, every defect on the rail.
"""

from __future__ import annotations

from typing import Any

from railcosim.protocol.schema import array, boolean, integer, number, obj, one_of, string

from .parameters import (
    CONTACT_MODELS,
    DEFECT_KINDS,
    ELEMENTS_PER_BAY,
    FRA_CLASSES,
    HALVINGS,
    ISO8608_CLASSES,
    MICROSTEPS_MAX,
    NEWTON_ITERATIONS,
    NEWTON_TOLERANCE_MAX,
    SAMPLES_PER_WAVELENGTH,
    SPECTRA,
    ZONE_SLEEPERS,
    BallastParams,
    ContactParams,
    IntegratorParams,
    RailpadParams,
    RailParams,
    SleeperParams,
    VehicleParams,
    WheelsetParams,
)

__all__ = ["MODEL_SCHEMA"]


def _positive(description: str, unit: str, default: float) -> dict[str, Any]:
    return number(description, unit=unit, default=default, exclusive_minimum=0.0)


def _non_negative(description: str, unit: str, default: float) -> dict[str, Any]:
    return number(description, unit=unit, default=default, minimum=0.0)


def _wheelset() -> dict[str, Any]:
    w = WheelsetParams()
    return obj({
        "mass": _positive("wheelset mass acting on the one rail line", "kg", w.mass),
        "speed": _positive("wheel speed along +x", "m/s", w.speed),
        "x0": number("wheel position at t0; must lie on the rail (first to last sleeper); "
                     "null: 1 m after the first sleeper", unit="m", default=None,
                     nullable=True),
    }, "wheelset (paper Table 1)")


def _contact() -> dict[str, Any]:
    c = ContactParams()
    return obj({
        "k_hz": _positive("Hertz constant, f = k_hz delta^1.5", "N/m^1.5", c.k_hz),
        "model": string("contact law: 'hertz', or 'moving_force' (the constant static "
                        "wheel load m_v g moving at the wheel speed)",
                        enum=CONTACT_MODELS, default=c.model),
    }, "wheel/rail contact")


def _rail() -> dict[str, Any]:
    r = RailParams()
    return obj({
        "A": _positive("cross-section area", "m^2", r.A),
        "I": _positive("second moment of area", "m^4", r.I),
        "E": _positive("Young's modulus", "Pa", r.E),
        "rho": _positive("density", "kg/m^3", r.rho),
        "elements_per_bay": integer("Euler-Bernoulli elements between two sleepers",
                                    default=r.elements_per_bay, minimum=ELEMENTS_PER_BAY[0],
                                    maximum=ELEMENTS_PER_BAY[1]),
    }, "rail (Euler-Bernoulli beam, free ends at the first and the last sleeper)")


def _spring_damper(defaults: RailpadParams | BallastParams, what: str) -> dict[str, Any]:
    return obj({
        "k": _positive("stiffness", "N/m", defaults.k),
        "d": _non_negative("damping", "N s/m", defaults.d),
    }, what)


def _sleeper() -> dict[str, Any]:
    s = SleeperParams()
    low, high = ZONE_SLEEPERS
    return obj({
        "mass": _positive("lumped sleeper mass", "kg", s.mass),
        "spacing": _positive("sleeper spacing L_s", "m", s.spacing),
        "n_start": integer("sleepers before the coupling zone (ground held fixed)",
                           default=s.n_start, minimum=low, maximum=high),
        "n_coupling": integer("coupling-zone sleepers, the coupling points, coupling "
                              "sleeper i at x_i = (i - (n_coupling - 1)/2) * spacing; "
                              "n_start + n_coupling + n_end >= 2",
                              default=s.n_coupling, minimum=1, maximum=high),
        "n_end": integer("sleepers after the coupling zone (ground held fixed)",
                         default=s.n_end, minimum=low, maximum=high),
    }, "sleepers and the three track zones")


def _integrator() -> dict[str, Any]:
    i = IntegratorParams()
    return obj({
        "tolerance": _positive("bound on the estimated local displacement error of one "
                               "microstep (max norm, rotations scaled by the element "
                               "length)", "m", i.tolerance),
        "max_halvings": integer("deepest microstep level m, h = H / 2^m",
                                default=i.max_halvings, minimum=HALVINGS[0],
                                maximum=HALVINGS[1]),
        "min_halvings": integer("shallowest microstep level; <= max_halvings",
                                default=i.min_halvings, minimum=HALVINGS[0],
                                maximum=HALVINGS[1]),
        "adaptive": boolean("adapt the microstep level; false: h = H / 2^min_halvings",
                            default=i.adaptive),
        "newton_tolerance": number("relative change of the contact compression that ends "
                                   "Newton's iteration", unit="1", default=i.newton_tolerance,
                                   exclusive_minimum=0.0,
                                   exclusive_maximum=NEWTON_TOLERANCE_MAX),
        "newton_max_iterations": integer("Newton iterations per microstep at most",
                                         default=i.newton_max_iterations,
                                         minimum=NEWTON_ITERATIONS[0],
                                         maximum=NEWTON_ITERATIONS[1]),
        "max_microsteps": integer("microsteps one macro step may try, accepted and rejected; "
                                  "beyond, the step fails (SOLVER_FAILURE, state as before); "
                                  ">= 2^min_halvings", default=i.max_microsteps, minimum=1,
                                  maximum=MICROSTEPS_MAX),
    }, "Newmark (beta = 1/4, gamma = 1/2) with an adaptive microstep")


def _profile() -> dict[str, Any]:
    schema = obj({
        "x": array(number("sample abscissa", unit="m"), "samples, strictly increasing",
                   unit="m", min_items=2),
        "r": array(number("rail height", unit="m"), "rail height at each x, up +; as many "
                   "as x", unit="m", min_items=2),
    }, "rail vertical irregularity r(x) (not-a-knot cubic spline, end values held "
       "outside); null: a smooth rail", required=("x", "r"), nullable=True)
    schema["default"] = None
    return schema


def _unevenness() -> dict[str, Any]:
    schema = obj({
        "spectrum": string("PSD: 'iso8608' (Phi(n0) (n/n0)^-2, n0 = 0.1 cycles/m) or 'fra' "
                           "(FRA vertical profile, k = 0.25)", enum=SPECTRA),
        "class": one_of(
            string("ISO 8608 class, roughness growing A to H", enum=ISO8608_CLASSES),
            integer("FRA track class, roughness falling 1 to 6", minimum=FRA_CLASSES[0],
                    maximum=FRA_CLASSES[1]),
            description="roughness class: 'A'..'H' for iso8608, 1..6 for fra"),
        "seed": integer("seed of numpy's PCG64 generator drawing the phases", minimum=0,
                        maximum=(1 << 63) - 1),
        "wavelength_min": _positive("shortest wavelength of the band", "m", None),
        "wavelength_max": _positive("longest wavelength of the band; > wavelength_min", "m",
                                    None),
        "dx": number(f"sample spacing; <= wavelength_min / {SAMPLES_PER_WAVELENGTH}; "
                     "null: wavelength_min / 8", unit="m", default=None, exclusive_minimum=0.0,
                     nullable=True),
    }, "random vertical rail unevenness (spectral representation, random phases), "
       "superposed on the profile; null: none",
       required=("spectrum", "class", "seed", "wavelength_min", "wavelength_max"),
       nullable=True)
    for key in ("wavelength_min", "wavelength_max"):
        del schema["properties"][key]["default"]
    schema["default"] = None
    return schema


def _defects() -> dict[str, Any]:
    item = obj({
        "kind": string("'joint_dip': -depth/2 (1 + cos(2 pi (x - x_d)/length)) over "
                       "|x - x_d| <= length/2", enum=DEFECT_KINDS),
        "x": number("centre x_d; the whole defect on the rail", unit="m"),
        "depth": _positive("depth, downward", "m", None),
        "length": _positive("length", "m", None),
    }, "one local defect", required=("kind", "x", "depth", "length"))
    for key in ("depth", "length"):
        del item["properties"][key]["default"]
    return array(item, "local rail defects, superposed on the profile: tables {kind = "
                 "'joint_dip', x (m, centre), depth (m, > 0, downward), length (m, > 0)}, "
                 "r = -depth/2 (1 + cos(2 pi (x - x_d)/length)) over the length, on the rail",
                 default=[])


def model_schema() -> dict[str, Any]:
    """The schema of the whole ``model`` map (every key optional, paper defaults)."""
    return obj({
        "wheelset": _wheelset(),
        "contact": _contact(),
        "rail": _rail(),
        "railpad": _spring_damper(RailpadParams(), "railpad spring-damper, rail to sleeper"),
        "sleeper": _sleeper(),
        "ballast": _spring_damper(BallastParams(), "ballast spring-damper, sleeper to ground; "
                                  "the coupling element of every coupling point"),
        "integrator": _integrator(),
        "gravity": _non_negative("gravitational acceleration", "m/s^2", VehicleParams().gravity),
        "profile": _profile(),
        "unevenness": _unevenness(),
        "defects": _defects(),
    }, "2D vehicle/track (upper) subsystem; SI units, z up")


#: Published in the vehicle's capabilities (hello).
MODEL_SCHEMA: dict[str, Any] = model_schema()
