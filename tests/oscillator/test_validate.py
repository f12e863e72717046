"""The oscillator's model schema, its validate and its coupling interface.

The schema (params.MODEL_SCHEMA) must say exactly what OscillatorParams.from_mapping
accepts: checked both ways on drawn models (hypothesis), and on every counterexample
the schema implies, whose dotted path the refusal must name. ``validate`` answers what
``configure`` answers in every role, leaving the solver as it was; the upper declares its
one coupling point, which the lower takes, and the results stay bit-identical with it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from railcosim.oscillator_server.params import MODEL_SCHEMA, OscillatorParams
from railcosim.oscillator_server.solver import ROLES, OscillatorSolver
from railcosim.protocol import schema as js
from railcosim.protocol.errors import InvalidArgument, Unsupported
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import ConfigureResult, CouplingSpec, Interface

DEFAULT = OscillatorParams().to_mapping()
KEYS = sorted(DEFAULT)

_scalars = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.booleans()
    | st.none()
    | st.text(max_size=3)
)
_values = _scalars | st.lists(_scalars, max_size=3) | st.dictionaries(st.text(max_size=2),
                                                                       _scalars, max_size=2)
_models = st.dictionaries(st.sampled_from([*KEYS, "k3", "mass"]), _values, max_size=4)


def _spec(coupling: str, role: str, **kw) -> CouplingSpec:
    r = ROLES[(coupling, role)]
    return CouplingSpec(coupling, role, r.inputs, r.outputs, 1, 1, **kw)


def _refusal(model) -> str | None:
    try:
        OscillatorParams.from_mapping(model)
    except InvalidArgument as exc:
        return exc.field
    return None


@settings(max_examples=300, deadline=None)
@given(_models)
def test_the_schema_says_exactly_what_the_parameters_accept(model):
    bad = js.violations(model, MODEL_SCHEMA)
    field = _refusal(model)
    assert (field is None) == (not bad), (model, bad, field)
    if field is not None:
        assert field in {p for p, _ in bad}, (model, bad, field)


def test_every_counterexample_is_refused_naming_its_path():
    assert js.violations(DEFAULT, MODEL_SCHEMA) == []
    cases = list(js.counterexamples(DEFAULT, MODEL_SCHEMA))
    paths = {p for p, _, _ in cases}
    assert {f"model.{k}" for k in KEYS} | {"model.x0[1]", "model.no_such_key"} <= paths
    for path, model, why in cases:
        assert _refusal(model) == path, (path, why)


def test_the_schema_publishes_units_defaults_and_bounds():
    props = MODEL_SCHEMA["properties"]
    assert props["m1"]["unit"] == "kg" and props["m1"]["exclusiveMinimum"] == 0.0
    assert props["dc"]["unit"] == "N s/m" and props["kc"]["minimum"] == 0.0
    assert props["v0"]["default"] == [100.0, -100.0] and props["x0"]["maxItems"] == 2
    assert {k: v["default"] for k, v in props.items()} == DEFAULT
    assert OscillatorSolver().capabilities.to_wire()["model_schema"] == MODEL_SCHEMA


def _same(a: ConfigureResult, b: ConfigureResult) -> None:
    assert a.n_points == b.n_points and a.outputs == b.outputs and a.info == b.info
    assert np.array_equal(a.point_positions, b.point_positions)
    assert (a.interface is None) == (b.interface is None)
    if a.interface is not None:
        assert a.interface.to_wire() == b.interface.to_wire()


@pytest.mark.parametrize(("coupling", "role"), sorted(ROLES))
def test_validate_answers_what_configure_answers_and_configures_nothing(coupling, role):
    model = {**DEFAULT, "kc": 250.0, "dc": 0.5}
    s = OscillatorSolver()
    checked = s.validate(model, _spec(coupling, role))
    assert s.params is None and s.coupling is None and s.config is None
    _same(checked, s.configure(model, _spec(coupling, role)))
    if role == "upper":  # the mass, at the origin, held by the coupling element
        iface = checked.interface
        assert iface is not None and iface.kind == "mass" and iface.spacing is None
        assert iface.coordinates.tolist() == [[0.0, 0.0, 0.0]]
        assert iface.element == {"stiffness": 250.0, "damping": 0.5}
    else:
        assert checked.interface is None


def test_validate_of_the_model_alone_and_its_refusals():
    s = OscillatorSolver()
    alone = s.validate(DEFAULT)
    assert alone.n_points == 1 and alone.outputs == {} and alone.interface is None
    with pytest.raises(InvalidArgument) as info:
        s.validate({**DEFAULT, "m2": 0.0}, _spec("x-t", "lower"))
    assert info.value.field == "model.m2"
    wrong = dataclasses.replace(_spec("x-t", "lower"), inputs=("sleeper_motion",))
    with pytest.raises(Unsupported) as info:
        s.validate(DEFAULT, wrong)
    assert info.value.field == "coupling.inputs[0]"


def _steps(s: OscillatorSolver, n: int = 4) -> list[bytes]:
    out = []
    for k in range(n):
        t = s.time
        inputs = {name: InputSignal(t, 1e-3, np.full((2, 1, *shape), 1e-3 * (k + 1)))
                  for name, shape in (("ballast_force", ()),)}
        out.append(s.step(t, 1e-3, inputs).outputs["ground_motion"].tobytes())
    return out


def test_validate_during_a_run_leaves_the_solver_bit_for_bit_as_it_was():
    s = OscillatorSolver()
    s.configure(DEFAULT, _spec("x-t", "lower"))
    s.initialize(0.0)
    _steps(s, 2)
    saved = s.save()
    reference = _steps(s)
    s.restore(saved)
    s.validate({**DEFAULT, "k2": 5.0, "x0": [1.0, 2.0]}, _spec("x-x", "upper"))
    with pytest.raises(InvalidArgument):
        s.validate({**DEFAULT, "k2": -5.0}, _spec("x-t", "lower"))
    assert _steps(s) == reference


def test_the_lower_takes_the_upper_s_interface_and_refuses_more_points():
    upper = OscillatorSolver().configure(DEFAULT, _spec("x-t", "upper")).interface
    assert upper is not None
    spec = CouplingSpec.from_wire({**_spec("x-t", "lower").to_wire(),
                                   "interface": upper.to_wire()})
    plain, told = OscillatorSolver(), OscillatorSolver()
    plain.configure(DEFAULT, _spec("x-t", "lower"))
    assert told.validate(DEFAULT, spec).n_points == 1
    told.configure(DEFAULT, spec)
    for s in (plain, told):
        s.initialize(0.0)
    assert _steps(plain) == _steps(told)  # the same results, bit for bit
    two = dataclasses.replace(spec, interface=Interface(np.zeros((2, 3)), "mass"))
    for op in (OscillatorSolver().validate, OscillatorSolver().configure):
        with pytest.raises(InvalidArgument) as info:
            op(DEFAULT, two)
        assert info.value.field == "coupling.interface.coordinates"
