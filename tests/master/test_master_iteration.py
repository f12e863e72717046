"""Iterative (implicit) coupling on the two-mass oscillator (railcosim.master.iteration).

References, all independent of the code under test:

* the exact solution (matrix exponential of the monolithic system): the
  converged co-simulation with input order k has global error O(H^(k+1)),
  measured as the log-log slope over H = 4, 2, 1 ms, within +-0.15 (the
  same regime and argument as test_master_convergence.py: omega*H <= 0.13,
  errors 8 orders above rounding); measured slopes 1.01, 2.00, 3.01-3.04;
* uniqueness of the fixed point: Jacobi and Gauss-Seidel are two ways of
  iterating to the same implicitly coupled solution, and so are the three
  accelerations, so their converged runs must agree to the iteration's
  tolerance (1e-10 relative here; compared at 1e-7 of the amplitude, which
  leaves three orders for the accumulation over 100 steps);
* linear algebra: the interface map of the oscillator is linear, so
  IQN-ILS needs at most m + 1 updates for an m-dimensional interface
  (Gauss-Seidel X-T iterates ground_motion: m = 2, at most 4 passes; Jacobi
  X-T adds ballast_force: m = 3, at most 5 passes).

The oscillators run in-process (LocalEndpoint: the same runtime and codec as
a server, no sockets) to keep CI short; one case goes over real sockets.
"""

from __future__ import annotations

import logging

import h5py
import numpy as np
import pytest
from railcosim.master.config import ConfigError, CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.extrapolation import EXTRAPOLATIONS
from railcosim.master.iteration import IterationConfig
from railcosim.master.results import ResultsWriter
from railcosim.master.schemes import SCHEMES
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.errors import CapabilityMismatch, RunError
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.oscillator_demo import oscillator_errors

# the session fixture oscillator_servers (two servers shared by the socket tests)
pytest_plugins = ["master_servers"]

P = OscillatorParams()
MODELS = {"upper": P.to_mapping(), "lower": P.to_mapping()}
HS = (4e-3, 2e-3, 1e-3)
SLOPE_TOL = 0.15
TIGHT = {"acceleration": "iqn-ils", "tolerance": 1e-10}


def local_pair():
    return {
        "upper": LocalEndpoint(OscillatorSolver(), "mass1"),
        "lower": LocalEndpoint(OscillatorSolver(), "mass2"),
    }


def run(endpoints=None, results=None, **kw):
    cfg = CosimConfig(**{"models": MODELS, "t_end": 0.2, **kw})
    return Cosimulation(cfg, endpoints or local_pair(), results=results, progress=False).run()


def final_state(res):
    last = res.record.steps[-1].outputs
    return np.concatenate([last["upper"]["sleeper_motion"].ravel(),
                           last["lower"]["ground_motion"].ravel()])


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
@pytest.mark.parametrize("coupling", sorted(COUPLING_TYPES))
@pytest.mark.parametrize("order", sorted(EXTRAPOLATIONS))
def test_converged_iteration_has_order_k_plus_one(scheme, coupling, order):
    errs = []
    for H in HS:
        res = run(H=H, coupling=coupling, scheme=scheme, order=order, iteration=TIGHT)
        assert np.nanmax([s.coupling_residual for s in res.record.steps]) <= 1e-10
        errs.append(oscillator_errors(res, P).position)
    slope = np.polyfit(np.log(HS), np.log(errs), 1)[0]
    assert abs(slope - (order + 1)) <= SLOPE_TOL, (errs, slope)


@pytest.mark.parametrize("coupling", sorted(COUPLING_TYPES))
def test_schemes_and_accelerations_iterate_to_one_solution(coupling):
    amplitude = 3.0  # m, m/s: the oscillator's state is of this size (x0' = +-100 m/s / omega)
    runs = {}
    for scheme in sorted(SCHEMES):
        for acc in ("constant", "aitken", "iqn-ils"):
            it = {"acceleration": acc, "tolerance": 1e-10, "max_iterations": 200}
            runs[scheme, acc] = final_state(
                run(H=2e-3, coupling=coupling, scheme=scheme, order=1, iteration=it))
    ref = runs["gauss-seidel", "iqn-ils"]
    for key, state in runs.items():
        assert np.max(np.abs(state - ref)) < 1e-7 * amplitude, key


def test_iteration_removes_most_of_the_explicit_coupling_error():
    # Measured: GS X-T, order 1, H = 2 ms: explicit 4.1e-3 m, iterated 4.3e-4 m.
    explicit = oscillator_errors(run(H=2e-3, coupling="x-t", order=1), P).position
    implicit = oscillator_errors(run(H=2e-3, coupling="x-t", order=1, iteration=TIGHT),
                                 P).position
    assert implicit < explicit / 5


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("coupling", sorted(COUPLING_TYPES))
def test_converged_iteration_creates_far_less_interface_energy(coupling, order):
    # Once the outputs at t+H equal the values the inputs interpolated through, both
    # sides agree at both ends of every step; inside the step the input polynomial
    # still differs from the other side's trajectory by O(H^(k+2)), so the coupling
    # still creates a little energy (the residual is the exact energy change,
    # tests/master/test_master_energy_exact.py). Measured max |R| against the explicit
    # coupling's at H = 2 ms: X-T 0.58 / 13.5 J (k = 1), 0.051 / 1.1 J (k = 2); X-X
    # 0.51 / 11 J, 0.013 / 0.81 J, with a work of 3.6e3 J: asserted a factor 10.
    explicit = run(H=2e-3, coupling=coupling, order=order)
    res = run(H=2e-3, coupling=coupling, order=order,
              iteration={"acceleration": "iqn-ils", "tolerance": 1e-12})
    work = np.max(np.abs(res.record.monitor("work_lower")))
    residual = np.max(np.abs(res.record.monitor("residual")))
    before = np.max(np.abs(explicit.record.monitor("residual")))
    assert work > 1e3 and residual < before / 10, (residual, before, work)


@pytest.mark.parametrize(("scheme", "m"), [("gauss-seidel", 2), ("jacobi", 3)])
def test_iqn_ils_needs_at_most_m_plus_one_updates(scheme, m):
    res = run(H=2e-3, coupling="x-t", scheme=scheme, order=1,
              iteration={"acceleration": "iqn-ils", "tolerance": 1e-10})
    passes = res.record.passes
    assert passes.max() <= m + 2  # the explicit first pass + at most m + 1 updates
    assert passes.min() >= 2  # every step was judged and repeated at least once


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_iqn_ils_reuse_converges_in_one_update_on_the_linear_interface(scheme):
    # The oscillator's interface map has the same linear part every macro step
    # (linear, time-invariant, fixed H): with the last step's differences kept,
    # a step converges at its first update, to the same solution.
    kw = {"H": 2e-3, "coupling": "x-t", "scheme": scheme, "order": 1}
    reused = run(iteration={**TIGHT, "reuse": 1}, **kw)
    fresh = run(iteration=TIGHT, **kw)
    assert reused.record.passes[5:].max() == 2 < fresh.record.passes[5:].min()
    assert np.max(np.abs(final_state(reused) - final_state(fresh))) < 1e-7 * 3.0


def test_aitken_with_jacobi_is_warned_about_and_erratic(caplog):
    # One relaxation factor for interface modes of both signs: it converges here, to
    # the same solution, but needs many more passes than iqn-ils (measured: up to 40
    # against 5; an earlier weighting of the variables made it diverge).
    kw = {"H": 2e-3, "coupling": "x-t", "scheme": "jacobi", "order": 1}
    with caplog.at_level(logging.WARNING, logger="railcosim.master.cosimulation"):
        aitken = run(iteration={"acceleration": "aitken", "tolerance": 1e-10,
                                "max_iterations": 200}, **kw)
    assert "iqn-ils is the robust choice" in caplog.text
    iqn = run(iteration=TIGHT, **kw)
    assert aitken.record.passes.max() > 2 * iqn.record.passes.max()


def test_a_variable_that_starts_at_zero_is_no_divergence():
    # The railway model's first Jacobi step: the soil, at rest and given no force,
    # returns exactly zero motion at pass 0; at pass 1 (now given a force) it moves.
    # That is not growth of the residual (a weighting fixed at pass 0 took it for
    # a 7e5x divergence on the CI case).
    from railcosim.master.iteration import CouplingIteration

    sources = {"upper": {"ground_motion": "lower"}, "lower": {"ballast_force": "upper"}}
    it = CouplingIteration(IterationConfig(), sources, ("upper", "lower"))
    sent = {"upper": {"ground_motion": np.zeros((1, 1, 2))},
            "lower": {"ballast_force": np.zeros((1, 1))}}
    v = it.judge(0, sent, {"upper": {"ballast_force": np.array([5e3])},
                           "lower": {"ground_motion": np.zeros((1, 2))}})
    assert not v.converged
    v = it.judge(0, sent, {"upper": {"ballast_force": np.array([4e3])},
                           "lower": {"ground_motion": np.array([[-1e-6, -2e-3]])}})
    assert not v.converged and np.isfinite(v.residual)


def test_divergence_is_a_typed_error_and_the_results_keep_the_completed_steps(tmp_path):
    # Over-relaxation (omega = 2) at a large step: the iteration error grows every pass.
    path = tmp_path / "r.h5"
    with pytest.raises(RunError, match=r"coupling iteration diverged: residual .*x the first"):
        run(H=5e-2, t_end=1.0, coupling="x-t", order=0, results=ResultsWriter(path),
            iteration={"acceleration": "constant", "omega": 2.0, "max_iterations": 1000})
    with h5py.File(path, "r") as f:
        assert f.attrs["status"].startswith("failed: ") and "diverged" in f.attrs["status"]
        assert f["time"].shape[0] >= 1  # t0 at least; every completed step


def test_unconverged_steps_raise_by_default_or_are_counted_when_allowed(tmp_path, caplog):
    kw = {"H": 2e-3, "coupling": "x-t", "order": 1}
    loose = {"acceleration": "constant", "omega": 0.5, "max_iterations": 3}
    with pytest.raises(RunError, match=r"did not converge in 3 passes.*require_convergence"):
        run(iteration=loose, **kw)
    path = tmp_path / "r.h5"
    with caplog.at_level(logging.WARNING, logger="railcosim.master.iteration"):
        res = run(iteration={**loose, "require_convergence": False},
                  results=ResultsWriter(path), **kw)
    assert res.record.n_done == 100 and set(res.record.passes) == {3}
    assert caplog.text.count("did not converge") == 1  # one warning, then counted
    with h5py.File(path, "r") as f:
        residual = f["steps/coupling_residual"][:]
        assert residual.shape == (100,) and np.all(residual > 1e-8)
        assert np.all(f["steps/passes"][:] == 3)
        import json
        summary = json.loads(f.attrs["summary"])
        assert summary["iteration"]["unconverged_steps"] == 100


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_the_summary_counts_the_solver_time_of_every_pass(tmp_path, scheme):
    import json

    def summary_and_stats(iteration):
        path = tmp_path / f"{scheme}-{iteration is not None}.h5"
        run(H=4e-3, scheme=scheme, coupling="x-t", order=1, iteration=iteration,
            results=ResultsWriter(path))
        with h5py.File(path) as f:
            walls = {r: f[f"stats/{r}/wall_time"][:] for r in ("upper", "lower")}
            return json.loads(f.attrs["summary"]), walls

    s, w = summary_and_stats(None)  # one pass per step: the same numbers two ways
    per_step = (np.maximum if scheme == "jacobi" else np.add)(w["upper"], w["lower"])
    assert s["critical_path_time"] == pytest.approx(float(np.sum(per_step)), rel=1e-9)
    for r in ("upper", "lower"):
        assert s["solver_time"][r] == pytest.approx(float(np.sum(w[r])), rel=1e-9)
    s, w = summary_and_stats(TIGHT)  # the stats hold the accepted pass; the summary all
    for r in ("upper", "lower"):
        assert s["solver_time"][r] > float(np.sum(w[r]))
    assert s["iteration"]["passes_total"] > 50


def test_explicit_runs_record_no_iteration_residual(tmp_path):
    path = tmp_path / "r.h5"
    run(H=4e-3, coupling="x-t", order=0, results=ResultsWriter(path))
    with h5py.File(path, "r") as f:
        assert np.all(np.isnan(f["steps/coupling_residual"][:]))
        assert np.all(f["steps/passes"][:] == 1)


def test_iteration_needs_rollback_on_both_solvers():
    from master_fakes import ScriptedSolver

    eps = {"upper": LocalEndpoint(OscillatorSolver(), "mass1"),
           "lower": LocalEndpoint(ScriptedSolver(n_points=1, rollback=False), "scripted")}
    with pytest.raises(CapabilityMismatch, match=r"iterative coupling .* rollback = false"):
        run(endpoints=eps, H=4e-3, iteration=TIGHT)


def test_over_real_sockets_the_same_solution(oscillator_servers):
    kw = {"H": 4e-3, "coupling": "x-x", "scheme": "jacobi", "order": 1, "iteration": TIGHT}
    remote = run(endpoints=oscillator_servers, **kw)
    local = run(**kw)
    assert np.array_equal(final_state(remote), final_state(local))  # bit-identical
    assert np.array_equal(remote.record.passes, local.record.passes)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ({"acceleration": "newton"}, r"iteration\.acceleration: 'newton' is not one of"),
        ({"max_iterations": 1}, r"iteration\.max_iterations: must be an integer in 2\.\.1000"),
        ({"max_iterations": 2.5}, r"iteration\.max_iterations"),
        ({"tolerance": 0.0}, r"iteration\.tolerance: must be a finite number > 0"),
        ({"tolerance": 2.0}, r"iteration\.tolerance: must be < 1"),
        ({"absolute_tolerance": float("nan")}, r"iteration\.absolute_tolerance"),
        ({"omega": 0.0}, r"iteration\.omega: must be in \(0, 2\]"),
        ({"omega": 2.5}, r"iteration\.omega"),
        ({"require_convergence": "yes"}, r"iteration\.require_convergence: must be true or"),
        ({"tolerence": 1e-6}, r"iteration\.tolerence: unknown key"),
        ({"reuse": -1}, r"iteration\.reuse: must be an integer in 0\.\.100"),
        ({"acceleration": "aitken", "reuse": 2}, r"iteration\.reuse: only iqn-ils"),
    ],
)
def test_bad_iteration_settings_name_the_key(bad, match):
    with pytest.raises(ConfigError, match=match):
        CosimConfig(t_end=0.2, H=1e-3, iteration=bad)


def test_config_round_trip():
    cfg = CosimConfig(t_end=0.2, H=1e-3, iteration={"acceleration": "aitken", "omega": 0.7})
    assert isinstance(cfg.iteration, IterationConfig) and cfg.iteration.omega == 0.7
    again = CosimConfig.from_mapping(cfg.to_mapping())
    assert again.iteration == cfg.iteration
    assert CosimConfig.from_mapping(CosimConfig(t_end=0.2, H=1e-3).to_mapping()).iteration is None
