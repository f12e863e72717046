"""Energy balance of the coupled linear system (vehicle/track + soil, no contact).

Model: the short track (2 + 5 + 2 sleepers) over a small soil box (0.6 m
elements, 825 DOF), the wheel's contact removed so the system is linear, the
weights and the static ballast compensation kept as a constant load F. From
the static state (of the model with contact, so without it the wheel drops
and the rail springs back: potential energy is released too) plus random
velocities (0.01 m/s rms on every DOF), the trapezoidal rule gives, with the
global matrices of railcosim.monolithic.system,

    E = 1/2 v'Mv + 1/2 x'Kx - F'x,
    E_{n+1} - E_n = -h/4 (v_n + v_{n+1})' C (v_n + v_{n+1})   (exactly),

and the right side is a quadrature of -integral v'Cv dt.

* Dampers off (railpad and ballast d = 0, soil beta = 0, traction-free box,
  no dashpots): E is conserved to 1e-9 of the initial kinetic energy over
  400 microsteps of 2.5e-5 s (rounding and the soil PCG tolerance 1e-12;
  measured 5e-12 J of 7.3 J).
* Dampers on (paper values, Lysmer-Kuhlemeyer dashpots): the identity holds
  step by step to 1e-9 of E_kin(0) (measured 1e-11 J while 79 J are
  dissipated — more than E_kin(0), so the check is not vacuous), and the
  dissipation matches the trapezoid of the sampled power v'Cv with an O(h^2)
  difference: 1.3e-3 at h, 3.2e-4 at h/2 (ratio 4 +- 25 %; the random start
  excites the highest railpad and mesh modes, which set that constant).

A coupling that broke action = reaction (the soil feeling a ballast force the
sleeper does not) would create or destroy energy here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from mono_cases import (
    SHORT_VEHICLE,
    Energy,
    Trapezoidal,
    consistent_acceleration,
    rest_state,
    small_model,
    small_soil,
)

H = 2.5e-5
STEPS = 400


def run(damped: bool, h: float = H):
    """(E_n, cumulative discrete dissipation, sampled power v'Cv, E_kin(0))."""
    if damped:
        vehicle = SHORT_VEHICLE
        soil = small_soil()
    else:
        vehicle = {**SHORT_VEHICLE, "railpad": {"d": 0.0}, "ballast": {"d": 0.0}}
        soil = small_soil(material={"E": 10e6, "beta": 0.0}, boundary="free")
    cm = small_model(vehicle, soil)
    system = dataclasses.replace(cm.system, contact=None)
    s = rest_state(system)
    s.q[:] = cm.static.q
    rng = np.random.default_rng(7)
    s.v[:] = 0.01 * rng.standard_normal(s.v.size)
    s.w[:] = 0.01 * rng.standard_normal(s.w.size)
    consistent_acceleration(system, s)
    energy = Energy(system)
    v = np.concatenate([s.v, s.w])
    ekin0 = 0.5 * float(v @ (energy.M @ v))
    tr = Trapezoidal(system, h, rtol=1e-12)
    E, D, P = [energy(s)], [0.0], [energy.power(s)]
    for _ in range(round(STEPS * H / h)):
        v0 = np.concatenate([s.v, s.w])
        tr.step(s)
        vb = v0 + np.concatenate([s.v, s.w])
        D.append(D[-1] + h / 4.0 * float(vb @ (energy.C @ vb)))
        E.append(energy(s))
        P.append(energy.power(s))
    return np.array(E), np.array(D), np.array(P), ekin0


def test_undamped_coupled_system_conserves_energy():
    E, D, P, ekin0 = run(damped=False)
    assert np.all(D == 0.0) and np.all(P == 0.0)  # every damper is off
    drift = float(np.max(np.abs(E - E[0])))
    print(f"undamped: max |E - E0| = {drift:.3e} J, E_kin(0) = {ekin0:.4g} J")
    assert drift <= 1e-9 * ekin0


def test_damped_coupled_system_dissipates_the_integral_of_the_damper_power():
    rels = []
    for h in (H, H / 2):
        E, D, P, ekin0 = run(damped=True, h=h)
        balance = float(np.max(np.abs(E - E[0] + D)))
        quad = h * (np.cumsum(P) - 0.5 * P - 0.5 * P[0])  # trapezoid of v'Cv from t = 0
        rels.append(abs(D[-1] - quad[-1]) / D[-1])
        print(f"damped h = {h:g}: max |E - E0 + D| = {balance:.3e} J, dissipated "
              f"{D[-1]:.4g} J (E_kin(0) = {ekin0:.4g} J), quadrature difference {rels[-1]:.2e}")
        assert balance <= 1e-9 * ekin0
        assert D[-1] > 0.2 * ekin0
    # the two quadratures of the dissipation agree to O(h^2)
    assert rels[1] < 2e-3
    assert rels[0] / rels[1] == pytest.approx(4.0, rel=0.25)
