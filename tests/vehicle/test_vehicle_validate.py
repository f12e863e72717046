"""The vehicle's model schema against its parser, ``validate`` against ``configure``, and
the coupling interface it declares.

The schema must state exactly what the parser enforces: every counterexample the schema
yields for a valid model (one per type, bound, enum, length, required and unknown key of
every value present) must be refused by ``validate`` naming that very dotted path, as the
conformance kit checks against a live server. ``validate`` must answer what
``configure`` answers (points, outputs, interface, info but what needs the assembled
matrices) and change nothing. The interface is the coupling-zone sleepers at (x_i, 0, 0),
the same floats as ``point_positions``, with the sleeper spacing and the ballast element.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument, Unsupported
from railcosim.protocol.schema import (
    counterexamples,
    defaults,
    refusal_mismatches,
    violations,
)
from railcosim.protocol.solver import CouplingSpec
from railcosim.vehicle_server.parameters import VehicleParams
from railcosim.vehicle_server.schema import MODEL_SCHEMA
from railcosim.vehicle_server.solver import (
    COUPLING_OUTPUTS,
    MONITORED,
    VehicleSolver,
    example_configure,
)
from vehicle_helpers import SHORT, merged, run

EXAMPLE = example_configure("x-t", 1)
XT = CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS, 1)
XX = CouplingSpec("x-x", "upper", ("ground_motion",), COUPLING_OUTPUTS, 1)
#: Every section and key written out, with a profile of several samples.
FULL = {**VehicleParams().to_mapping(),
        "profile": {"x": [-30.0, 0.0, 30.0], "r": [0.0, 1e-5, 0.0]}}
FULL["wheelset"]["x0"] = -29.0


def test_the_schema_is_published_and_the_examples_conform():
    caps = VehicleSolver().capabilities
    assert caps.model_schema is MODEL_SCHEMA
    assert caps.to_wire()["model_schema"] == MODEL_SCHEMA
    for model in (EXAMPLE["model"], FULL, {}, defaults(MODEL_SCHEMA)):
        assert violations(model, MODEL_SCHEMA) == [], model
        VehicleSolver().validate(model, XT)


def test_the_schema_defaults_are_the_parserdefaults():
    assert VehicleParams.from_mapping(defaults(MODEL_SCHEMA)) == VehicleParams()


@pytest.mark.parametrize("name", ["example", "full"])
def test_every_counterexample_of_the_schema_is_refused_at_its_path(name):
    model = EXAMPLE["model"] if name == "example" else FULL
    solver = VehicleSolver()
    tried, wrong = refusal_mismatches(lambda m: solver.validate(m, XT), model,
                                      MODEL_SCHEMA)
    assert tried > 150
    assert not wrong, "\n".join(wrong)
    cases = list(counterexamples(model, MODEL_SCHEMA))
    covered = {path.split("[")[0] for path, _, _ in cases}
    for section, sub in MODEL_SCHEMA["properties"].items():
        if section in model and "properties" in sub:
            assert {f"model.{section}.{k}" for k in model[section]} <= covered


@pytest.mark.parametrize("coupling", [XT, XX])
def test_validate_answers_what_configure_answers(coupling):
    model = merged(SHORT, {"wheelset": {"x0": -4.0}, "sleeper": {"spacing": 0.55}})
    checked = VehicleSolver().validate(model, coupling)
    configured = VehicleSolver().configure(model, coupling)
    assert checked.n_points == configured.n_points == 11
    assert checked.outputs == configured.outputs
    assert checked.point_positions.tobytes() == configured.point_positions.tobytes()
    a, b = checked.interface, configured.interface
    assert a.coordinates.tobytes() == b.coordinates.tobytes()
    assert (a.kind, a.spacing, a.element) == (b.kind, b.spacing, b.element)
    assert set(configured.info) - set(checked.info) == {"half_bandwidth"}
    assert {k: configured.info[k] for k in checked.info} == checked.info


def test_validate_without_a_coupling_checks_the_model_alone():
    res = VehicleSolver().validate(EXAMPLE["model"])
    assert res.n_points == 5 and res.interface.n_points == 5
    with pytest.raises(InvalidArgument) as info:
        VehicleSolver().validate({"rail": {"E": -1.0}})
    assert info.value.field == "model.rail.E"


@pytest.mark.parametrize(
    ("coupling", "field", "kind"),
    [
        (CouplingSpec("x-t", "upper", ("ballast_force",), COUPLING_OUTPUTS),
         "coupling.inputs[0]", Unsupported),
        (CouplingSpec("x-t", "upper", ("ground_motion",), ("ground_motion",)),
         "coupling.outputs[0]", Unsupported),
        (CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS, 0, 7),
         "coupling.n_points", InvalidArgument),
    ],
)
def test_validate_refuses_a_coupling_as_configure_does(coupling, field, kind):
    for op in ("validate", "configure"):
        with pytest.raises(kind) as info:
            getattr(VehicleSolver(), op)(EXAMPLE["model"], coupling)
        assert info.value.field == field and type(info.value) is kind


def test_validate_leaves_a_configured_solver_as_it_was():
    s = VehicleSolver()
    res = s.configure(merged(SHORT, {"wheelset": {"x0": -4.5}}), XT)
    s.initialize(0.0)
    run(s, 3, 1e-3)
    q, v, a = s.state_vectors
    before = (s.coupling, s.config, s.model, s.integrator, s.time, dict(s.counters))
    other = s.validate(merged(SHORT, {"sleeper": {"n_coupling": 21}}), XT)
    with pytest.raises(InvalidArgument):
        s.validate({"rail": {"E": 0.0}}, XT)
    assert other.n_points == 21 and s.config is res
    assert (s.coupling, s.config, s.model, s.integrator, s.time, dict(s.counters)) == before
    for x, y in zip((q, v, a), s.state_vectors, strict=True):
        assert x.tobytes() == y.tobytes()
    # it runs on as if nothing had happened: the same steps as a twin that never validated
    twin = VehicleSolver()
    twin.configure(merged(SHORT, {"wheelset": {"x0": -4.5}}), XT)
    twin.initialize(0.0)
    run(twin, 3, 1e-3)
    names = (*COUPLING_OUTPUTS, *MONITORED)
    ours, theirs = run(s, 2, 1e-3, record=names), run(twin, 2, 1e-3, record=names)
    for key in names:
        assert ours[key].tobytes() == theirs[key].tobytes(), key


def test_the_interface_is_the_coupling_sleepers_on_their_ballast():
    model = merged(SHORT, {"sleeper": {"spacing": 0.65}, "ballast": {"k": 3e7, "d": 5e4}})
    s = VehicleSolver()
    res = s.configure(model, XX)
    iface = res.interface
    assert iface.kind == "sleeper" and iface.n_points == res.n_points == 11
    assert iface.spacing == 0.65
    assert iface.element == {"stiffness": 3e7, "damping": 5e4}
    dm = s.model.dofs
    assert iface.positions.tobytes() == dm.sleeper_x[dm.coupling].tobytes()
    assert iface.positions.tobytes() == res.point_positions.tobytes()
    assert not iface.coordinates[:, 1:].any()
    # equally spaced, centred on the middle sleeper: what a lower solver may build on
    i = np.arange(11)
    assert iface.positions.tobytes() == ((i - 5.0) * 0.65).tobytes()
    # and it survives the wire unchanged
    wire = copy.deepcopy(iface.to_wire())
    back = type(iface).from_wire(wire)
    assert back.coordinates.tobytes() == iface.coordinates.tobytes()
    assert (back.kind, back.spacing, back.element) == (iface.kind, iface.spacing, iface.element)
