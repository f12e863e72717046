"""Lamb's problem (Pekeris 1955, nu = 1/4): both integrators against the closed form.

Quarter model, point load P ramped by a C^2 Hann ramp, free far faces placed
so that no reflection reaches the receivers inside the window (lamb_case). The
analytic Heaviside response is convolved with the same pulse (railcosim.soil_server.analytic).
Tolerances:
* 3 % RMS of the peak over the window (the issue's figure): measured 1.7-1.8 %
  explicit, 1.9-2.3 % HHT, with 10 elements per c_s*T_pulse at 5 h and 10 h
  from the load; the error is the mesh's dispersion and point-load near field,
  converging at second order (measured slope 2.3, test below).
* after the Rayleigh wave, the Pekeris solution *is* the static Boussinesq value
  3P/(8 pi mu r); the FE plateau matches it within 3 % (measured 0.987).
* explicit vs HHT: same semi-discrete system, different time errors; they agree
  within 2 % RMS of the peak (measured 0.6-1.0 %).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from railcosim.soil_server.analytic import GAMMA, boussinesq, pekeris_smooth

from .lamb_case import C_S, MU, NU, P, lamb_geometry, run_lamb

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
