"""monolithic: the vehicle/track and soil discretisations integrated together, in one process.

Every co-simulated run has a reference of its own discretisation here: the
same vehicle model (railcosim.vehicle_server.model.VehicleModel) and the same soil
model (railcosim.soil_server.system.SoilSystem) the servers build from the scenario,
integrated as one system with the interface solved exactly at every
microstep — no coupling splitting error. It imports both
physics packages, so it lives beside them, not in master/ (which reaches
solvers only through the protocol).

==================  ========================================================
system.py           the coupled system [upper ; lower] joined by the ballast elements
model.py            a scenario's coupled system from the two servers' model APIs
soil_solve.py       solves with the soil block (PCG, or a sparse direct factor)
integrator.py       one trapezoidal rule for both, contact condensed, Schur on the upper
reference.py        ``run(scenario)``: outputs on the co-simulation's grid
results.py          the results file (railcosim.master.results format) and its reader
compare.py          a run's error against the reference; the discretisation id
cli.py              ``railcosim monolithic SCENARIO --out FILE``
cosim_map.py        the linearised co-simulation map T (stability: docs/stability.md)
==================  ========================================================

Design (and why):

* **One global system.** The coupling-zone ballast elements connect each
  coupling sleeper to its rigid-surface DOF inside the global K and C
  (railcosim.monolithic.system), so the force on the soil and the reaction on the
  sleeper are one number: action = reaction exactly (the energy tests check
  it to 1e-11 J). Everything else is the servers' own matrices, taken
  through their public model APIs, not rebuilt.
* **Gravity as in the co-simulation.** Step 0 is the vehicle server's own
  static equilibrium on fixed ground (railcosim.vehicle_server.statics); the soil starts
  at rest and a constant upward force k_b |q_s,static| on each rigid DOF
  cancels the static ballast force, so the soil feels only the dynamic part
  — the co-simulation's convention, hence directly comparable
  outputs (ballast_force, sleeper_motion relative to static).
* **One implicit scheme, trapezoidal (Newmark 1/4, 1/2), for both.** It is
  the vehicle server's scheme (no numerical damping, second order,
  unconditionally stable), so the upper block is integrated exactly as the
  vehicle server does, with the microstep chosen for accuracy only; the Hertz
  contact is condensed onto one scalar Newton equation (the vehicle server's
  trick) with the soil's flexibility inside the Schur complement
  (railcosim.monolithic.integrator), so a Newton iteration costs nothing.
* **Cost.** One soil solve per microstep. At h = 2.5e-5 s the soil block is
  the scaled lumped mass plus a 6e-4 correction (soft soil), so Jacobi-
  preconditioned CG needs two sparse products (no factorisation, no fill-in;
  the rigid-surface response Z = A_s^-1 E_r, needed for the Schur complement,
  is sparse and computed once); about three products with K_s per microstep
  in all. Measured (bench/bench_monolithic.py, quiet 2-core host): CI mesh
  (14,478 reduced soil DOF) 4.7 ms per microstep against 0.64 ms for one
  product with K_s (ratio 7.3: ~3 products plus Python overhead), the CI
  scenario's 0.24 s (9,600 microsteps) in ~45 s; quick mesh (138,780 DOF)
  43 ms per microstep against 10 ms per product (ratio 4.2), its 0.7 s in
  ~20 min at the default microstep (3-4x that on a loaded host);
  ``--microstep 5e-5`` halves it, with the margins given below.
* **Microstep.** Default h = 2.5e-5 s (H/40 at H = 1e-3). Measured on the CI
  scenario (tests/monolithic/test_mono_cosim_convergence.py,
  bench/bench_monolithic.py): over the whole 0.24 s, halving it changes the
  ground velocities by 2.7e-6, the wheel displacement by 5e-7 and the contact
  force (the stiffest output) by 3.4e-5 of their peaks, while the
  Gauss-Seidel X-T co-simulation at H = 1e-4 differs from it by 1.8e-2,
  1.8e-2 and 1.2e-2 — the reference's own time error is 1/360 to 1/34000 of
  the smallest co-simulation error it measures. The co-simulation converges to
  it at first order (ZOH): ground velocity 13 % at H = 1e-3, 1.4 % at 1e-4,
  0.7 % at 5e-5 (first 0.15 s).
  At h = 5e-5 s the margins are 1/1000 (ground velocity), 1/400 (ballast
  force), 1/10000 (wheel displacement) and 1/10 (contact force, whose
  largest time error is the stiff contact's start-up ringing).

What the reference does and does not include:

* it is the **time-converged** solution of the spatial discretisation both
  servers use (same meshes, matrices, dashpots, rigid surfaces, receivers,
  contact law and static state). It is not the co-simulation's *time*
  discretisation: the soil server integrates with its own scheme (explicit
  central differences by default, microstep min(H, 0.9 dt_crit); or HHT-alpha)
  and the vehicle with its adaptive Newmark. Those time errors vanish with H
  like the coupling error, so a co-simulated run's error against this
  reference is its total error — coupling plus its solvers' time errors. The
  split is not clean: how a soil integrator applies the input held over a
  macro step (explicit central differences at dt = H act half a step early,
  HHT half a step late) is itself an O(H) effect on the coupling
  (docs/stability.md). On the CI scenario the soil integrator shifts the
  Gauss-Seidel X-T error at H = 1e-4 by 10-35 % per quantity; the soil's HHT
  option at alpha = 0 and dt = h shares this reference's soil time
  discretisation exactly, and its error (1.2e-2 in ground velocity, 8e-3 in
  wheel displacement) is the pure coupling error.
* the contact is the full Hertz law with loss of contact, moving with the
  wheel (not linearised); the rail profile is the scenario's.
* receivers are sampled at the microstep ends (the explicit soil server
  samples half steps): compare receiver histories by interpolation, PPV
  directly.

Entry points: :func:`run` (scenario -> :class:`MonolithicResult`),
:func:`write_results` / :func:`read_results`, railcosim.monolithic.compare
(``discretisation_id``, ``run_histories``, ``errors``) and the click command
``railcosim.railway.monolithic_command.monolithic_command``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["MonolithicResult", "read_results", "run", "write_results"]

_LAZY = {
    "MonolithicResult": "railcosim.monolithic.reference",
    "run": "railcosim.monolithic.reference",
    "read_results": "railcosim.monolithic.results",
    "write_results": "railcosim.monolithic.results",
}


def __getattr__(name: str) -> Any:
    # Lazy: importing monolithic (e.g. for the CLI's --help) does not load the physics.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'railcosim.monolithic' has no attribute {name!r}")
