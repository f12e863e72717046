"""A constant load moving on the track vs the steady-state moving-load solution.

Reference (Fryba, *Vibration of Solids and Structures under Moving Loads*): a
beam (EI, mass m per length) on a Winkler foundation (k per length) under a load
P moving at v < v_cr = (4 k EI/m^2)^(1/4) deflects in steady state, undamped, as

    w(s) = -P lam/(2k)/a e^{-lam a|s|} [cos(lam b s) + (a/b) sin(lam b|s|)],
    s = x - v t,  a = sqrt(1 - alpha^2),  b = sqrt(1 + alpha^2),  alpha = v/v_cr.

With a viscous foundation damping c (N s/m^2) the steady state is the Fourier
integral w(s) = -(P/pi) int_0^inf Re[e^{i kappa s} / D(kappa)] dkappa,
D = EI kappa^4 - m v^2 kappa^2 + k - i c v kappa (from
EI w'''' + m w'' + c w' + k w = -P delta(x - v t)); at c = 0 it must reproduce
the closed form, which the test checks first, so the damped reference is tied
to the closed form above.

Configuration designed for the test (why): the contact is the
``moving_force`` law (the constant load m_v g, no wheel dynamics), supports
every 0.15 m (lam L_s = 0.18, so the foundation is effectively continuous),
ballast 10^4 times stiffer than the pads (the foundation is the pads alone:
the sleepers do not move, their mass does not enter m), and pad damping
giving 10 % of critical at the cut-off frequency, so the start-up transient
(undamped it decays only like t^-1/2) dies as e^{-c t/2m}: below 2 % after
45 ms. At alpha = 0.6 the peak is 24 % above the static one, so a
quasi-static answer fails the 2 % tolerance by far; the measured difference
is ~0.3 %.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import spsolve
from vehicle_helpers import make_solver, step

ALPHA = 0.6
ZETA = 0.10
LS = 0.15
K_FOUND = 37.226e6  # N/m^2, the paper track's pad-ballast series per 0.6 m


def _config():
    EI = 210e9 * 1987.8e-8
    m = 7800 * 63.8e-4
    kp = K_FOUND * LS
    kb = 1e4 * kp
    k = kp * kb / (kp + kb) / LS
    v_cr = (4 * k * EI / m**2) ** 0.25
    c = 2 * ZETA * np.sqrt(k * m)
    model = {
        "sleeper": {"spacing": LS, "n_start": 10, "n_coupling": 180, "n_end": 10},
        "railpad": {"k": kp, "d": c * LS},
        "ballast": {"k": kb, "d": 0.0},
        "contact": {"model": "moving_force"},
        "wheelset": {"speed": ALPHA * v_cr, "x0": -12.0},
        "integrator": {"tolerance": 1e-7},
    }
    return model, EI, m, k, c, ALPHA * v_cr


def _steady_state(s, P, EI, m, k, c, v):
    lam = (k / (4 * EI)) ** 0.25
    # dense where D varies (kappa ~ lam), coarser in the kappa^-4 tail; cut at 200 lam
    # (the tail beyond is < 1e-5 of the peak)
    kap = np.concatenate([np.linspace(0, 10 * lam, 20001), np.linspace(10 * lam, 200 * lam,
                                                                        20001)[1:]])
    D = EI * kap**4 - m * v**2 * kap**2 + k - 1j * c * v * kap
    integrand = (np.exp(1j * np.outer(s, kap)) / D).real
    return -(P / np.pi) * np.trapezoid(integrand, kap, axis=1)


def test_moving_load_matches_the_steady_state_solution():
    model, EI, m, k, c, v = _config()
    solver, _ = make_solver(model, ground=False)
    mod = solver.model
    P = mod.params.static_wheel_load
    lam = (k / (4 * EI)) ** 0.25
    s = np.linspace(-4.0, 4.0, 41)

    a, b = np.sqrt(1 - ALPHA**2), np.sqrt(1 + ALPHA**2)
    closed = -P * lam / (2 * k) / a * np.exp(-lam * a * abs(s)) * (
        np.cos(lam * b * s) + (a / b) * np.sin(lam * b * abs(s))
    )
    undamped = _steady_state(s, P, EI, m, k, 0.0, v)
    assert np.max(abs(undamped - closed)) < 1e-6 * abs(closed).max()  # the reference is right
    ref = _steady_state(s, P, EI, m, k, c, v)
    static_peak = -P * lam / (2 * k)
    assert ref.min() / static_peak > 1.15  # a dynamic answer, not a quasi-static one

    # the track's own weight sags it uniformly: remove that linear part
    q_w = spsolve(mod.K.tocsc()[:-1, :-1], mod.f_gravity[:-1])
    weights = np.append(q_w, 0.0)
    t, H = 0.0, 1e-3
    checked = 0
    for n in range(50):
        step(solver, t, H)
        t += H
        if n + 1 in (45, 50):  # after the transient, 4 m clear of the rail's end
            q = solver.state_vectors[0] - weights
            xc = mod.wheel_position(t)
            w = np.array([mod.rail_deflection(q, xc + si) for si in s])
            assert np.max(abs(w - ref)) < 0.02 * abs(ref).max(), (t, np.max(abs(w - ref)))
            checked += 1
    assert checked == 2
    # the static shape (what a quasi-static model would give) is far outside the tolerance
    static = static_peak * np.exp(-lam * abs(s)) * (np.cos(lam * s) + np.sin(lam * abs(s)))
    assert np.max(abs(static - ref)) > 0.1 * abs(ref).max()
