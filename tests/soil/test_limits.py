"""Bounded resources of the soil: a box too large refused from its size before anything is
allocated (naming the key that makes it large, the estimate against the limit), the
memory limit a peer cannot raise, the microsteps one step may take, and the stop request
seen between microsteps.

Time is bounded without timing anything: a refusal that traces at most :data:`PEAK`
bytes (tracemalloc) has built no mesh, whatever the box; a hang would be caught by the
extreme-value sweep's timeouts (:mod:`tests.soil.test_extreme_values`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tracemalloc

import numpy as np
import pytest
from click.testing import CliRunner
from railcosim.protocol import serve_cli
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec, Interface
from railcosim.soil_server import system
from railcosim.soil_server.cli import serve_command
from railcosim.soil_server.mesh import build_mesh, graded_depths, node_counts, size_values
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.solver import CONFORMANCE_MODEL, SoilSolver

XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
H = 1e-3
#: Bytes a refusal may trace: the parameters and the message, no grid.
PEAK = 2 * 2**20
#: A server cap for the tests that name keys: the same answer on any machine.
CAP = 4e9
#: The quick scenario's soil section (scenarios/quick.toml) and its receivers.
QUICK = {"material": "soft",
         "mesh": {"element_size": 0.6, "margin_x": 3.0, "half_width": 16.0, "depth": 10.0},
         "receivers": {"distances": [0.0, 1.2, 2.4, 12.0], "x": 0.0, "sample_every": 1}}


def _with(model, **mesh):
    m = copy.deepcopy(model)
    m["mesh"] = {**m["mesh"], **mesh}
    return m


def _refusal(solver, op, model, coupling=XT):
    """The InvalidArgument ``op`` raises for ``model``, and the bytes it traced."""
    tracemalloc.start()
    try:
        with pytest.raises(InvalidArgument) as info:
            getattr(solver, op)(model, coupling)
        return info.value, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


# ---- the box's size, before anything is built ------------------------------------------


@pytest.mark.parametrize("h", [0.005, 0.0005, 1e-300])
@pytest.mark.parametrize("op", ["validate", "configure"])
def test_an_element_size_too_fine_is_refused_from_the_estimate_without_allocating(op, h):
    exc, peak = _refusal(SoilSolver(), op, _with(QUICK, element_size=h))
    assert type(exc) is InvalidArgument and exc.field == "model.mesh.element_size"
    assert peak < PEAK
    d = exc.details
    assert d["estimate_bytes"] > d["limit_bytes"] and d["limit_source"]
    assert d["dofs"] >= 3 * 16.0 / h * 10.0 / h  # the DOF count said, not a truncated int
    assert "GiB" in exc.message and "over the limit of" in exc.message


@pytest.mark.parametrize(("mesh", "field"), [
    ({"depth": 1e300}, "model.mesh.depth"),
    ({"depth": 1e300, "grade_below": 2.0}, "model.mesh.depth"),
    ({"depth": 1e9, "grade_below": 2.0, "grade_ratio": 1.01}, "model.mesh.depth"),
    ({"half_width": 1e300}, "model.mesh.half_width"),
    ({"margin_x": 1e6}, "model.mesh.margin_x"),
    ({"element_size": None, "f_max": 1e4}, "model.mesh.f_max"),
    ({"element_size": None, "f_max": 25.0, "elements_per_wavelength": 1e300},
     "model.mesh.elements_per_wavelength"),
    ({"element_size": [0.6, 0.6, 1e-4]}, "model.mesh.element_size"),
    # A deep box whose layers barely grow: the ratio's default would grade it to fit.
    ({"grade_below": 2.0, "grade_ratio": 1.0000001, "grade_max": 1e300, "depth": 1e8},
     "model.mesh.grade_ratio"),
    ({"grade_below": 2.0, "grade_max": 0.6, "depth": 1e5}, "model.mesh.depth"),
])
def test_the_refusal_names_the_key_that_makes_the_box_large(mesh, field):
    exc, peak = _refusal(SoilSolver(memory_cap=CAP), "validate", _with(QUICK, **mesh))
    assert exc.field == field, str(exc)
    assert peak < PEAK


def test_a_zone_too_long_is_refused_at_its_count_or_at_the_interface():
    solver = SoilSolver(memory_cap=CAP)
    model = dict(copy.deepcopy(QUICK), track={"n_coupling": 99_999, "spacing": 0.6})
    exc, _ = _refusal(solver, "validate", model)
    assert exc.field == "model.track.n_coupling"
    n = 99_999
    x = (np.arange(n) - (n - 1) / 2.0) * 0.6
    iface = Interface(np.column_stack([x, np.zeros(n), np.zeros(n)]), "sleeper", 0.6,
                      {"stiffness": 25.5e6, "damping": 40e3})
    exc, _ = _refusal(solver, "validate", QUICK, dataclasses.replace(XT, interface=iface))
    assert exc.field == "coupling.interface.coordinates"
    model = dict(copy.deepcopy(QUICK), footprint={"length_x": 1e5, "width_y": 1.2})
    assert _refusal(solver, "validate", model)[0].field == "model.footprint.length_x"
    with pytest.raises(InvalidArgument) as info:
        solver.validate(dict(copy.deepcopy(QUICK), track={"n_coupling": 100_001}), XT)
    assert info.value.field == "model.track.n_coupling"


def test_the_estimate_is_the_mesh_uniform_and_a_lower_bound_graded():
    for mesh in ({}, {"x_symmetry": True, "element_size": [0.3, 0.6, 0.9]},
                 {"element_size": None, "f_max": 30.0}):
        p = SoilParameters.from_mapping(_with(QUICK, **mesh))
        built = build_mesh(p.material, p.mesh, p.track)
        assert node_counts(p.material, size_values(p.mesh, p.track)) == built.n
    rng = np.random.default_rng(3)
    for _ in range(300):
        hz = float(rng.choice([0.05, 0.1, 0.3, 0.6]))
        depth = float(rng.uniform(1.0, 40.0))
        mesh = {"element_size": [0.6, 0.6, hz], "depth": depth,
                "grade_below": float(rng.uniform(0.05, 0.95)) * depth,
                "grade_ratio": float(rng.uniform(1.001, 2.0)),
                "grade_max": hz * float(rng.uniform(1.0, 20.0))}
        p = SoilParameters.from_mapping(_with(QUICK, **mesh))
        nz = build_mesh(p.material, p.mesh, p.track).nz
        est = node_counts(p.material, size_values(p.mesh, p.track))[2]
        assert nz - 4 <= est <= nz, mesh


def _graded_layers_summing_every_time(hz, depth, below, ratio, h_max):
    """The layers of graded_depths as it chose them by summing the whole list each time."""
    total = math.ceil(depth / hz - 1e-9) * hz
    layers = [hz] * max(2, math.ceil(below / hz - 1e-9))
    t = hz
    while sum(layers) < total - 1e-9 * total:
        t = min(t * ratio, h_max)
        layers.append(t)
    return len(layers)


def test_graded_depths_choose_the_layers_summing_the_list_did():
    rng = np.random.default_rng(7)
    for _ in range(200):
        hz = float(rng.choice([0.01, 0.1, 0.3]))
        depth = float(rng.uniform(2.0, 30.0))
        args = (hz, depth, float(rng.uniform(0.1, 0.9)) * depth, float(rng.uniform(1.0001, 1.5)),
                hz * float(rng.uniform(1.0, 3.0)))
        d = graded_depths(*args)
        n = _graded_layers_summing_every_time(*args)
        assert len(d) - 1 in (n, n - 1), args  # n layers, or one fewer scaled up
    # 20,000 layers: summing the list every layer would be 2e8 additions.
    d = graded_depths(0.01, 200.0, 1.0, 1.001, 0.01 * 1.001 ** 2)
    assert len(d) > 19_000 and d[-1] == 200.0 and np.all(np.diff(d) > 0)


# ---- the memory limit -----------------------------------------------------------------


def test_a_model_can_lower_the_limit_but_not_raise_it(monkeypatch):
    small = copy.deepcopy(CONFORMANCE_MODEL)
    need = SoilSolver().validate(small, XT).info["memory_estimate_bytes"]
    exc, _ = _refusal(SoilSolver(), "validate", _with(small, memory_limit=need / 2))
    assert exc.field == "model.mesh.memory_limit"
    assert exc.details["limit_source"] == "model.mesh.memory_limit"
    # The server's cap holds whatever the model asks.
    exc, _ = _refusal(SoilSolver(memory_cap=need / 2), "configure",
                      _with(small, memory_limit=1e300))
    assert exc.details["limit_bytes"] == need / 2
    assert exc.details["limit_source"] == "the server's memory cap"
    assert SoilSolver(memory_cap=need).validate(small, XT).n_points == 3
    # Without a cap: 80 % of the available memory, which the model cannot pass either.
    monkeypatch.setattr(system, "_available_memory", lambda: need)
    exc, _ = _refusal(SoilSolver(), "validate", _with(small, memory_limit=1e300))
    assert exc.details["limit_bytes"] == 0.8 * need
    assert exc.details["limit_source"] == "80 % of the available memory"


def test_serve_soil_passes_its_memory_cap_to_the_solver(monkeypatch):
    seen = {}
    monkeypatch.setattr(serve_cli, "_serve",
                        lambda factory, opts, kwargs: seen.update(factory=factory, **kwargs))
    result = CliRunner().invoke(serve_command, ["--memory-cap", "5e8"])
    assert result.exit_code == 0, result.output
    assert seen["memory_cap"] == 5e8 and seen["factory"](memory_cap=5e8).memory_cap == 5e8
    result = CliRunner().invoke(serve_command, ["--memory-cap", "0"])
    assert result.exit_code == 2
    seen.clear()
    CliRunner().invoke(serve_command, [])
    assert seen["memory_cap"] is None


# ---- microsteps per step ------------------------------------------------------------------


def _force(t, h, n=3):
    return {"ballast_force": InputSignal(t, h, np.full((1, n), 1e4))}


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_a_step_of_more_microsteps_than_allowed_is_refused_before_it_starts(kind):
    model = copy.deepcopy(CONFORMANCE_MODEL)
    model["integrator"].update(kind=kind, max_microsteps=4)
    s = SoilSolver()
    s.configure(model, XT)
    s.initialize(0.0)
    dt = s.integrator.dt
    assert s.step(0.0, 4 * dt, _force(0.0, 4 * dt)).microsteps == 4  # the limit itself
    before = (s.time, s.integrator.displacement(), s.integrator.velocity(), s.integrator.count)
    for h in (4.5 * dt, 1e3):
        tracemalloc.start()
        try:
            with pytest.raises(InvalidArgument) as info:
                s.step(s.time, h, _force(s.time, h))
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert info.value.field == "H" and "max_microsteps = 4" in info.value.message
        assert info.value.details["max_microsteps"] == 4
        assert peak < PEAK  # no receiver buffers for a million microsteps
    assert s.time == before[0] and s.integrator.count == before[3]
    assert s.integrator.displacement().tobytes() == before[1].tobytes()
    assert s.integrator.velocity().tobytes() == before[2].tobytes()


def test_the_default_allows_a_thousand_microsteps():
    s = SoilSolver()
    assert s.validate(CONFORMANCE_MODEL, XT).n_points == 3
    assert SoilParameters().integrator.max_microsteps == 1000
    with pytest.raises(InvalidArgument) as info:
        s.validate(dict(copy.deepcopy(CONFORMANCE_MODEL),
                        integrator={"max_microsteps": 0}), XT)
    assert info.value.field == "model.integrator.max_microsteps"


# ---- a stop request between microsteps --------------------------------------------------


class _StopError(Exception):
    pass


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_a_stop_request_is_seen_between_microsteps_and_leaves_the_state(kind):
    model = copy.deepcopy(CONFORMANCE_MODEL)
    model["integrator"]["kind"] = kind
    s, twin = SoilSolver(), SoilSolver()
    for solver in (s, twin):
        solver.configure(model, XT)
        solver.initialize(0.0)
    h = 6 * s.integrator.dt
    calls = []

    def stop_on_the_fourth():
        calls.append(len(calls))
        if len(calls) == 4:
            raise _StopError

    s.check_interrupted = stop_on_the_fourth  # the protocol's hook, checked per microstep
    with pytest.raises(_StopError):
        s.step(0.0, h, _force(0.0, h))
    assert len(calls) == 4 and s.time == 0.0 and s.integrator.count == 0
    assert not np.any(s.integrator.displacement()) and not np.any(s.integrator.velocity())
    del s.check_interrupted
    a, b = s.step(0.0, h, _force(0.0, h)), twin.step(0.0, h, _force(0.0, h))
    for key in a.outputs:
        assert a.outputs[key].tobytes() == b.outputs[key].tobytes(), key


def test_an_interrupted_server_refuses_the_next_step():
    s = SoilSolver()
    s.configure(CONFORMANCE_MODEL, XT)
    s.initialize(0.0)
    s.interrupt()
    with pytest.raises(Exception) as info:
        s.step(0.0, H, _force(0.0, H))
    assert type(info.value).__name__ == "Interrupted" and s.time == 0.0


def test_memory_for_dofs_is_infinite_rather_than_raising():
    assert system.memory_for_dofs(1e300, "hht") == math.inf
    assert system.memory_for_dofs(math.inf, "explicit") == math.inf
    p = SoilParameters()
    mesh = build_mesh(p.material, p.mesh, p.track)
    assert system.memory_estimate(mesh, "hht") == system.memory_for_dofs(mesh.n_dofs, "hht")
