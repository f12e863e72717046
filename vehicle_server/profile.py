"""Rail vertical profile r(x) (irregularity), m, positive upward.

The samples of :class:`~railcosim.vehicle_server.parameters.ProfileParams` are turned
once into a not-a-knot cubic spline (``scipy.interpolate.CubicSpline``) whose
piecewise coefficients the compiled integrator evaluates; outside the sampled
range the end value is held. No profile (the default) is r = 0, stored as an
empty table.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.interpolate import CubicSpline

from .parameters import ProfileParams

__all__ = ["profile_table", "profile_value"]


def profile_table(profile: ProfileParams | None) -> tuple[np.ndarray, np.ndarray]:
    """(breaks (n,), coefficients (4, n-1)) of the spline; empty arrays for no profile."""
    if profile is None:
        return np.zeros(0), np.zeros((4, 0))
    x = np.asarray(profile.x, dtype=np.float64)
    r = np.asarray(profile.r, dtype=np.float64)
    bc = "not-a-knot" if len(x) > 3 else "natural"
    spline = CubicSpline(x, r, bc_type=bc)
    return np.ascontiguousarray(spline.x), np.ascontiguousarray(spline.c)


@numba.njit(cache=True)
def profile_value(x: float, breaks: np.ndarray, coef: np.ndarray) -> float:
    """r(x) from the spline table (0 when the table is empty)."""
    n = breaks.shape[0]
    if n == 0:
        return 0.0
    if x <= breaks[0]:
        return coef[3, 0]
    if x >= breaks[n - 1]:
        s = breaks[n - 1] - breaks[n - 2]
        k = n - 2
    else:
        k = np.searchsorted(breaks, x, side="right") - 1
        s = x - breaks[k]
    return ((coef[0, k] * s + coef[1, k]) * s + coef[2, k]) * s + coef[3, k]
