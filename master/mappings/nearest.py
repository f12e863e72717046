"""Nearest-neighbour mapping: each point takes the value of the nearest point of the other side.

W[i, j] = 1 for j the source point nearest to target point i (the lower index of two at
the same distance), 0 elsewhere. A constant field is reproduced exactly (one 1 per row);
spread conservatively, each force goes whole to one point, so the total force is exact
but its moment changes by f_i (x_j - x_i): at most max|f| times the largest distance to a
nearest point (half the coarser side's spacing when both are equally spaced).
"""

from __future__ import annotations

import numpy as np

from .base import PointMapping

__all__ = ["Nearest"]


class Nearest(PointMapping):
    NAME = "nearest"

    def _weights_impl(self, source: np.ndarray, target: np.ndarray) -> np.ndarray:
        # argmin takes the first of equal distances: the lower index on a tie.
        j = np.argmin(np.abs(target[:, None] - source[None, :]), axis=1)
        W = np.zeros((target.size, source.size))
        W[np.arange(target.size), j] = 1.0
        return W
