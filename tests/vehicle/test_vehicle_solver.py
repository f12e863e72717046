"""The VehicleSolver as the protocol sees it: outputs, signs, coupling types, rollback,
failures that leave the state untouched, and bad inputs.

References: the ballast law of the paper's Eq. 4 (force on the soil, down +,
relative to static), rigid-body translation of the whole track (a uniform
ground uplift must end with every sleeper lifted by the same amount and no
dynamic ballast force), and bitwise equality for save/restore.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import railcosim.vehicle_server as vehicle_server
from railcosim.protocol.errors import BadShape, InvalidArgument, NonFinite, SolverFailure
from railcosim.protocol.signals import InputSignal
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, MONITORED
from vehicle_helpers import SHORT, make_solver, merged, run, step

START = merged(SHORT, {"wheelset": {"x0": -4.5}})
XS = np.linspace(-3.0, 3.0, 11)


def wave(t: float) -> np.ndarray:
    w = 2 * np.pi * 60.0
    g = np.empty((11, 2))
    g[:, 0] = 2e-5 * np.sin(w * t - 2 * XS)
    g[:, 1] = 2e-5 * w * np.cos(w * t - 2 * XS)
    return g


def dip_profile(depth: float = 2e-3) -> dict:
    """A cosine dip 0.4 m long centred at x = -2 m (loses contact at 300 km/h)."""
    xs = np.linspace(-3.0, -1.0, 41)
    r = np.where(abs(xs + 2.0) < 0.2, -depth * 0.5 * (1 + np.cos(2 * np.pi * (xs + 2.0) / 0.4)),
                 0.0)
    return {"x": xs.tolist(), "r": r.tolist()}


def test_initial_outputs_are_the_static_state():
    s, res = make_solver(START)
    out = s.outputs()
    assert set(out) == set(COUPLING_OUTPUTS) | set(MONITORED)
    assert set(res.outputs) == set(out)
    for name, info in res.outputs.items():
        assert out[name].shape == info.shape and out[name].dtype == np.float64
    assert not out["ballast_force"].any() and not out["sleeper_motion"].any()
    assert out["wheel_displacement"][0] == 0.0
    P = s.model.params.static_wheel_load
    assert out["contact_force"][0] == pytest.approx(P, rel=1e-12)
    assert out["wheel_position"][0] == -4.5
    st = s.static
    assert out["wheel_displacement_absolute"][0] == st.q[s.model.dofs.wheel]
    assert out["rail_deflection_under_wheel"][0] < 0.0  # pressed down


def test_both_coupling_types_give_the_same_outputs():
    a, _ = make_solver(START, coupling="x-t", order=2)
    b, _ = make_solver(START, coupling="x-x", order=2)
    ra = run(a, 5, 1e-3, wave, order=2, record=(*COUPLING_OUTPUTS, "contact_force"))
    rb = run(b, 5, 1e-3, wave, order=2, record=(*COUPLING_OUTPUTS, "contact_force"))
    for name in (*COUPLING_OUTPUTS, "contact_force"):
        assert np.array_equal(ra[name], rb[name])


def test_ballast_force_is_eq4_relative_to_static_and_positive_downward():
    """Right after the ground jumps up by u (and moves up at u'), the sleepers have not
    moved yet: the ballast is compressed, force on the soil = k_b u + d_b u' > 0."""
    s, _ = make_solver(SHORT)
    kb, db = s.model.params.ballast.k, s.model.params.ballast.d
    u, du = 1e-4, 1e-2
    r = step(s, 0.0, 1e-7, lambda t: np.tile([u, du], (11, 1)))
    expected = kb * u + db * du  # 2950 N
    assert r.outputs["ballast_force"] == pytest.approx(np.full(11, expected), rel=1e-3)
    # and at any time the reported force is Eq. 4 of the reported motions and the input
    s, _ = make_solver(START, order=1)
    for n in range(4):
        r = step(s, n * 1e-3, 1e-3, wave, order=1)
    g = wave(4e-3)
    sm = r.outputs["sleeper_motion"]
    bf = kb * (g[:, 0] - sm[:, 0]) + db * (g[:, 1] - sm[:, 1])
    assert np.allclose(r.outputs["ballast_force"], bf, rtol=1e-12, atol=1e-9)


def test_uniform_ground_uplift_lifts_the_track_rigidly():
    """All sleepers on the coupled ground, ground raised by u: at rest again, every
    sleeper is up by u and the dynamic ballast force is zero (a rigid translation)."""
    model = merged(SHORT, {"sleeper": {"n_start": 0, "n_end": 0},
                           "contact": {"model": "moving_force"},
                           "wheelset": {"speed": 1e-6, "x0": -2.0}})
    s, _ = make_solver(model)
    u = 1e-4
    out = run(s, 100, 1e-3, lambda t: np.tile([u, 0.0], (11, 1)),
              record=("sleeper_motion", "ballast_force"))
    last = out["sleeper_motion"][-1]
    assert np.allclose(last[:, 0], u, rtol=1e-3)
    assert np.allclose(last[:, 1], 0.0, atol=1e-3 * u * 100)
    assert np.allclose(out["ballast_force"][-1], 0.0, atol=1e-3 * s.model.params.ballast.k * u)
    q = s.state_vectors[0] - s.static.q
    assert np.allclose(q[s.model.dofs.rail_w], u, rtol=1e-3)  # the rail went up with them


def test_loss_of_contact_is_reported():
    s, _ = make_solver(merged(START, {"profile": dip_profile()}))
    out = run(s, 60, 1e-3, None, record=("contact_force", "loss_of_contact", "wheel_position"))
    lost = out["loss_of_contact"][:, 0] == 1.0
    assert lost.any()
    x_lost = out["wheel_position"][lost, 0]
    assert x_lost.min() > -2.3 and x_lost.max() < 0.0  # over and after the dip
    assert s.finalize()["lost_contact_steps"] == int(lost.sum())


def test_save_restore_repeats_bit_for_bit():
    s, _ = make_solver(merged(START, {"profile": dip_profile()}), order=2)
    run(s, 20, 1e-3, wave, order=2)
    saved = s.save()
    names = (*COUPLING_OUTPUTS, *MONITORED)
    first = run(s, 25, 1e-3, wave, order=2, record=names)  # through the dip: contact lost
    assert first["loss_of_contact"].any()
    end_state = s.state_vectors
    for _ in range(2):
        s.restore(saved)
        again = run(s, 25, 1e-3, wave, order=2, record=names)
        for name in names:
            assert again[name].tobytes() == first[name].tobytes(), name
        assert again["microsteps"] == first["microsteps"]
        for x, y in zip(s.state_vectors, end_state, strict=True):
            assert x.tobytes() == y.tobytes()


def _unchanged(s, before_t, before_out, before_state):
    assert s.time == before_t
    for name, a in s.outputs().items():
        assert a.tobytes() == before_out[name].tobytes()
    for x, y in zip(s.state_vectors, before_state, strict=True):
        assert x.tobytes() == y.tobytes()


def test_wheel_leaving_the_rail_fails_and_leaves_the_state():
    s, _ = make_solver(merged(SHORT, {"wheelset": {"x0": 4.0}}))  # rail ends at 4.8 m
    run(s, 3, 1e-3)
    t, out, state = s.time, dict(s.outputs()), s.state_vectors
    with pytest.raises(SolverFailure) as exc:
        step(s, t, 0.02)  # 1.67 m further: off the rail
    err = exc.value
    assert "left the rail" in err.message and "rail on [-4.8, 4.8]" in err.message
    assert t < err.details["t"] <= t + 0.02 and err.details["wheel_position"] > 4.8
    _unchanged(s, t, out, state)
    step(s, t, 1e-3)  # a step that stays on the rail still works
    assert s.time == pytest.approx(t + 1e-3)


@pytest.mark.parametrize(
    ("integrator", "says"),
    [({"tolerance": 1e-15, "max_halvings": 2}, "local error above the tolerance"),
     ({"newton_max_iterations": 1, "newton_tolerance": 1e-13}, "Newton")],
    ids=["tolerance", "newton"],
)
def test_solver_failure_names_the_reason_and_leaves_the_state(integrator, says):
    s, _ = make_solver(merged(START, {"integrator": integrator}))
    t, out, state = s.time, dict(s.outputs()), s.state_vectors
    with pytest.raises(SolverFailure) as exc:
        step(s, t, 1e-3)
    assert says in exc.value.message
    assert "t = " in exc.value.message and exc.value.details["reason"]
    _unchanged(s, t, out, state)


def test_bad_inputs_are_refused_and_the_solver_does_not_advance():
    s, _ = make_solver(START)
    t = s.time
    with pytest.raises(BadShape):
        s.step(t, 1e-3, {"ground_motion": InputSignal(t, 1e-3, np.zeros((1, 12, 2)))})
    with pytest.raises(BadShape):
        s.step(t, 1e-3, {"ground_motion": InputSignal(t, 1e-3, np.zeros((1, 11)))})
    bad = np.zeros((1, 11, 2))
    bad[0, 3, 1] = np.nan
    with pytest.raises(NonFinite):
        s.step(t, 1e-3, {"ground_motion": InputSignal(t, 1e-3, bad)})
    with pytest.raises(InvalidArgument):
        s.step(t, 1e-3, {})
    assert s.time == t


def test_rigid_ground_without_inputs_equals_zero_ground_motion():
    a, _ = make_solver(START, ground=False)
    b, _ = make_solver(START, ground=True)
    ra = run(a, 5, 1e-3, record=("contact_force", "ballast_force"))
    rb = run(b, 5, 1e-3, record=("contact_force", "ballast_force"))
    assert np.array_equal(ra["contact_force"], rb["contact_force"])
    assert np.array_equal(ra["ballast_force"], rb["ballast_force"])


def test_finalize_summary():
    s, res = make_solver(START)
    run(s, 3, 1e-3)
    summary = s.finalize()
    assert summary["steps"] == 3 and summary["microsteps"] >= 3
    assert summary["dof"] == res.info["dof"]
    assert summary["contact_force_min"] <= summary["contact_force_max"]
    assert s.model is None and s.integrator is None  # buffers released (Solver rule 9)
    # a new session configures afresh and runs again
    s.configure(dict(START), s.coupling)
    s.initialize(0.0)
    step(s, 0.0, 1e-3)


def test_the_physics_does_not_import_zmq():
    """Only the serving layer (cli.py, __main__.py) may reach ZeroMQ: the physics knows no
    transport.

    A source check: ``protocol/__init__`` itself loads the client and server,
    so at run time any ``protocol.*`` import brings zmq into the process.
    """
    package = Path(vehicle_server.__file__).parent
    serving = {"cli.py", "__main__.py"}
    networked = ("zmq", "railcosim.protocol.server", "railcosim.protocol.client",
                 "railcosim.protocol.transport",
                 "railcosim.protocol.serve_cli", "railcosim.protocol.testing")
    for path in sorted(package.glob("*.py")):
        if path.name in serving:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith(networked), f"{path.name} imports {name}"


def test_a_refused_reconfigure_leaves_the_running_session_intact():
    s, _ = make_solver(START)
    step(s, 0.0, 1e-3)
    model, spec = s.model, s.coupling
    with pytest.raises(InvalidArgument, match=r"rail\.E"):
        s.configure(merged(START, {"rail": {"E": -1.0}}), spec)
    with pytest.raises(InvalidArgument, match="n_points"):
        s.configure(START, type(spec)(**{**spec.__dict__, "n_points": 12}))
    assert s.model is model and s.coupling is spec
    step(s, 1e-3, 1e-3)
    assert s.time == pytest.approx(2e-3)
