"""Co-simulation converges to the monolithic reference of its own discretisation.

Co-simulation: Gauss-Seidel X-T with ZOH through the real master
(railcosim.master.cosimulation.Cosimulation) and the real solvers in-process
(railcosim.protocol.local.LocalEndpoint around railcosim.vehicle_server.solver.VehicleSolver and
railcosim.soil_server.solver.SoilSolver), on the CI-size scenario (scenarios/ci.toml:
paper parameters, soft soil, 21 coupling sleepers, 14,850-DOF soil mesh,
explicit soil integrator), cut at t = 0.1 s (the wheel is then 7 m into the
coupling zone). Reference: monolithic.run on the same scenario.

Error of a run: e = max over the 1 ms output grid and all coupling points of
|y - y_ref| / max |y_ref| for the ground velocity q_g', the ballast force, the
wheel displacement and the contact force.

Asserted:

* convergence: e shrinks by at least 3x from H = 1e-3 to 1e-4 s for
  every quantity; and the observed order log10(e(1e-3)/e(1e-4)) is the
  ZOH's first order, 1 +- 0.2 (measured 0.97-1.02; the soil's explicit
  microstep is H at both H on soft soil, and its handling of the held input
  is part of the O(H) error, docs/stability.md);
* the reference's own time error is far below what it measures: its
  Richardson estimate at h = 5e-5 s, |y(1e-4) - y(5e-5)| / 3 (second order,
  measured slope 2.00 in test_mono_two_dof), is below 1/5 of e(H = 1e-4)
  for every quantity (measured 1/10 for the contact force, whose largest
  time error is the stiff contact's start-up ringing, 1/400 for the ballast
  force, 1/1000 for the ground velocity). The default microstep is 2.5e-5 s,
  4x more accurate; the slow test checks it over the whole CI run against
  its half (change below 1/50 of e(1e-4)).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.iteration import IterationConfig
from railcosim.monolithic.model import from_scenario
from railcosim.monolithic.reference import integrate
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.scenario import load_scenario
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

T_END = 0.1
QUANTITIES = ("ground velocity", "ballast force", "wheel displacement", "contact force")
_cache: dict = {}


def scenario(name: str = "ci"):
    return load_scenario(f"scenarios/{name}.toml")


def extract(out) -> dict[str, np.ndarray]:
    return {
        "ground velocity": out("lower", "ground_motion")[..., 1],
        "ballast force": out("upper", "ballast_force"),
        "wheel displacement": out("upper", "wheel_displacement"),
        "contact force": out("upper", "contact_force"),
    }


def cosim(H: float, t_end: float = T_END, name: str = "ci",
          iterated: bool = False) -> dict[str, np.ndarray]:
    """GS X-T; ``iterated``: implicit coupling, input order 1, IQN-ILS to 1e-6."""
    key = ("cosim", H, t_end, name, iterated)
    if key not in _cache:
        sc = scenario(name).with_overrides(scheme="gauss-seidel", coupling="x-t", macro_step=H)
        cfg = dataclasses.replace(sc.cosim_config(), t_end=t_end)
        if iterated:
            cfg = dataclasses.replace(cfg, order=1, iteration=IterationConfig(tolerance=1e-6))
        eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
               "lower": LocalEndpoint(SoilSolver(), "soil")}
        rec = Cosimulation(cfg, eps, progress=False).run().record
        k = round(1e-3 / H)
        _cache[key] = {q: v[::k] for q, v in extract(rec.output).items()}
    return _cache[key]


def mono(h: float, t_end: float = T_END, name: str = "ci") -> dict[str, np.ndarray]:
    key = ("mono", h, t_end, name)
    if key not in _cache:
        sc = scenario(name)
        cm = from_scenario(sc)
        res = integrate(cm, 1e-3, round(t_end / 1e-3), microstep=h)
        _cache[key] = extract(res.output)
    return _cache[key]


def error(a: dict, ref: dict) -> dict[str, float]:
    return {q: float(np.max(np.abs(a[q] - ref[q])) / np.max(np.abs(ref[q]))) for q in QUANTITIES}


def test_gauss_seidel_xt_converges_to_the_monolith_at_first_order():
    ref = mono(5e-5)
    e3, e4 = error(cosim(1e-3), ref), error(cosim(1e-4), ref)
    for q in QUANTITIES:
        ratio = e3[q] / e4[q]
        print(f"{q}: e(1e-3) = {e3[q]:.3e}, e(1e-4) = {e4[q]:.3e}, ratio {ratio:.2f}")
        assert ratio >= 3.0
        assert np.log10(ratio) == pytest.approx(1.0, abs=0.2)


def test_reference_time_error_is_far_below_the_coupling_error():
    ref = mono(5e-5)
    coarse = mono(1e-4)
    e4 = error(cosim(1e-4), ref)
    for q in QUANTITIES:
        own = float(np.max(np.abs(coarse[q] - ref[q])) / np.max(np.abs(ref[q]))) / 3.0
        print(f"{q}: monolith time error at h = 5e-5 ~ {own:.2e}, co-simulation e(1e-4) = "
              f"{e4[q]:.2e} ({e4[q] / own:.0f}x)")
        assert own < e4[q] / 5.0


def test_iterated_coupling_at_1ms_beats_explicit_coupling_at_0_1ms():
    # Beyond the paper: the same solvers, every macro step iterated to convergence
    # (order 1: inputs interpolate between t_n and the iterate at t_{n+1}). Against
    # the same monolithic reference, H = 1 ms iterated must be more accurate than the
    # explicit ZOH coupling at H = 0.1 ms for every quantity. Measured here (t <= 0.1 s):
    # ground velocity 6.4e-3 vs 1.4e-2, ballast force 4.0e-3 vs 7.8e-3, wheel 6.5e-4 vs
    # 1.1e-2, contact force 9.3e-4 vs 2.8e-3 (margins 2x-16x); over the full CI run
    # (railcosim run --monolithic): PPV 0.14 % vs 0.75 % for 4 passes per step.
    ref = mono(5e-5)
    explicit = error(cosim(1e-4), ref)
    implicit = error(cosim(1e-3, iterated=True), ref)
    for q in QUANTITIES:
        print(f"{q}: iterated H = 1e-3 {implicit[q]:.2e}, explicit H = 1e-4 {explicit[q]:.2e}")
        assert implicit[q] < explicit[q]


@pytest.mark.slow
def test_default_microstep_over_the_whole_ci_run():
    """The default microstep (2.5e-5 s) against its half over the full 0.24 s: the change is
    below 1/50 of the GS X-T H = 1e-4 error (measured 1/360 for the contact force, 1/6800
    for the ground velocity)."""
    t_end = scenario().run.t_end
    a, b = mono(2.5e-5, t_end), mono(1.25e-5, t_end)
    e4 = error(cosim(1e-4, t_end), b)
    e3 = error(cosim(1e-3, t_end), b)
    for q in QUANTITIES:
        own = float(np.max(np.abs(a[q] - b[q])) / np.max(np.abs(b[q])))
        print(f"{q}: halving the microstep changes {own:.2e}; e(1e-3) = {e3[q]:.2e}, "
              f"e(1e-4) = {e4[q]:.2e}")
        assert own < e4[q] / 50.0
        assert e3[q] / e4[q] >= 3.0


@pytest.mark.slow
def test_quick_scenario_converges_to_its_monolith():
    """The quick scenario (101 sleepers, 138,780 soil DOF) over its first 0.1 s (the wheel
    3.3 m into the coupling zone): the same >= 3x per decade of H (measured 9.4-10.5;
    errors at 1e-4: ground velocity 1.4e-2, ballast force 6.2e-3, wheel 8.5e-3, contact
    force 3.2e-3). About 3 minutes on 2 cores."""
    ref = mono(2.5e-5, 0.1, "quick")
    e3, e4 = error(cosim(1e-3, 0.1, "quick"), ref), error(cosim(1e-4, 0.1, "quick"), ref)
    for q in QUANTITIES:
        print(f"quick {q}: e(1e-3) = {e3[q]:.3e}, e(1e-4) = {e4[q]:.3e}, "
              f"ratio {e3[q] / e4[q]:.2f}")
        assert e3[q] / e4[q] >= 3.0
