"""The sleeper-ballast-ground chain as a coupled system, against the matrix exponential.

::

    sleeper m_s  (upper block, 1 DOF: K_v = k_b, C_v = d_b, the upper half of the element)
       |  ballast k_b, d_b        <- the element the monolith joins across the blocks
    ground m_g   (lower block, 1 DOF: spring k_g, dashpot c_g and beta k_g damping to fixed)

The reference is built here by hand, not from railcosim.monolithic.system: the
first-order system y' = A y + f with

    M = diag(m_s, m_g),  K = [[k_b, -k_b], [-k_b, k_b + k_g]],
    C = [[d_b, -d_b], [-d_b, d_b + c_g + beta k_g]],

and a constant load F (weights), solved exactly by expm of the augmented
matrix [[A, f], [0, 0]] t. The paper's values: m_s = 90.84 kg, k_b = 25.5 MN/m,
d_b = 40 kNs/m; ground: m_g = 416 kg (the CI mesh's rigid-surface mass),
k_g = 7.5 MN/m, c_g = 44 kNs/m (a soft-soil footing's static stiffness and
radiation dashpot), beta = 4e-4 s.

Asserted: the trapezoidal rule's global error is second order — the
log-log slope over h = 1e-4, 5e-5, 2.5e-5 s is 2 +- 0.1 (the fastest mode,
omega ~ 600 rad/s, has omega h <= 0.06, deep in the asymptotic range; the
next error term moves the slope by ~(omega h)^2 < 0.01; measured 2.000) —
and the error at h = 2.5e-5 s is below 2e-5 of the response (measured
8.6e-6: the phase error (omega h)^2/12 per radian over ~30 rad); the two
soil solvers (PCG, direct) agree to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from mono_cases import State, Trapezoidal
from railcosim.monolithic.system import CoupledSystem, LowerBlock, UpperBlock
from scipy.linalg import expm

M_S, M_G = 90.84, 416.0
K_B, D_B = 25.5e6, 40e3
K_G, C_G, BETA = 7.5e6, 44e3, 4e-4
F = np.array([-M_S * 9.81, -M_G * 9.81])
T_END = 0.05
X0 = np.array([1e-3, -2e-4])
V0 = np.array([0.0, 0.3])


def chain() -> CoupledSystem:
    up = UpperBlock(sp.csr_matrix([[M_S]]), sp.csr_matrix([[D_B]]), sp.csr_matrix([[K_B]]),
                    F[:1].copy(), np.array([0]))
    lo = LowerBlock(np.array([M_G]), sp.csr_matrix([[K_G]]), BETA, np.array([C_G]),
                    np.array([0]), F[1:].copy())
    return CoupledSystem(up, lo, K_B, D_B)


def reference(times: np.ndarray) -> np.ndarray:
    M = np.diag([M_S, M_G])
    K = np.array([[K_B, -K_B], [-K_B, K_B + K_G]])
    C = np.array([[D_B, -D_B], [-D_B, D_B + C_G + BETA * K_G]])
    Mi = np.linalg.inv(M)
    A = np.zeros((5, 5))
    A[:2, 2:4] = np.eye(2)
    A[2:4, :2] = -Mi @ K
    A[2:4, 2:4] = -Mi @ C
    A[2:4, 4] = Mi @ F
    y0 = np.r_[X0, V0, 1.0]
    return np.array([(expm(A * t) @ y0)[:2] for t in times])


def integrate(h: float, solver: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    system = chain()
    tr = Trapezoidal(system, h, soil_solver=solver)
    K = np.array([[K_B, -K_B], [-K_B, K_B + K_G]])
    C = np.array([[D_B, -D_B], [-D_B, D_B + C_G + BETA * K_G]])
    a0 = (F - C @ V0 - K @ X0) / np.array([M_S, M_G])
    s = State(0.0, X0[:1].copy(), V0[:1].copy(), a0[:1].copy(), X0[1:].copy(), V0[1:].copy(),
              a0[1:].copy())
    n = round(T_END / h)
    out = np.zeros((n + 1, 2))
    out[0] = X0
    for k in range(1, n + 1):
        tr.step(s)
        out[k] = (s.q[0], s.u[0])
    return h * np.arange(n + 1), out


def test_second_order_convergence_to_the_matrix_exponential():
    hs = (1e-4, 5e-5, 2.5e-5)
    errs = []
    for h in hs:
        t, x = integrate(h)
        ref = reference(t[::round(1e-3 / h)])
        errs.append(float(np.max(np.abs(x[::round(1e-3 / h)] - ref)) / np.max(np.abs(ref))))
    slope = float(np.polyfit(np.log(hs), np.log(errs), 1)[0])
    print(f"two-DOF chain: relative errors {errs}, slope {slope:.3f}")
    assert slope == pytest.approx(2.0, abs=0.1)
    assert errs[-1] < 2e-5


def test_pcg_and_direct_soil_solvers_agree():
    _, a = integrate(1e-4, "pcg")
    _, b = integrate(1e-4, "direct")
    assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))
