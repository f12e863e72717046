"""Closed-form references: Lamb's problem (Pekeris 1955), Boussinesq, and the static
vertical stiffness of a rigid rectangle on a half-space (Gazetas 1991; Pais & Kausel 1988).

Vertical surface displacement of an elastic half-space (nu = 1/4, shear
modulus mu, shear speed c_s) under a vertical point load P(t) = P H(t) at the
surface, at distance r, with tau = c_s t / r and gamma^2 = (3 + sqrt 3)/4
(the Rayleigh wave arrives at tau = gamma); w positive downward:

    tau < 1/sqrt 3:        0
    1/sqrt 3 < tau < 1:    P/(32 pi mu r) [6 - sqrt(3 sqrt3 + 5)/sqrt(gamma^2 - tau^2)
                                + sqrt(3 sqrt3 - 5)/sqrt(tau^2 - (3 - sqrt3)/4)
                                - sqrt3/sqrt(tau^2 - 1/4)]
    1 < tau < gamma:       P/(16 pi mu r) [6 - sqrt(3 sqrt3 + 5)/sqrt(gamma^2 - tau^2)]
    tau > gamma:           3P/(8 pi mu r)      (the static Boussinesq value)

For a smooth load history P(t) = P R(t), R(t) = int_0^t g, the response is
the convolution w(t) = int g(t - s) w_H(s) ds, integrated numerically with the
breakpoints at the P, S and Rayleigh arrivals (the Rayleigh singularity is an
integrable inverse square root, which adaptive quadrature handles).

Boussinesq's point load P (downward, at the origin of the surface z = 0 of the
half-space z <= 0, depth d = -z, rho^2 = r^2 + d^2) displaces the solid by
(Johnson, *Contact Mechanics*, 1985, section 3.2)

    u_r = P/(4 pi mu) [r d / rho^3 - (1 - 2 nu) r / (rho (rho + d))]    (outward)
    u_d = P/(4 pi mu) [d^2 / rho^3 + 2 (1 - nu) / rho]                   (downward)

Static vertical stiffness of a rigid rectangle 2L x 2B (L >= B) on the surface of a
homogeneous half-space (shear modulus G, Poisson's ratio nu), A_b = 4 L B:

    Gazetas (1991), chi = A_b / (4 L^2):   K_z = 2 G L / (1 - nu) (0.73 + 1.54 chi^0.75)
    Pais & Kausel (1988):                  K_z = G B / (1 - nu) (3.1 (L/B)^0.75 + 1.6)

two fits of rigorous (boundary-element) solutions; for the 2.6 m x 0.3 m sleeper
(L/B = 8.7) they differ by 4 %.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.integrate import quad

__all__ = ["boussinesq", "boussinesq_field", "hann_pulse", "hann_ramp", "pekeris_heaviside",
           "pekeris_smooth", "rectangle_stiffness_gazetas", "rectangle_stiffness_pais_kausel"]

GAMMA = math.sqrt((3.0 + math.sqrt(3.0)) / 4.0)
_A = math.sqrt(3.0 * math.sqrt(3.0) + 5.0)
_B = math.sqrt(3.0 * math.sqrt(3.0) - 5.0)
_C = (3.0 - math.sqrt(3.0)) / 4.0


def boussinesq(P: float, mu: float, nu: float, r: float) -> float:
    """Static surface displacement (downward) at r under a point load P: P(1-nu)/(2 pi mu r)."""
    return P * (1.0 - nu) / (2.0 * math.pi * mu * r)


def boussinesq_field(P: float, mu: float, nu: float, xyz: np.ndarray) -> np.ndarray:
    """Displacement (n, 3) (x, y, z; z upward) at the points ``xyz`` (n, 3), z <= 0 and not
    the origin, under a downward point load P at the origin of the surface z = 0."""
    x, y, z = np.asarray(xyz, dtype=float).T
    d = -z
    r = np.hypot(x, y)
    rho = np.sqrt(r * r + d * d)
    c = P / (4.0 * math.pi * mu)
    ur = c * (r * d / rho**3 - (1.0 - 2.0 * nu) * r / (rho * (rho + d)))
    ud = c * (d * d / rho**3 + 2.0 * (1.0 - nu) / rho)
    safe = np.where(r > 0.0, r, 1.0)
    cos, sin = np.where(r > 0.0, x / safe, 0.0), np.where(r > 0.0, y / safe, 0.0)
    return np.column_stack([ur * cos, ur * sin, -ud])


def _half_sides(a: float, b: float) -> tuple[float, float]:
    """(L, B), L >= B, of a rectangle of sides a and b (m), refused unless both are > 0."""
    if not (math.isfinite(a) and math.isfinite(b) and a > 0.0 and b > 0.0):
        raise ValueError(f"a rectangle needs two sides > 0 m, got {a!r} and {b!r}")
    return 0.5 * max(a, b), 0.5 * min(a, b)


def rectangle_stiffness_gazetas(G: float, nu: float, a: float, b: float) -> float:
    """Static vertical stiffness (N/m) of a rigid a x b rectangle on a half-space, Gazetas
    (1991, "Formulas and charts for impedances of surface and embedded foundations")."""
    L, B = _half_sides(a, b)
    chi = B / L  # A_b / (4 L^2) with A_b = 4 L B
    return 2.0 * G * L / (1.0 - nu) * (0.73 + 1.54 * chi**0.75)


def rectangle_stiffness_pais_kausel(G: float, nu: float, a: float, b: float) -> float:
    """Static vertical stiffness (N/m) of a rigid a x b rectangle on a half-space, Pais and
    Kausel (1988, "Approximate formulas for dynamic stiffnesses of rigid foundations")."""
    L, B = _half_sides(a, b)
    return G * B / (1.0 - nu) * (3.1 * (L / B) ** 0.75 + 1.6)


def pekeris_heaviside(t: float, r: float, mu: float, c_s: float, P: float = 1.0) -> float:
    """Downward surface displacement for a Heaviside point load (nu = 1/4)."""
    tau = c_s * t / r
    base = P / (math.pi * mu * r)
    if tau <= 1.0 / math.sqrt(3.0):
        return 0.0
    if tau < 1.0:
        return (
            base
            / 32.0
            * (
                6.0
                - _A / math.sqrt(GAMMA**2 - tau * tau)
                + _B / math.sqrt(tau * tau - _C)
                - math.sqrt(3.0) / math.sqrt(tau * tau - 0.25)
            )
        )
    if tau < GAMMA:
        return base / 16.0 * (6.0 - _A / math.sqrt(GAMMA**2 - tau * tau))
    return 3.0 * base / 8.0


def hann_pulse(s: float, T: float) -> float:
    """Unit-area Hann pulse on [0, T]: (1 - cos(2 pi s/T)) / T."""
    if s <= 0.0 or s >= T:
        return 0.0
    return (1.0 - math.cos(2.0 * math.pi * s / T)) / T


def hann_ramp(t: float, T: float) -> float:
    """R(t) = int_0^t hann_pulse: a C^2 ramp from 0 to 1 over [0, T]."""
    if t <= 0.0:
        return 0.0
    if t >= T:
        return 1.0
    return t / T - math.sin(2.0 * math.pi * t / T) / (2.0 * math.pi)


def pekeris_smooth(
    times: np.ndarray, r: float, mu: float, c_s: float, T: float, P: float = 1.0
) -> np.ndarray:
    """Downward displacement under P * hann_ramp(t, T): w_H convolved with the Hann pulse."""
    arrivals = [r / c_s * x for x in (1.0 / math.sqrt(3.0), 1.0, GAMMA)]
    out = np.zeros(len(times))
    tol = 1e-9 * boussinesq(P, mu, 0.25, r)  # absolute tolerance: 1e-9 of the static value
    for n, t in enumerate(times):
        lo, hi = max(0.0, t - T), t
        if hi <= arrivals[0]:
            continue
        lo = max(lo, arrivals[0])
        pts = sorted({lo, hi, *[a for a in arrivals if lo < a < hi]})
        total = 0.0
        for a, b in itertools.pairwise(pts):
            val, _ = quad(
                lambda s, t=t: hann_pulse(t - s, T) * pekeris_heaviside(s, r, mu, c_s, P),
                a,
                b,
                limit=200,
                epsabs=tol,
                epsrel=1e-9,
            )
            total += val
        out[n] = total
    return out
