"""Monolithic exact solution of the two-mass oscillator by matrix exponential.

With z = [x1, v1, x2, v2] (x up, relative to the unloaded springs)::

    m1 x1'' = -k1 x1 - d1 x1' + kc (x2 - x1) + dc (x2' - x1')
    m2 x2'' = -k2 x2 - d2 x2' - kc (x2 - x1) - dc (x2' - x1')

i.e. z' = A z, and z(t) = expm(A (t - t0)) z0 exactly (to rounding). The
ballast (coupling) force on mass 2, positive downward (railcosim.protocol.variables),
is f = kc (x2 - x1) + dc (v2 - v1).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .params import OscillatorParams

__all__ = ["ballast_force", "exact_solution", "system_matrix"]


def system_matrix(p: OscillatorParams) -> np.ndarray:
    """A of z' = A z for z = [x1, v1, x2, v2]."""
    return np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-(p.k1 + p.kc) / p.m1, -(p.d1 + p.dc) / p.m1, p.kc / p.m1, p.dc / p.m1],
            [0.0, 0.0, 0.0, 1.0],
            [p.kc / p.m2, p.dc / p.m2, -(p.k2 + p.kc) / p.m2, -(p.d2 + p.dc) / p.m2],
        ]
    )


def exact_solution(p: OscillatorParams, times: np.ndarray, t0: float = 0.0) -> np.ndarray:
    """z(t) for every t in ``times``: shape (len(times), 4), columns x1, v1, x2, v2.

    One expm per time (not a repeated product of expm(A H)), so the rounding
    error does not grow with the number of steps.
    """
    A = system_matrix(p)
    z0 = np.array([p.x0[0], p.v0[0], p.x0[1], p.v0[1]])
    times = np.asarray(times, dtype=float)
    return np.array([expm(A * (t - t0)) @ z0 for t in times.ravel()]).reshape((*times.shape, 4))


def ballast_force(p: OscillatorParams, z: np.ndarray) -> np.ndarray:
    """Force of the coupling element on mass 2, positive downward: kc(x2-x1) + dc(v2-v1)."""
    z = np.asarray(z)
    return p.kc * (z[..., 2] - z[..., 0]) + p.dc * (z[..., 3] - z[..., 1])
