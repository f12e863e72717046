"""The soil's model schema against its parser, ``validate`` against ``configure``, and the
coupling interface it builds its sleepers from.

The schema must state exactly what the parser enforces: every counterexample the schema
yields for a valid model must be refused by ``validate`` naming that very dotted path (as
the conformance kit checks against a live server). ``validate`` must answer what
``configure`` answers, geometry included, and change nothing. A soil built from the
upper's interface must be the soil built from ``model.track`` / ``model.ballast`` bit
for bit, and every interface this soil cannot build on is refused naming its field.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.schema import (
    counterexamples,
    defaults,
    refusal_mismatches,
    violations,
)
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec, Interface
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.schema import MODEL_SCHEMA
from railcosim.soil_server.solver import CONFORMANCE_MODEL, SoilSolver
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver

XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
XX = CouplingSpec("x-x", "lower", ("sleeper_motion",), ("ground_motion", "soil_ballast_force"))
H = 1e-3
REPEATED = "given by the coupling interface; do not repeat it"
OWN_XX = "the soil's own points are for x-t only"

#: Every key of the schema given, the grading and a material table included.
FULL = {
    "material": {"E": 155e6, "nu": 0.25, "rho": 1540.0, "beta": 4e-4},
    "mesh": {"element_size": [0.3, 0.6, 0.6], "f_max": 25.0, "elements_per_wavelength": 10.0,
             "margin_x": 1.2, "half_width": 2.4, "depth": 3.6, "x_symmetry": False,
             "boundary": "absorbing", "memory_limit": 2e9, "grade_below": 1.2,
             "grade_ratio": 1.2, "grade_max": 1.2},
    "track": {"n_coupling": 3, "spacing": 0.6},
    "footprint": {"length_x": 0.3, "width_y": 1.2},
    "ballast": {"k": 25.5e6, "d": 40e3},
    "receivers": {"distances": [0.0, 1.2, 2.4], "x": 0.6, "sample_every": 2},
    "integrator": {"kind": "hht", "safety": 0.9, "alpha": -0.05, "dt": 2.5e-4,
                   "linear_solver": "auto", "max_velocity": 100.0},
    "snapshots": {"every": 0, "directory": "soil_snapshots"},
}


def _interface(n=3, spacing=0.6, element=None, declared=None):
    """Sleepers as the vehicle declares them: n at x_i = (i - (n-1)/2) spacing on y = z = 0
    (``declared``: the spacing said, when another)."""
    x = (np.arange(n) - (n - 1) / 2.0) * spacing
    return Interface(np.column_stack([x, np.zeros(n), np.zeros(n)]), "sleeper",
                     spacing if declared is None else declared,
                     {"stiffness": 25.5e6, "damping": 40e3} if element is None else element)


def _without_shared(model):
    """``model`` without the keys the interface says (sleeper count, spacing, ballast)."""
    m = copy.deepcopy(model)
    m.pop("ballast", None)
    for key in ("n_coupling", "spacing"):
        m["track"].pop(key, None)
    return m


def _with(coupling, interface):
    return dataclasses.replace(coupling, interface=interface)


# ---- the schema against the parser --------------------------------------------------------


def test_the_schema_is_published_and_the_examples_conform():
    caps = SoilSolver().capabilities
    assert caps.model_schema is MODEL_SCHEMA
    assert caps.to_wire()["model_schema"] == MODEL_SCHEMA
    assert caps.extra["conformance"]["model"] is CONFORMANCE_MODEL
    for model in (CONFORMANCE_MODEL, FULL, {}, defaults(MODEL_SCHEMA)):
        assert violations(model, MODEL_SCHEMA) == [], model
        SoilSolver().validate(model, XT)


def test_the_schema_defaults_are_the_parserdefaults():
    assert SoilParameters.from_mapping(defaults(MODEL_SCHEMA)) == SoilParameters()


@pytest.mark.parametrize(("name", "coupling"), [("example", XT), ("full", XX)])
def test_every_counterexample_of_the_schema_is_refused_at_its_path(name, coupling):
    model = CONFORMANCE_MODEL if name == "example" else FULL
    solver = SoilSolver()
    tried, wrong = refusal_mismatches(lambda m: solver.validate(m, coupling), model,
                                      MODEL_SCHEMA)
    assert tried > 150
    assert not wrong, "\n".join(wrong)
    cases = list(counterexamples(model, MODEL_SCHEMA))
    covered = {path.split("[")[0] for path, _, _ in cases}
    for section, sub in MODEL_SCHEMA["properties"].items():
        if isinstance(model.get(section), dict) and "properties" in sub:
            assert {f"model.{section}.{k}" for k in model[section]} <= covered, section


# ---- validate against configure ---------------------------------------------------------


def _same_answer(checked, configured):
    assert checked.n_points == configured.n_points
    assert checked.outputs == configured.outputs
    assert checked.point_positions.tobytes() == configured.point_positions.tobytes()
    assert checked.interface == configured.interface  # the points built, declared
    assert checked.interface.kind == "rigid_surface"
    assert checked.interface.positions.tobytes() == checked.point_positions.tobytes()
    missing = {k for k in checked.info if k not in configured.info}
    assert not missing
    assert {k: configured.info[k] for k in checked.info} == checked.info


@pytest.mark.parametrize("coupling", [XT, XX])
def test_validate_answers_what_configure_answers(coupling):
    model = copy.deepcopy(CONFORMANCE_MODEL)
    model["track"]["n_coupling"] = 5
    checked = SoilSolver().validate(model, coupling)
    configured = SoilSolver().configure(model, coupling)
    _same_answer(checked, configured)
    assert checked.n_points == 5
    assert checked.info["dofs"] == configured.info["n_dofs"]
    assert {"rigid_mass", "microstep", "threads"} <= set(configured.info) - set(checked.info)


def test_validate_answers_what_configure_answers_with_an_interface():
    model = _without_shared(CONFORMANCE_MODEL)
    coupling = _with(XX, _interface(5, 0.65))
    checked = SoilSolver().validate(model, coupling)
    _same_answer(checked, SoilSolver().configure(model, coupling))
    assert checked.info["ballast"] == {"k": 25.5e6, "d": 40e3, "owned": True}


def test_validate_without_a_coupling_checks_the_model_and_the_geometry():
    res = SoilSolver().validate(CONFORMANCE_MODEL)
    assert res.n_points == 3 and "soil_ballast_force" not in res.outputs
    with pytest.raises(InvalidArgument) as info:
        SoilSolver().validate(dict(CONFORMANCE_MODEL, receivers={"distances": [30.0]}))
    assert info.value.field == "model.receivers.distances"


def test_validate_refuses_a_mesh_too_large_without_building_it():
    with pytest.raises(InvalidArgument) as info:
        SoilSolver().validate({"mesh": {"element_size": 0.02}}, XT)
    assert info.value.field == "model.mesh.element_size"
    assert info.value.details["estimate_bytes"] > 1e11


def _steps(solver, n, t0=0.0):
    outs = []
    for k in range(n):
        t = t0 + k * H
        sig = InputSignal(t, H, np.array([[0.0, 1e4 * (1 + k), -2e3]]))
        outs.append(solver.step(t, H, {"ballast_force": sig}).outputs)
    return outs


def test_validate_leaves_a_configured_solver_as_it_was():
    s = SoilSolver()
    res = s.configure(CONFORMANCE_MODEL, XT)
    s.initialize(0.0)
    _steps(s, 2)
    held = (s.params, s.system, s.integrator, s.snapshots, s.coupling, s.config, s.time)
    counters = dict(s.counters)
    u, v = s.integrator.displacement().copy(), s.integrator.velocity().copy()
    other = copy.deepcopy(CONFORMANCE_MODEL)
    other["track"]["n_coupling"] = 5
    assert s.validate(other, XX).n_points == 5
    with pytest.raises(InvalidArgument):
        s.validate(dict(CONFORMANCE_MODEL, receivers={"distances": [1.0]}), XT)
    with pytest.raises(InvalidArgument):
        s.validate(_without_shared(CONFORMANCE_MODEL), _with(XX, _interface(4)))
    assert (s.params, s.system, s.integrator, s.snapshots, s.coupling, s.config,
            s.time) == held
    assert s.config is res and dict(s.counters) == counters
    assert s.integrator.displacement().tobytes() == u.tobytes()
    assert s.integrator.velocity().tobytes() == v.tobytes()
    twin = SoilSolver()
    twin.configure(CONFORMANCE_MODEL, XT)
    twin.initialize(0.0)
    _steps(twin, 2)
    for a, b in zip(_steps(s, 2, 2 * H), _steps(twin, 2, 2 * H), strict=True):
        for key in a:
            assert a[key].tobytes() == b[key].tobytes(), key


# ---- the interface ----------------------------------------------------------------------


def _run_xx(solver, n=4):
    outs = []
    for k in range(n):
        t = k * H
        q = np.array([[0.0, 0.0], [-1e-4 * (1 + k), -1e-2], [2e-5, 0.0],
                      [1e-5, 1e-3], [0.0, -2e-3]])[:solver.config.n_points]
        outs.append(solver.step(t, H, {"sleeper_motion": InputSignal(t, H, q[None])}).outputs)
    return outs


@pytest.mark.parametrize("spacing", [0.6, 0.65])
def test_a_soil_built_from_the_interface_is_the_soil_built_from_the_model(spacing):
    model = copy.deepcopy(CONFORMANCE_MODEL)
    model["mesh"]["element_size"] = spacing
    model["receivers"]["distances"] = [0.0, 2 * spacing]
    model["track"].update(n_coupling=5, spacing=spacing)
    model["ballast"] = {"k": 3.1e7, "d": 4.7e4}
    iface = _interface(5, spacing, {"stiffness": 3.1e7, "damping": 4.7e4})
    iface = Interface.from_wire(iface.to_wire())  # as the master passes it on
    a, b = SoilSolver(), SoilSolver()
    ra = a.configure(model, XX)
    rb = b.configure(_without_shared(model), _with(XX, iface))
    assert a.params == b.params
    assert a.params.track.spacing.hex() == b.params.track.spacing.hex()
    assert (a.system.mesh.n_nodes, a.system.mesh.n) == (b.system.mesh.n_nodes, b.system.mesh.n)
    for name in ("positions", "ptr", "nodes"):
        assert getattr(a.system.rigid, name).tobytes() == getattr(b.system.rigid, name).tobytes()
    assert ra.point_positions.tobytes() == rb.point_positions.tobytes()
    assert rb.point_positions.tobytes() == iface.positions.tobytes()
    assert ra.info == rb.info
    a.initialize(0.0)
    b.initialize(0.0)
    for x, y in zip(_run_xx(a), _run_xx(b), strict=True):
        for key in x:
            assert x[key].tobytes() == y[key].tobytes(), key
    assert np.abs(x["soil_ballast_force"]).max() > 0


def test_the_vehicle_interface_builds_the_soil_of_the_same_sleepers():
    vehicle = {"sleeper": {"n_start": 2, "n_coupling": 5, "n_end": 2, "spacing": 0.6},
               "ballast": {"k": 3e7, "d": 5e4}}
    upper = VehicleSolver().validate(
        vehicle, CouplingSpec("x-x", "upper", ("ground_motion",), COUPLING_OUTPUTS, 1))
    coupling = _with(XX, Interface.from_wire(upper.interface.to_wire()))
    soil = SoilSolver()
    res = soil.configure(_without_shared(CONFORMANCE_MODEL), coupling)
    assert res.n_points == upper.n_points == 5
    assert res.point_positions.tobytes() == upper.point_positions.tobytes()
    assert (soil.params.ballast.k, soil.params.ballast.d) == (3e7, 5e4)
    assert soil.params.track.n_coupling == 5 and soil.params.track.spacing == 0.6


def test_in_x_t_the_element_is_not_needed():
    model = _without_shared(CONFORMANCE_MODEL)
    res = SoilSolver().configure(model, _with(XT, _interface(element={})))
    assert res.n_points == 3 and res.info["ballast"]["owned"] is False


def test_the_footprint_stays_the_soil_s_own():
    model = _without_shared(CONFORMANCE_MODEL)
    model["footprint"] = {"length_x": 0.3, "width_y": 0.6}
    res = SoilSolver().validate(model, _with(XX, _interface()))
    assert res.info["footprint_nodes"] == [2, 2, 2]  # one node along x, y in {0, 0.6}
    del model["footprint"]
    res = SoilSolver().validate(model, _with(XX, _interface()))
    assert res.info["footprint_nodes"] == [3, 3, 3]  # the default 1.3 m: y in {0, 0.6, 1.2}


def _shifted(dx=0.0, dy=0.0, i=None):
    iface = _interface(5)
    c = iface.coordinates.copy()
    rows = slice(None) if i is None else i
    c[rows, 0] += dx
    c[rows, 1] += dy
    return dataclasses.replace(iface, coordinates=c)


@pytest.mark.parametrize(
    ("model_change", "iface", "coupling", "field", "text"),
    [
        ({}, _shifted(dx=2e-9, i=3), XX, "coupling.interface.coordinates", "point 3 is at"),
        ({}, _shifted(dx=0.3), XX, "coupling.interface.coordinates", "centred on x = 0"),
        ({}, _shifted(dy=0.1, i=0), XT, "coupling.interface.coordinates", "y = 0, z = 0"),
        ({}, dataclasses.replace(_interface(5), spacing=None), XX, "coupling.interface.spacing",
         "equally spaced"),
        ({}, _interface(5, 0.6, declared=0.5), XX, "coupling.interface.coordinates",
         "spacing = 0.5 m"),
        ({}, _interface(element={"stiffness": -1.0, "damping": 0.0}), XX,
         "coupling.interface.element.stiffness", ">= 0"),
        ({}, _interface(element={"stiffness": 1e7, "damping": -1.0}), XT,
         "coupling.interface.element.damping", ">= 0"),
        ({}, _interface(element={"stiffness": 1e7}), XX, "coupling.interface.element.damping",
         "required"),
        ({}, _interface(element={"stiffness": 1e7, "damping": 0.0, "mass": 1.0}), XX,
         "coupling.interface.element.mass", "spring-damper"),
        ({"track": {"n_coupling": 3}}, _interface(), XX, "model.track", OWN_XX),
        ({"track": {"n_coupling": 5, "spacing": 0.3}}, _interface(), XX, "model.track",
         OWN_XX),
        ({"track": {"n_coupling": 3}}, _interface(), XT, "model.track.spacing",
         "required with model.track.n_coupling"),
        ({"track": {"spacing": 0.3}}, _interface(), XT, "model.track.n_coupling",
         "required with model.track.spacing"),
        ({"ballast": {"k": 25.5e6}}, _interface(), XX, "model.ballast", REPEATED),
        ({"ballast": {}}, _interface(), XT, "model.ballast", REPEATED),
    ],
)
def test_an_interface_this_soil_cannot_build_on_is_refused_by_name(
        model_change, iface, coupling, field, text):
    model = _without_shared(CONFORMANCE_MODEL)
    for key, value in model_change.items():
        model[key] = {**model.get(key, {}), **value}
    for op in ("validate", "configure"):
        with pytest.raises(InvalidArgument) as info:
            getattr(SoilSolver(), op)(model, _with(coupling, iface))
        assert type(info.value) is InvalidArgument
        assert info.value.field == field and text in info.value.message, str(info.value)


def test_without_an_interface_the_model_keys_say_the_sleepers():
    res = SoilSolver().validate(CONFORMANCE_MODEL, XX)
    assert res.n_points == 3 and res.info["ballast"]["k"] == 25.5e6


# ---- receivers on the surface nodes -------------------------------------------------------


@pytest.mark.parametrize(
    ("receivers", "field", "text"),
    [
        ({"distances": [0.0, 1.0]}, "model.receivers.distances",
         "1 m is not on the soil mesh (nearest node at 1.2 m); use multiples of hy = 0.6 m"),
        ({"distances": [0.0, 1.2], "x": 0.4}, "model.receivers.x",
         "0.4 m is not on the soil mesh (nearest node at x = 0.6 m); use a multiple of "
         "hx = 0.6 m"),
    ],
)
def test_receivers_off_the_surface_nodes_are_refused(receivers, field, text):
    model = dict(CONFORMANCE_MODEL, receivers=receivers)
    for op in ("validate", "configure"):
        with pytest.raises(InvalidArgument) as info:
            getattr(SoilSolver(), op)(model, XT)
        assert info.value.field == field and info.value.message == f"{field}: {text}"


def test_receivers_on_the_nodes_are_where_they_were_asked():
    model = dict(CONFORMANCE_MODEL, receivers={"distances": [0.0, 0.6, 2.4], "x": -0.6})
    res = SoilSolver().validate(model, XT)
    np.testing.assert_allclose(res.info["receiver_positions"][:3],
                               [[-0.6, 0.0, 0.0], [-0.6, 0.6, 0.0], [-0.6, 2.4, 0.0]],
                               rtol=0, atol=1e-12)
    assert res.info["receiver_names"] == ["y=0", "y=0.6", "y=2.4", "mid_sleeper"]
