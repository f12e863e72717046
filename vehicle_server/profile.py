"""Rail vertical profile r(x) (irregularity), m, positive upward.

The samples of :class:`~railcosim.vehicle_server.parameters.ProfileParams` are turned
once into a not-a-knot cubic spline (``scipy.interpolate.CubicSpline``) whose
piecewise coefficients the compiled integrator evaluates; outside the sampled
range the end value is held. No profile (the default) is r = 0, stored as an
empty table.

:func:`rail_profile` superposes the three sources of r(x): the explicit samples
(``model.profile``), the random unevenness (:mod:`.unevenness`) and the local defects
(:mod:`.defects`). With the explicit samples alone they are used as given; otherwise the
sum is sampled on the union of the unevenness grid, every defect's samples, the
explicit samples and the rail's two ends (those on the rail), each source evaluated
exactly there (the explicit one by its own spline, end values held).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.interpolate import CubicSpline

from .defects import defect_samples, defect_value
from .parameters import ProfileParams, VehicleParams
from .unevenness import Unevenness

__all__ = ["profile_table", "profile_value", "rail_profile"]


def rail_profile(params: VehicleParams) -> tuple[ProfileParams | None, Unevenness | None]:
    """The superposed profile samples (None: a smooth rail) and the unevenness drawn."""
    x_lo, x_hi = params.rail_extent
    uneven = (None if params.unevenness is None
              else Unevenness.generate(params.unevenness, x_lo, x_hi))
    if uneven is None and not params.defects:
        return params.profile, None
    parts = [np.array([x_lo, x_hi])]
    if uneven is not None:
        parts.append(uneven.x[uneven.x <= x_hi])
    parts += [defect_samples(d) for d in params.defects]
    if params.profile is not None:
        parts.append(np.asarray(params.profile.x, dtype=np.float64))
    x = np.unique(np.concatenate(parts))
    x = x[(x >= x_lo) & (x <= x_hi)]
    # drop abscissae closer than 1e-9 m to their predecessor (a spline knot pair that close
    # would make the interpolation ill-conditioned)
    x = x[np.concatenate(([True], np.diff(x) > 1e-9))]
    r = np.zeros_like(x)
    if params.profile is not None:
        px = np.asarray(params.profile.x, dtype=np.float64)
        bc = "not-a-knot" if len(px) > 3 else "natural"
        spline = CubicSpline(px, np.asarray(params.profile.r, dtype=np.float64), bc_type=bc)
        r += spline(np.clip(x, px[0], px[-1]))
    if uneven is not None:
        on_grid = np.isin(x, uneven.x)
        idx = np.searchsorted(uneven.x, x[on_grid])
        r[on_grid] += uneven.r[idx]
        r[~on_grid] += uneven.evaluate(x[~on_grid])
    for d in params.defects:
        r += defect_value(d, x)
    return ProfileParams(tuple(x.tolist()), tuple(r.tolist())), uneven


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
