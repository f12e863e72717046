"""Local rail defects superposed on the rail profile r(x) (m, up +).

``joint_dip``: the (1 - cos) dip of a dipped rail joint, the shape of the dipped-joint
model of Jenkins, H. H. et al., "The effect of track and vehicle parameters on
wheel/rail vertical dynamic forces", Railway Engineering Journal 3 (1974) 2-16, as used
for a local cosine defect throughout the track-dynamics literature:

    r(x) = -depth / 2 (1 + cos(2 pi (x - x_d) / length)),  |x - x_d| <= length / 2,

0 elsewhere: -depth at the centre x_d, value and slope continuous at both ends.
"""

from __future__ import annotations

import math

import numpy as np

from .parameters import DefectParams

__all__ = ["defect_samples", "defect_value"]

#: Samples of a dip a length (its spline is then exact to 5/384 (2 pi / 32)^4 = 2e-5
#: of the depth inside), and zero samples kept at that spacing for PADDING lengths on
#: each side, so the spline's ringing from the curvature jump at the ends dies out.
SAMPLES_PER_LENGTH = 32
PADDING = 1.0


def defect_value(defect: DefectParams, x: np.ndarray) -> np.ndarray:
    """r(x) of one defect (m)."""
    x = np.asarray(x, dtype=np.float64)
    u = (x - defect.x) / defect.length
    inside = np.abs(u) <= 0.5
    return np.where(inside, -0.5 * defect.depth * (1.0 + np.cos(2.0 * math.pi * u)), 0.0)


def defect_samples(defect: DefectParams) -> np.ndarray:
    """Abscissae (m) the rail profile is sampled at for this defect."""
    half = 0.5 + PADDING
    m = round(2.0 * half * SAMPLES_PER_LENGTH)
    return defect.x + defect.length * np.linspace(-half, half, m + 1)
