"""Bounded resources of the vehicle: the model's size checked from its counts before
anything is assembled, element matrices that double precision can hold, the microsteps
one step may try, steps refused before the kernel divides by zero, and the stop request
seen between the kernel's calls.

Time is bounded without timing anything: a refusal that traces at most :data:`PEAK`
bytes (tracemalloc) has assembled nothing; a step's work is bounded by counting its
microsteps.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument, SolverFailure
from railcosim.protocol.solver import CouplingSpec
from railcosim.vehicle_server import integrator as kernel
from railcosim.vehicle_server.integrator import S_MICRO, S_REJ, Newmark, Status
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.parameters import MAX_DOF, VehicleParams
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver, check_macro_step
from railcosim.vehicle_server.statics import static_equilibrium
from vehicle_helpers import SHORT, make_solver, merged, step

XT = CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS, 0)
PEAK = 2 * 2**20


def _refusal(op, model):
    tracemalloc.start()
    try:
        with pytest.raises(InvalidArgument) as info:
            getattr(VehicleSolver(), op)(model, XT)
        return info.value, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("op", ["validate", "configure"])
def test_three_hundred_thousand_sleepers_are_refused_from_the_count(op):
    model = {"sleeper": {"n_start": 100_000, "n_coupling": 99_999, "n_end": 100_000}}
    exc, peak = _refusal(op, model)
    assert exc.field == "model.sleeper.n_start" and f"than the {MAX_DOF}" in exc.message
    assert exc.details["dofs"] > MAX_DOF and peak < PEAK
    exc, _ = _refusal(op, {"sleeper": {"n_start": 10, "n_coupling": 81, "n_end": 10**9}})
    assert exc.field == "model.sleeper.n_end"  # the schema's range, before any count


def test_the_largest_model_allowed_is_one_million_dof():
    # 5 n - 1 DOF for n sleepers at two elements per bay: 999,994 for 199,999 sleepers.
    zones = {"n_start": 50_000, "n_coupling": 99_999, "n_end": 50_000}
    assert VehicleParams.from_mapping({"sleeper": zones}).n_dof == 999_994 <= MAX_DOF
    exc, _ = _refusal("validate", {"sleeper": {**zones, "n_end": 50_002}})
    assert exc.field == "model.sleeper.n_coupling" and exc.details["dofs"] == 1_000_004
    assert VehicleSolver().validate({}, XT).info["memory_estimate_bytes"] < 1e6


@pytest.mark.parametrize(("model", "field"), [
    ({"sleeper": {"spacing": 1e300}}, "model.sleeper.spacing"),
    ({"sleeper": {"spacing": 1e-120}}, "model.sleeper.spacing"),
    ({"rail": {"E": 1e-300, "I": 1e-20}}, "model.rail.E"),
    ({"rail": {"rho": 1e-300, "A": 1e-10}}, "model.rail.rho"),
])
def test_element_matrices_beyond_double_precision_are_refused_by_name(model, field):
    exc, peak = _refusal("validate", model)
    assert exc.field == field and "double precision" in exc.message
    assert peak < PEAK


def test_a_rail_too_stiff_for_its_supports_fails_typed_at_initialize():
    s = VehicleSolver()
    s.configure(merged(SHORT, {"rail": {"E": 1e300}}), XT)
    with pytest.raises(SolverFailure) as info:
        s.initialize(0.0)
    assert "not positive definite in double precision" in info.value.message


# ---- steps -------------------------------------------------------------------------------


@pytest.mark.parametrize(("t", "H", "text"), [
    (0.0, 1e-300, "too short"),
    (0.0, 1e-320, "below the time resolution"),
    (1e300, 1e-3, "below the time resolution"),
    (1.7e308, 1e308, "past the largest double"),
])
def test_a_step_the_kernel_cannot_take_is_refused_naming_h(t, H, text):
    p = VehicleParams.from_mapping(SHORT)
    with pytest.raises(InvalidArgument) as info:
        check_macro_step(p, t, H)
    assert info.value.field == "H" and text in info.value.message
    check_macro_step(p, 0.0, 1e-3)
    s, _ = make_solver(SHORT, t0=t)
    before = s.state_vectors
    with pytest.raises(InvalidArgument) as info:
        step(s, t, H)
    assert info.value.field == "H" and s.time == t
    assert all(a.tobytes() == b.tobytes() for a, b in zip(before, s.state_vectors, strict=True))


def test_the_shortest_step_follows_max_halvings():
    p = VehicleParams.from_mapping(merged(SHORT, {"integrator": {"max_halvings": 0}}))
    check_macro_step(p, 0.0, 1e-150)  # 4 / h^2 = 4e300
    with pytest.raises(InvalidArgument) as info:
        check_macro_step(VehicleParams.from_mapping(SHORT), 0.0, 1e-150)
    assert info.value.details["smallest"] > 1e-150


def test_a_step_that_needs_more_microsteps_than_allowed_fails_and_keeps_the_state():
    model = merged(SHORT, {"wheelset": {"x0": -4.5},
                           "integrator": {"tolerance": 1e-13, "max_microsteps": 40}})
    s, _ = make_solver(model)
    before = s.state_vectors
    with pytest.raises(SolverFailure) as info:
        step(s, 0.0, 1e-3)
    assert "max_microsteps" in info.value.message
    assert info.value.details["max_microsteps"] == 40 and s.time == 0.0
    assert all(a.tobytes() == b.tobytes() for a, b in zip(before, s.state_vectors, strict=True))
    stats = s.integrator.stats
    assert stats[S_MICRO] + stats[S_REJ] == 40  # tried, accepted and rejected


def test_fixed_stepping_beyond_the_limit_is_refused_at_validate():
    exc, _ = _refusal("validate", {"integrator": {"adaptive": False, "min_halvings": 17,
                                                  "max_halvings": 20}})
    assert exc.field == "model.integrator.min_halvings" and "2^17" in exc.message
    VehicleSolver().validate({"integrator": {"adaptive": False, "min_halvings": 16,
                                             "max_halvings": 16}}, XT)


def test_the_default_budget_is_never_reached_by_the_default_levels():
    p = VehicleParams()
    m = p.integrator.max_halvings
    assert 2 ** (m + 1) + m < p.integrator.max_microsteps


# ---- the kernel in pieces -----------------------------------------------------------------


def _newmark(pause=None):
    model = VehicleModel.from_mapping(merged(SHORT, {"wheelset": {"x0": -4.5},
                                                     "integrator": {"tolerance": 1e-11}}))
    nm = Newmark(model.kernel_data, 11)
    nm.set_state(static_equilibrium(model).q)
    if pause is not None:
        nm._pause = pause
    return nm


def test_a_step_in_pieces_is_the_step_in_one_call_bit_for_bit():
    whole, pieces = _newmark(), _newmark(pause=1)
    assert whole._pause > 10_000  # one call a step for the short track
    t = 0.0
    ground = np.zeros((1, 11, 2))
    calls = []
    for k in range(10):
        ground[0, :, 0] = 1e-6 * np.sin(k)
        a = whole.advance(t, 1e-3, ground)
        b = pieces.advance(t, 1e-3, ground, lambda: calls.append(1))
        assert a[0] == b[0] == Status.OK
        assert a[1].tobytes() == b[1].tobytes()
        assert whole._rows.tobytes() == pieces._rows.tobytes()
        assert whole.level[0] == pieces.level[0]
        t += 1e-3
    assert len(calls) > 10  # the check ran between the pieces


class _StopError(Exception):
    pass


def test_a_stop_request_between_pieces_leaves_the_state():
    nm = _newmark(pause=2)
    start = nm.save()

    def stop():
        raise _StopError

    with pytest.raises(_StopError):
        nm.advance(0.0, 1e-3, None, stop)
    assert nm._rows.tobytes() == start[0].tobytes() and nm.level[0] == start[1]
    twin = _newmark()
    assert nm.advance(0.0, 1e-3)[0] == twin.advance(0.0, 1e-3)[0] == Status.OK
    assert nm._rows.tobytes() == twin._rows.tobytes()


def test_the_solver_checks_for_a_stop_request_between_pieces():
    s, _ = make_solver(merged(SHORT, {"wheelset": {"x0": -4.5}}))
    s.integrator._pause = 1
    calls = []
    s.check_interrupted = lambda: calls.append(1)  # the protocol's hook
    step(s, 0.0, 1e-3)
    assert len(calls) >= 2  # before the step (the base class) and between the pieces


def test_an_arithmetic_error_in_the_kernel_is_a_typed_failure(monkeypatch):
    s, _ = make_solver(SHORT)
    s.integrator.data.lfac_h[:] = 1.0

    def divide(*args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(kernel, "macro_step", divide)
    with pytest.raises(SolverFailure) as info:
        step(s, 0.0, 1e-3)
    assert "ZeroDivisionError" in info.value.message and s.time == 0.0
    assert not s.integrator.data.lfac_h.any()  # no half-written factor is reused
