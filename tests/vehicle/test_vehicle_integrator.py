"""The Newmark integrator: convergence order 2, the error estimator, the controller.

References: the log-log slope of the error against a 2^3-times finer run
(trapezoidal rule: order 2, asserted +-0.15); for the
estimator, the true local error of one microstep measured against the same
microstep integrated 2^12 times finer from the same state.

The levels of the order test are chosen where h resolves the stiffest mode
of the short track (30.7 kHz: omega h <= 0.4 at H/2^9), i.e. in the
asymptotic range; coarser microsteps are second order only for the resolved
modes, which is what the adaptive controller exploits.
"""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.vehicle_server.integrator import (
    F_TOL,
    I_ADAPT,
    I_MINH,
    S_ERRMAX,
    S_MICRO,
    S_XC,
    Newmark,
    Status,
)
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.statics import static_equilibrium
from vehicle_helpers import SHORT, make_solver, merged, run, step

X = np.linspace(-3.0, 3.0, 11)  # the short track's coupling sleepers


def smooth_ground(t: float) -> np.ndarray:
    """A travelling 80 Hz ground wave of 0.5 mm under the coupling sleepers."""
    w = 2 * np.pi * 80.0
    g = np.empty((11, 2))
    g[:, 0] = 5e-4 * np.sin(w * t - X)
    g[:, 1] = 5e-4 * w * np.cos(w * t - X)
    return g


def _fixed_level_run(level: int, extra: dict, ground) -> tuple[np.ndarray, np.ndarray]:
    model = merged(SHORT, {"wheelset": {"x0": -4.5},
                           "integrator": {"adaptive": False, "min_halvings": level,
                                          "max_halvings": 15}}, extra)
    s, _ = make_solver(model, order=2)
    run(s, 1, 1e-3, ground, order=2)
    return s.state_vectors[0], s.model.kernel_data.err_weight


@pytest.mark.parametrize(
    ("extra", "ground"),
    [({"contact": {"model": "moving_force"}}, smooth_ground), ({}, None)],
    ids=["linear-moving-force-with-ground-motion", "hertz-contact"],
)
def test_convergence_order_is_two(extra, ground):
    ref, w = _fixed_level_run(15, extra, ground)
    levels = [9, 10, 11, 12]
    errs = [np.max(w * abs(_fixed_level_run(m, extra, ground)[0] - ref)) for m in levels]
    h = [1e-3 / 2**m for m in levels]
    slope = np.polyfit(np.log(h), np.log(errs), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.15), errs


def _mid_run_state(extra: dict):
    model = VehicleModel.from_mapping(merged(SHORT, {"wheelset": {"x0": -4.5},
                                                     "integrator": {"max_halvings": 14}}, extra))
    nm = Newmark(model.kernel_data, 11)
    nm.set_state(static_equilibrium(model).q)
    t = 0.0
    for _ in range(20):
        assert nm.advance(t, 1e-3)[0] == Status.OK
        t += 1e-3
    return model, nm, t


@pytest.mark.parametrize("extra", [{"contact": {"model": "moving_force"}}, {}],
                         ids=["moving-force", "hertz"])
def test_error_estimate_bounds_the_true_local_error(extra):
    """Whenever the estimate passes (e <= tol) the true local error is <= 2 tol, and
    in the asymptotic range (omega h small) the estimate is the error within 2x."""
    model, nm, t = _mid_run_state(extra)
    kd = model.kernel_data
    tol = kd.fpar[F_TOL]
    start = nm.save()
    kd.ipar[I_ADAPT] = 0
    seen_accepted = 0
    for h in (2e-4, 1e-4, 5e-5, 2.5e-5, 1.25e-5):
        kd.ipar[I_MINH] = 0  # one microstep of h
        nm.restore(start)
        code, st = nm.advance(t, h)
        assert code == Status.OK and st[S_MICRO] == 1
        estimate = st[S_ERRMAX] * tol
        one = nm.q.copy()
        kd.ipar[I_MINH] = 12  # the same interval, 4096 microsteps
        nm.restore(start)
        nm.advance(t, h)
        true = np.max(kd.err_weight * abs(one - nm.q))
        if estimate <= tol:
            seen_accepted += 1
            assert true <= 2.0 * tol, (h, true, estimate)
        if h <= 2.5e-5:
            assert 0.5 <= true / estimate <= 2.0, (h, true, estimate)
    assert seen_accepted >= 2


def test_adaptive_controller_meets_its_tolerance_globally():
    """Local errors <= tol add up to at most N_micro * tol; and the global error
    falls with the tolerance (like tol^(2/3) for a second-order method)."""
    base = merged(SHORT, {"wheelset": {"x0": -4.5}})
    ref_s, _ = make_solver(merged(base, {"integrator": {"tolerance": 1e-12}}))
    run(ref_s, 10, 1e-3, smooth_ground)
    ref = ref_s.state_vectors[0]
    errs = []
    for tol in (1e-7, 1e-9):
        s, _ = make_solver(merged(base, {"integrator": {"tolerance": tol}}))
        out = run(s, 10, 1e-3, smooth_ground, record=("contact_force",))
        err = np.max(s.model.kernel_data.err_weight * abs(s.state_vectors[0] - ref))
        assert err <= out["microsteps"] * tol
        errs.append(err)
    assert errs[0] / errs[1] > 100 ** (2 / 3) / 3  # ~21.5 expected; allow a factor 3


def test_microsteps_end_exactly_on_the_macro_step():
    """The last microstep lands on t + H bit for bit, whatever H (x_c is computed from it)."""
    model = VehicleModel.from_mapping(merged(SHORT, {"wheelset": {"x0": -4.5}}))
    nm = Newmark(model.kernel_data, 11)
    nm.set_state(static_equilibrium(model).q)
    t = 0.0
    for H in (7.3e-4, 1e-3 / 3, 1.234567e-3):
        code, st = nm.advance(t, H)
        assert code == Status.OK
        t += H
        assert st[S_XC] == model.x0 + model.params.wheelset.speed * (t - 0.0)


def test_zoh_input_is_held_and_order_1_equals_collinear_order_2():
    """A linear-in-time input sent as order 1 or as order 2 (three collinear samples)
    is the same polynomial: the results agree to rounding."""
    def ramp(t):
        g = np.zeros((11, 2))
        g[:, 0] = 2e-3 * t
        g[:, 1] = 2e-3
        return g

    outs = []
    for order in (1, 2):
        s, _ = make_solver(SHORT, order=order)
        outs.append(run(s, 5, 1e-3, ramp, order=order, record=("ballast_force",)))
    a, b = outs[0]["ballast_force"], outs[1]["ballast_force"]
    assert np.allclose(a, b, rtol=1e-9, atol=1e-6 * abs(a).max())
    s, _ = make_solver(SHORT, order=0)
    zoh = run(s, 5, 1e-3, ramp, order=0, record=("ballast_force",))["ballast_force"]
    assert not np.allclose(zoh, a, rtol=1e-3)  # ZOH holds the start value: different


def test_a_microstep_refinement_is_reported_and_rejections_counted():
    s, _ = make_solver(merged(SHORT, {"wheelset": {"x0": -4.5}}))
    r = step(s, 0.0, 1e-3)
    assert r.stats["rejected"] >= 1  # the first try at h = H fails the tolerance
    assert r.microsteps >= 2
    assert r.stats["h_min"] <= r.stats["h_max"] <= 1e-3
    assert r.stats["error_max"] <= 1.0
    assert r.iterations >= r.microsteps  # Hertz Newton: at least one iteration per microstep
