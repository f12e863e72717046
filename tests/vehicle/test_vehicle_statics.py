"""Step 0 (static equilibrium) against the exact discretely supported beam, the Winkler
beam and the Hertz law.

Exact reference: an Euler-Bernoulli beam loaded at points only is a cubic between
them, so the static deflection of the rail (free ends at the first and last sleeper)
on pad and ballast springs in series at the sleepers under the wheel's load P at x0
is the solution of a small assembly with nodes at the sleepers and at x0 alone, its
segments' stiffness the inverse of the cantilever's flexibility (tip w = F l^3/(3EI)
+ M l^2/(2EI), theta = F l^2/(2EI) + M l/EI), built in this test; between nodes the
deflection is the Hermite cubic of the end values. The model's two elements per bay
and consistent (Hermite) load are nodally exact for this problem, so every rail
node's w and theta and every sleeper's w agree to round-off: 1e-9 of the peak (the
deflection under a load inside an element differs by the element's clamped-clamped
deflection, asserted as such).

Winkler reference (Zimmermann): a point load P on an infinite
beam on a continuous elastic foundation of modulus k (N/m^2) deflects as

    w(x) = -P lam/(2k) e^{-lam|x|} (cos lam x + sin lam|x|),  lam = (k / 4EI)^(1/4),

with the discrete support smeared: pad and ballast in series over one
sleeper spacing, k = (k_p k_b / (k_p + k_b)) / L_s. For the paper's track
lam L_s = 0.73: the discrete supports make the deflection under the load
vary along a bay (stiffer over a sleeper, softer mid-span) around the
continuous value; here that difference is 0.3-0.5 %. Tolerances: 2 %
at the peak, 1 % of the peak for the whole deflection line
within 3 m (3.7 decay lengths), 3 % on the first zero crossing
3 pi / (4 lam) (the decay length; discreteness moves it by ~1.5 %). A wrong
foundation (pad and ballast in parallel: k x 8) or a factor error in the
beam or the load spreading fails all three by far.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize as so
from railcosim.vehicle_server.contact import compression_root, hertz_static_compression
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.parameters import ProfileParams
from railcosim.vehicle_server.profile import profile_table, profile_value
from railcosim.vehicle_server.statics import static_equilibrium
from scipy.interpolate import CubicSpline
from scipy.sparse.linalg import spsolve


def _weights_only(m: VehicleModel) -> np.ndarray:
    """Track deflection under its own weight (no wheel), to isolate the wheel's part."""
    q = np.zeros(m.n_dof)
    q[:-1] = spsolve(m.K.tocsc()[:-1, :-1], m.f_gravity[:-1])
    return q


def _segment_stiffness(EI: float, length: float) -> np.ndarray:
    """4 x 4 stiffness (w1, th1, w2, th2) of a beam segment: the cantilever's tip
    flexibility inverted, the tip's deformation measured from the left end's rigid motion."""
    flex = np.array([[length**3 / (3 * EI), length**2 / (2 * EI)],
                     [length**2 / (2 * EI), length / EI]])
    rigid = np.array([[1.0, length], [0.0, 1.0]])  # tip (w, theta) of the left end's motion
    B = np.hstack([-rigid, np.eye(2)])  # tip deformation from (w1, th1, w2, th2)
    return B.T @ np.linalg.inv(flex) @ B


def _discrete_support_deflection(EI, k_support, x_support, P, x0, x_eval):
    """Exact w and theta at ``x_eval`` of the free-free beam on springs ``k_support`` at
    ``x_support``, under P downward at x0 (upward positive)."""
    xs = np.unique(np.append(x_support, x0))
    n = xs.size
    K = np.zeros((2 * n, 2 * n))
    for e in range(n - 1):
        dofs = np.arange(2 * e, 2 * e + 4)
        K[np.ix_(dofs, dofs)] += _segment_stiffness(EI, xs[e + 1] - xs[e])
    K[2 * np.searchsorted(xs, x_support), 2 * np.searchsorted(xs, x_support)] += k_support
    f = np.zeros(2 * n)
    f[2 * np.searchsorted(xs, x0)] = -P
    u = np.linalg.solve(K, f)
    e = np.clip(np.searchsorted(xs, x_eval, side="right") - 1, 0, n - 2)
    ell = xs[e + 1] - xs[e]
    s = (x_eval - xs[e]) / ell
    h = [2 * s**3 - 3 * s**2 + 1, (s**3 - 2 * s**2 + s) * ell, -2 * s**3 + 3 * s**2,
         (s**3 - s**2) * ell]  # Hermite cubics on [0, ell]
    dh = [(6 * s**2 - 6 * s) / ell, 3 * s**2 - 4 * s + 1, (-6 * s**2 + 6 * s) / ell,
          3 * s**2 - 2 * s]
    ends = [u[2 * e], u[2 * e + 1], u[2 * e + 2], u[2 * e + 3]]
    return sum(a * b for a, b in zip(h, ends, strict=True)), sum(
        a * b for a, b in zip(dh, ends, strict=True))


@pytest.mark.parametrize("x0", [0.0, 0.3, 0.15, 0.07], ids=["on-sleeper", "mid-span",
                                                         "quarter", "in-element"])
def test_static_rail_deflection_is_the_exact_discretely_supported_beam(x0):
    m = VehicleModel.from_mapping({"wheelset": {"x0": x0}})
    p = m.params
    st = static_equilibrium(m)
    q = st.q - _weights_only(m)  # the track is linear: superpose
    P = st.contact_force
    kp, kb = p.railpad.k, p.ballast.k
    x = m.dofs.node_x
    w_ref, th_ref = _discrete_support_deflection(
        p.rail.EI, kp * kb / (kp + kb), m.dofs.sleeper_x, P, x0, x)
    peak = float(np.abs(w_ref).max())
    np.testing.assert_allclose(q[m.dofs.rail_w], w_ref, rtol=0, atol=1e-9 * peak)
    lam = (kp * kb / (kp + kb) / p.sleeper.spacing / (4 * p.rail.EI)) ** 0.25
    np.testing.assert_allclose(q[m.dofs.rail_theta], th_ref, rtol=0, atol=1e-9 * lam * peak)
    # the sleeper between pad and ballast: k_p (w_rail - w_s) = k_b w_s
    w_sl = _discrete_support_deflection(p.rail.EI, kp * kb / (kp + kb), m.dofs.sleeper_x, P,
                                        x0, m.dofs.sleeper_x)[0] * kp / (kp + kb)
    np.testing.assert_allclose(q[m.dofs.sleeper], w_sl, rtol=0, atol=1e-9 * peak)
    # Under the load, inside an element, the model's Hermite interpolant misses exactly the
    # clamped-clamped beam's deflection under P at a, b from the element's ends,
    # P a^3 b^3 / (3 EI l^3) (zero when the load is on a node).
    ell = m.dofs.element_length
    a = x0 - x[np.searchsorted(x, x0, side="right") - 1]
    bubble = P * a**3 * (ell - a) ** 3 / (3 * p.rail.EI * ell**3)
    exact = float(_discrete_support_deflection(p.rail.EI, kp * kb / (kp + kb),
                                               m.dofs.sleeper_x, P, x0, np.array([x0]))[0][0])
    assert m.rail_deflection(q, x0) - bubble == pytest.approx(exact, rel=1e-9)


def test_segment_stiffness_is_the_textbook_beam_element():
    """The cantilever-derived segment against the Hermite element the model uses: two
    derivations of the same exact matrix (and its tip deflection P l^3 / (3 EI))."""
    from railcosim.vehicle_server.track import beam_element

    EI, ell = 4.2e6, 0.37
    k = _segment_stiffness(EI, ell)
    np.testing.assert_allclose(k, beam_element(EI, 1.0, ell)[0], rtol=1e-12, atol=0)
    tip = np.linalg.solve(k[2:, 2:], [1.0, 0.0])  # left end clamped
    assert tip[0] == pytest.approx(ell**3 / (3 * EI), rel=1e-12)


@pytest.mark.parametrize("x0", [0.0, 0.3, 0.15], ids=["on-sleeper", "mid-span", "quarter"])
def test_static_rail_deflection_matches_winkler(x0):
    m = VehicleModel.from_mapping({"wheelset": {"x0": x0}})
    p = m.params
    st = static_equilibrium(m)
    q = st.q - _weights_only(m)  # the track is linear: superpose
    P = p.static_wheel_load
    k = p.railpad.k * p.ballast.k / (p.railpad.k + p.ballast.k) / p.sleeper.spacing
    lam = (k / (4 * p.rail.EI)) ** 0.25
    x = m.dofs.node_x - x0
    w = q[m.dofs.rail_w]
    w_ref = -P * lam / (2 * k) * np.exp(-lam * abs(x)) * (np.cos(lam * x) + np.sin(lam * abs(x)))
    peak = m.rail_deflection(q, x0)
    assert peak == pytest.approx(-P * lam / (2 * k), rel=0.02)
    near = abs(x) < 3.0  # 3.7 decay lengths; the rail ends are 30 m away
    assert np.max(abs(w - w_ref)[near]) < 0.01 * P * lam / (2 * k)
    # decay length: the first zero crossing on each side at 3 pi / (4 lam)
    for side in (1.0, -1.0):
        sel = (side * x > 0) & (side * x < 4.0)
        xs, ws = side * x[sel], w[sel]
        order = np.argsort(xs)
        xs, ws = xs[order], ws[order]
        i = int(np.nonzero(np.diff(np.sign(ws)))[0][0])
        xz = xs[i] - ws[i] * (xs[i + 1] - xs[i]) / (ws[i + 1] - ws[i])
        assert xz == pytest.approx(3 * math.pi / (4 * lam), rel=0.03)


def test_static_state_carries_the_wheel_by_the_hertz_compression():
    """Static contact force = m_v g and compression delta = (P / k_Hz)^(2/3)."""
    m = VehicleModel.from_mapping({"sleeper": {"n_start": 3, "n_coupling": 11, "n_end": 3},
                                   "wheelset": {"x0": -0.4}})
    p = m.params
    st = static_equilibrium(m)
    P = p.wheelset.mass * p.gravity
    assert st.contact_force == pytest.approx(P, rel=1e-12)
    assert st.compression == pytest.approx((P / p.contact.k_hz) ** (2 / 3), rel=1e-10)
    assert hertz_static_compression(P, p.contact.k_hz) == pytest.approx(1.0372741e-4, rel=1e-6)
    # the compression is what separates the wheel from the rail under it
    z = st.q[m.dofs.wheel]
    assert m.rail_deflection(st.q, st.x0) - z == pytest.approx(st.compression, rel=1e-10)
    # Newton from the documented initial guess: one correction, then a check
    assert st.iterations <= 2
    assert st.residual < 1e-12
    # every ballast spring carries its share: sum of ballast forces = total weight
    ballast = -p.ballast.k * st.q[m.dofs.sleeper]
    assert ballast.sum() == pytest.approx(-(m.f_gravity.sum()), rel=1e-10)


def test_a_rail_profile_at_the_start_lifts_the_wheel_only():
    flat = VehicleModel.from_mapping({"sleeper": {"n_start": 3, "n_coupling": 11, "n_end": 3}})
    r0 = 2.5e-4
    bumped = VehicleModel.from_mapping({
        "sleeper": {"n_start": 3, "n_coupling": 11, "n_end": 3},
        "profile": {"x": [-6.0, -2.0, 2.0, 6.0], "r": [r0, r0, r0, r0]},
    })
    a, b = static_equilibrium(flat), static_equilibrium(bumped)
    w = flat.dofs.wheel
    assert b.q[w] - a.q[w] == pytest.approx(r0, rel=1e-9)
    assert np.allclose(np.delete(b.q, w), np.delete(a.q, w), rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_compression_root_matches_a_bracketing_solver(seed):
    rng = np.random.default_rng(seed)
    k = 92.86e9
    c = 10 ** rng.uniform(-11, -7)  # g.K_eff^-1.g of realistic microsteps
    d0 = 10 ** rng.uniform(-7, -3)
    d, it = compression_root(d0, c, k, 1e-12, 50)
    ref = so.brentq(lambda x: x + c * k * x**1.5 - d0, 0.0, d0, xtol=1e-22, rtol=1e-15)
    assert 0 < it <= 50
    assert d == pytest.approx(ref, rel=1e-11)
    assert compression_root(-d0, c, k, 1e-12, 50) == (-d0, 0)  # out of contact: no Newton


def test_profile_is_the_cubic_spline_of_its_samples_held_outside():
    xs = np.linspace(-1.0, 1.0, 9)
    rs = 1e-4 * np.sin(3 * xs)
    table = profile_table(ProfileParams(tuple(xs), tuple(rs)))
    spline = CubicSpline(xs, rs)  # scipy's not-a-knot spline is the reference
    for x in np.linspace(-0.99, 0.99, 23):
        assert profile_value(x, *table) == pytest.approx(float(spline(x)), abs=1e-18)
    assert profile_value(-5.0, *table) == pytest.approx(rs[0], abs=1e-18)
    assert profile_value(5.0, *table) == pytest.approx(rs[-1], abs=1e-18)
    assert profile_value(0.3, *profile_table(None)) == 0.0
