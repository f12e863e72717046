"""Ground-vibration indicators of one results file (:mod:`railcosim.railway.ppv` on its receivers).

The receiver line (distances from the track centre line) and its velocity
histories come from ``/receivers`` (:class:`railcosim.railway.results_reader.Receivers`);
the point under the mid-track sleeper is not on the line and is left out.
"""

from __future__ import annotations

import logging

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .ppv import BandLevels, PPVTable, band_levels, ppv_table
from .results_reader import Receivers, Results

__all__ = ["bands_of", "ppv_of", "receivers_of", "uniform_samples"]

log = logging.getLogger(__name__)


def receivers_of(res: Results) -> Receivers:
    """The receivers of ``res``, or :class:`InvalidArgument` naming the file."""
    rec = res.receivers
    if rec is None or rec.time.size == 0:
        raise InvalidArgument(str(res.path), "holds no receiver samples (/receivers)")
    return rec


def ppv_of(res: Results) -> PPVTable:
    """PPV (Eq. 6b), PPV_tot (Eq. 6a) and KB_Fmax at every receiver distance of ``res``."""
    rec = receivers_of(res)
    line = rec.line
    return ppv_table(rec.distances, rec.velocity[:, line, :], rec.time)


def uniform_samples(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, v)`` on a uniform grid: as is when the samples are uniform (to 1e-6 of the
    interval), else linearly interpolated at the median interval (logged)."""
    d = np.diff(t)
    if d.size == 0:
        raise InvalidArgument("receivers", "one-third-octave levels need at least two samples")
    dt = float(np.median(d))
    if np.max(np.abs(d - dt)) <= 1e-6 * dt:
        return t, v
    grid = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt * (1 + 1e-12))) + 1)
    log.info("receiver samples are not uniform (dt %.4g..%.4g s): resampled at %.4g s",
             d.min(), d.max(), dt)
    flat = v.reshape(v.shape[0], -1)
    out = np.column_stack([np.interp(grid, t, flat[:, j]) for j in range(flat.shape[1])])
    return grid, out.reshape((grid.size, *v.shape[1:]))


def bands_of(res: Results, *, f_lo: float = 1.0, f_hi: float | None = None) -> BandLevels:
    """One-third-octave levels of v_z at every receiver distance (dB re 1e-9 m/s)."""
    rec = receivers_of(res)
    t, vz = uniform_samples(rec.time, rec.velocity[:, rec.line, 2])
    return band_levels(vz, t, f_lo=f_lo, f_hi=f_hi)
