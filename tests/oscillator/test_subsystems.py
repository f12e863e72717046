"""Each oscillator subsystem alone, driven by a known input polynomial, against
an independent solution (scipy solve_ivp, DOP853 at rtol = atol = 1e-12).

The solver integrates exactly (matrix exponential of the input-augmented
system), so the only difference left is solve_ivp's own error: with
rtol = atol = 1e-12 over a few macro steps on states of size O(1..10) the
agreement is asserted to 1e-9 absolute (1000x the integrator tolerance to
cover error accumulation over the steps, still ~6 orders below any coupling
error the co-simulation tests measure).
"""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import ROLES, OscillatorSolver
from railcosim.protocol.errors import InvalidArgument, Unsupported
from railcosim.protocol.signals import InputSignal, sample_nodes
from railcosim.protocol.solver import CouplingSpec
from scipy.integrate import solve_ivp

DAMPED = OscillatorParams(d1=0.7, dc=1.3, d2=2.1, x0=(0.02, -0.01), v0=(1.5, -0.5))
UNDAMPED = OscillatorParams(x0=(0.02, -0.01), v0=(1.5, -0.5))
TOL = 1e-9


def make(coupling: str, role: str, p: OscillatorParams, order: int) -> OscillatorSolver:
    r = ROLES[(coupling, role)]
    s = OscillatorSolver()
    s.configure(p.to_mapping(), CouplingSpec(coupling, role, r.inputs, r.outputs, order, 1))
    return s


def poly(c: np.ndarray, s: float) -> float:
    return float(sum(cm * s**m for m, cm in enumerate(c)))


# Input channel polynomials u(t_n + s) = sum c_m s^m, different on every step.
def channel_coeffs(n: int, j: int, order: int) -> np.ndarray:
    base = np.array([0.3 - 0.1 * j + 0.05 * n, -2.0 + j + 0.3 * n, 40.0 - 10.0 * j])
    return base[: order + 1]


def rhs_for(coupling: str, role: str, p: OscillatorParams, us):
    """The subsystem ODE written out independently of the solver's matrices."""

    def f(s, q):
        x, v = q
        if role == "upper":
            x2, v2 = us[0](s), us[1](s)
            a = (-p.k1 * x - p.d1 * v + p.kc * (x2 - x) + p.dc * (v2 - v)) / p.m1
        elif coupling == "x-t":
            a = (-p.k2 * x - p.d2 * v - us[0](s)) / p.m2
        else:
            x1, v1 = us[0](s), us[1](s)
            a = (-p.k2 * x - p.d2 * v - p.kc * (x - x1) - p.dc * (v - v1)) / p.m2
        return [v, a]

    return f


@pytest.mark.parametrize("p", [UNDAMPED, DAMPED], ids=["undamped", "damped"])
@pytest.mark.parametrize("order", [0, 1, 2])
@pytest.mark.parametrize("coupling, role", sorted(ROLES))
def test_subsystem_matches_solve_ivp(coupling, role, order, p):
    H = 0.013
    solver = make(coupling, role, p, order)
    solver.initialize(0.0)
    inp = ROLES[(coupling, role)].inputs[0]
    mass = 0 if role == "upper" else 1
    q = np.array([p.x0[mass], p.v0[mass]])
    n_ch = 1 if inp == "ballast_force" else 2
    for n in range(4):
        t = n * H
        coeffs = [channel_coeffs(n, j, order) for j in range(n_ch)]
        us = [lambda s, c=c: poly(c, s) for c in coeffs]
        # samples at the protocol's nodes of the same polynomials
        nodes = sample_nodes(t, H, order) - t
        if n_ch == 1:
            samples = np.array([[us[0](s)] for s in nodes])
        else:
            samples = np.array([[[us[0](s), us[1](s)]] for s in nodes])
        res = solver.step(t, H, {inp: InputSignal(t, H, samples)})
        sol = solve_ivp(
            rhs_for(coupling, role, p, us), (0.0, H), q, method="DOP853", rtol=1e-12, atol=1e-12
        )
        q = sol.y[:, -1]
        own = "sleeper_motion" if role == "upper" else "ground_motion"
        np.testing.assert_allclose(res.outputs[own][0], q, rtol=0, atol=TOL)
        # the coupling-force outputs use the own state and the input at t+H
        if role == "upper":
            f = p.kc * (us[0](H) - q[0]) + p.dc * (us[1](H) - q[1])
            np.testing.assert_allclose(res.outputs["ballast_force"], [f], rtol=0, atol=1e-7)
        if coupling == "x-x" and role == "lower":
            f = p.kc * (q[0] - us[0](H)) + p.dc * (q[1] - us[1](H))
            np.testing.assert_allclose(res.outputs["soil_ballast_force"], [f], rtol=0, atol=1e-7)


def test_ballast_force_sign_is_compression_positive_downward():
    # Sleeper (mass 1) 1 cm below its rest, ground at rest: the coupling spring
    # is compressed and pushes the ground DOWN, so f > 0 (railcosim.protocol.variables).
    p = OscillatorParams(x0=(-0.01, 0.0), v0=(0.0, 0.0))
    up = make("x-t", "upper", p, 0)
    out = up.initialize(0.0)
    assert out["ballast_force"][0] == pytest.approx(p.kc * 0.01)
    # ... and the same force accelerates mass 2 downward when it is the lower's input
    lo = make("x-t", "lower", OscillatorParams(x0=(0, 0), v0=(0, 0)), 0)
    lo.initialize(0.0)
    r = lo.step(0.0, 1e-3, {"ballast_force": InputSignal(0.0, 1e-3, np.array([[1.0]]))})
    assert r.outputs["ground_motion"][0, 1] < 0.0


@pytest.mark.parametrize("coupling, role", sorted(ROLES))
def test_save_restore_is_bit_identical(coupling, role):
    s = make(coupling, role, DAMPED, 2)
    s.initialize(0.0)
    inp = ROLES[(coupling, role)].inputs[0]
    shape = (3, 1) if inp == "ballast_force" else (3, 1, 2)
    samples = np.linspace(0.1, 0.9, int(np.prod(shape))).reshape(shape)
    s.step(0.0, 0.01, {inp: InputSignal(0.0, 0.01, samples)})
    state = s.save()
    a = s.step(0.01, 0.01, {inp: InputSignal(0.01, 0.01, samples * 2)}).outputs
    s.restore(state)
    b = s.step(0.01, 0.01, {inp: InputSignal(0.01, 0.01, samples * 2)}).outputs
    for k in a:
        assert a[k].tobytes() == b[k].tobytes()


def test_unknown_parameter_is_named():
    with pytest.raises(InvalidArgument, match=r"model\.k3"):
        OscillatorParams.from_mapping({"k3": 1.0})


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"m1": 0.0}, "model.m1"),
        ({"kc": -1.0}, "model.kc"),
        ({"x0": [1.0]}, "model.x0"),
        ({"v0": [1.0, float("nan")]}, r"model.v0\[1\]"),
        ({"k1": "10"}, "model.k1"),
    ],
)
def test_invalid_parameter_is_named(bad, field):
    with pytest.raises(InvalidArgument, match=field):
        OscillatorParams.from_mapping(bad)


@pytest.mark.parametrize(
    ("inputs", "outputs", "code", "field"),
    [
        # a catalogue variable the role cannot take or provide: UNSUPPORTED, indexed
        (("sleeper_motion",), ("ground_motion",), Unsupported, "coupling.inputs[0]"),
        (("ballast_force",), ("ground_motion", "soil_ballast_force"), Unsupported,
         "coupling.outputs[1]"),
        # a name outside the catalogue: INVALID_ARGUMENT at the same kind of field
        (("ballast_force", "no_such"), ("ground_motion",), InvalidArgument, "coupling.inputs[1]"),
        (("ballast_force",), ("no_such",), InvalidArgument, "coupling.outputs[0]"),
        # the one input the role needs, left out
        ((), ("ground_motion",), InvalidArgument, "coupling.inputs"),
    ],
)
def test_wrong_variables_for_role_are_refused(inputs, outputs, code, field):
    spec = CouplingSpec("x-t", "lower", inputs, outputs, 0, 1)
    for op in (OscillatorSolver().configure, OscillatorSolver().validate):
        with pytest.raises(InvalidArgument) as info:
            op({}, spec)
        assert type(info.value) is code and info.value.field == field


def test_conformance_example_is_a_valid_configure_payload():
    ex = OscillatorSolver.CAPABILITIES.extra["conformance"]
    s = OscillatorSolver()
    res = s.configure(ex["model"], CouplingSpec.from_wire(ex["coupling"]))
    assert res.n_points == 1


def test_outputs_before_any_input_and_the_feedthrough_at_t_plus_h():
    # PROTOCOL.md §5.3: at t0 the other mass's initial state (the model's x0, v0) stands in
    # for the input; §5.4: after a step the ballast force uses the input polynomial at t + H.
    r = ROLES[("x-t", "upper")]
    s = OscillatorSolver()
    s.configure({"dc": 2.0}, CouplingSpec("x-t", "upper", r.inputs, r.outputs, 1, 1))
    out = s.initialize(0.0)
    assert out["sleeper_motion"].tolist() == [[0.0, 100.0]]
    assert out["ballast_force"].tolist() == [100.0 * (0.0 - 0.0) + 2.0 * (-100.0 - 100.0)]
    samples = np.array([[[0.0, -100.0]], [[-0.99, -98.0]]])  # at t and at t + H
    out = s.step(0.0, 0.01, {"ground_motion": InputSignal(0.0, 0.01, samples)}).outputs
    x1, v1 = out["sleeper_motion"][0]
    assert out["ballast_force"][0] == pytest.approx(100.0 * (-0.99 - x1) + 2.0 * (-98.0 - v1),
                                                    rel=1e-12)
    r = ROLES[("x-x", "lower")]
    s = OscillatorSolver()
    s.configure({"x0": [0.1, 0.3], "dc": 2.0},
                CouplingSpec("x-x", "lower", r.inputs, r.outputs, 0, 1))
    out = s.initialize(0.0)
    assert out["ground_motion"].tolist() == [[0.3, -100.0]]
    assert out["soil_ballast_force"][0] == pytest.approx(100.0 * (0.3 - 0.1) + 2.0 * -200.0)
