"""Lamb's problem (Pekeris 1955, nu = 1/4): both integrators against the closed form.

Quarter model, point load P ramped by a C^2 Hann ramp, free far faces placed
so that no reflection reaches the receivers inside the window (lamb_case). The
analytic Heaviside response is convolved with the same pulse (railcosim.soil_server.analytic).
Tolerances:
* 3 % RMS of the peak over the window: measured 1.7-1.8 %
  explicit, 1.9-2.3 % HHT, with 10 elements per c_s*T_pulse at 5 h and 10 h
  from the load; the error is the mesh's dispersion and point-load near field,
  converging at second order (measured slope 2.3, test below).
* after the Rayleigh wave, the Pekeris solution *is* the static Boussinesq value
  3P/(8 pi mu r); the FE plateau matches it within 3 % (measured 0.987).
* explicit vs HHT: same semi-discrete system, different time errors; they agree
  within 2 % RMS of the peak (measured 0.6-1.0 %).
* the wave speed itself: the RMS error above is blind to a density off by -4, -2 or
  +2 % (a faster wave cancels the mesh's lag). The delay between the surface
  velocities at r = 2.5 m and 5 m (the Rayleigh pulse, by the maximum of their
  normalised cross-correlation, a cubic spline between samples) against the delay
  of the Pekeris velocities processed alike gives the speed relative to the exact
  one: within 0.5 % with the explicit integrator at h = 0.25 m (measured -0.06 %;
  -0.3 % at h = 0.5 m). A 2 % density error is a 1 % speed error
  (c ~ rho^-1/2), so the bound is 1 % less the mesh's own lag with margin; the
  test with rho off by -4, -2 and +2 % asserts that the check fails there, the
  measured speed error being the density's within 0.2 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from railcosim.soil_server.analytic import GAMMA, boussinesq, pekeris_smooth
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize_scalar

from .lamb_case import C_R, C_S, MU, NU, RHO, P, lamb_geometry, run_lamb

H_ELEM = 0.5
CASE = lamb_geometry(H_ELEM, n_pulse=10.0, r_over_h=(5.0, 10.0))


@pytest.fixture(scope="module")
def runs():
    return {kind: run_lamb(kind, H_ELEM, H=1e-3, **CASE) for kind in ("explicit", "hht")}


def _rms_error(run, n):
    ref = -pekeris_smooth(run.times, run.distances[n], MU, C_S, CASE["T_pulse"], P)
    return float(np.sqrt(np.mean((run.uz[:, n] - ref) ** 2)) / np.abs(ref).max())


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_pekeris_within_3_percent(runs, kind):
    run = runs[kind]
    errs = [_rms_error(run, n) for n in range(len(run.distances))]
    print(f"{kind}: RMS error / peak at r = {run.distances} m: {errs}")
    assert len(errs) >= 2
    assert max(errs) < 0.03, f"{kind}: RMS/peak errors {errs}"


def test_static_plateau_is_boussinesq(runs):
    run = runs["explicit"]
    r = run.distances[0]
    t_after = r / C_S * GAMMA + CASE["T_pulse"]  # Rayleigh wave and pulse have passed r
    sel = run.times > t_after + 0.002
    assert sel.sum() >= 5
    plateau = -run.uz[sel, 0].mean()
    w_static = boussinesq(P, MU, NU, r)
    assert math.isclose(w_static, 3 * P / (8 * math.pi * MU * r), rel_tol=1e-12)
    print(f"plateau / Boussinesq at r = {r} m: {plateau / w_static:.4f}")
    assert abs(plateau / w_static - 1.0) < 0.03


def test_explicit_and_hht_agree(runs):
    a, b = runs["explicit"], runs["hht"]
    np.testing.assert_allclose(a.times, b.times)
    for n in range(len(a.distances)):
        diff = np.sqrt(np.mean((a.uz[:, n] - b.uz[:, n]) ** 2)) / np.abs(a.uz[:, n]).max()
        print(f"explicit vs HHT at r = {a.distances[n]} m: RMS difference / peak {diff:.4f}")
        assert diff < 0.02


def test_mesh_convergence_second_order():
    """Fixed physical case (pulse 6 m, r = 3 and 6 m), h = 0.75, 0.5, 0.375: fitted slope ~2."""
    case = lamb_geometry(0.5, n_pulse=12.0, r_over_h=(6.0, 12.0))
    hs = np.array([0.75, 0.5, 0.375])
    errs = []
    for h in hs:
        run = run_lamb("explicit", h, H=5e-4, **case)
        ref = -pekeris_smooth(run.times, run.distances[1], MU, C_S, case["T_pulse"], P)
        errs.append(np.sqrt(np.mean((run.uz[:, 1] - ref) ** 2)) / np.abs(ref).max())
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    print(f"Lamb RMS errors {errs} at h = {hs.tolist()}: slope {slope:.2f}")
    # Trilinear elements, lumped mass: dispersion error O(h^2) (measured slope 2.2-2.3).
    assert 1.7 < slope < 2.9


# ---- the wave speed ------------------------------------------------------------------

SPEED_TOL = 0.005
H_FINE = 0.25
FINE = lamb_geometry(H_FINE, n_pulse=20.0, r_over_h=(10.0, 20.0))  # CASE's physical case


def _delay(t, a, b, guess):
    """The delay tau maximising the normalised correlation of b(t) with a(t - tau)."""
    spline = CubicSpline(t, a)

    def neg(tau):
        keep = t - tau >= t[0]
        x, y = spline(t[keep] - tau), b[keep]
        return -float(np.dot(x, y) / math.sqrt(np.dot(x, x) * np.dot(y, y)))

    res = minimize_scalar(neg, bounds=(0.5 * guess, 1.5 * guess), method="bounded",
                          options={"xatol": 1e-9})
    return float(res.x)


def speed_ratio(run, T_pulse):
    """Computed over exact wave speed: the Pekeris delay between the two receivers over the
    computed one, both from the surface velocities (differences of the sampled uz)."""
    t = run.times
    v = np.gradient(run.uz, t, axis=0)
    ref = np.column_stack([-pekeris_smooth(t, r, MU, C_S, T_pulse, P) for r in run.distances])
    v_ref = np.gradient(ref, t, axis=0)
    guess = (run.distances[1] - run.distances[0]) / C_R
    return _delay(t, v_ref[:, 0], v_ref[:, 1], guess) / _delay(t, v[:, 0], v[:, 1], guess)


def test_wave_speed_within_half_percent(runs):
    coarse = speed_ratio(runs["explicit"], CASE["T_pulse"])
    fine = speed_ratio(run_lamb("explicit", H_FINE, H=1e-3, **FINE), FINE["T_pulse"])
    print(f"explicit: speed / exact {coarse:.5f} at h = {H_ELEM} m, {fine:.5f} at h = {H_FINE} m")
    assert abs(coarse - 1.0) < SPEED_TOL and abs(fine - 1.0) < SPEED_TOL
    assert abs(fine - 1.0) < abs(coarse - 1.0)  # the mesh's lag shrinks with h


@pytest.mark.parametrize("factor", [0.96, 0.98, 1.02])
def test_a_density_error_of_2_percent_fails_the_speed_check(factor):
    run = run_lamb("explicit", H_FINE, H=1e-3, rho=factor * RHO, **FINE)
    ratio = speed_ratio(run, FINE["T_pulse"])
    print(f"rho x {factor}: speed / exact {ratio:.5f}")
    assert abs(ratio - 1.0) > SPEED_TOL  # what test_wave_speed_within_half_percent refuses
    assert abs(ratio - factor**-0.5) < 0.002
