"""Linear mapping: piecewise-linear interpolation along the track.

A target point x in [x_k, x_{k+1}] of the source points takes (1 - s) v_k + s v_{k+1},
s = (x - x_k) / (x_{k+1} - x_k); one on a source point takes its value exactly. Every
linear field a + b x is reproduced (rows sum to 1 and W x_source = x_target), so,
spread conservatively with W^T, both the total force and its moment are exact; the
interpolation error of a smooth field is O(h^2), h the source's spacing. One source
point: its value everywhere (the span is that point).
"""

from __future__ import annotations

import numpy as np

from .base import PointMapping

__all__ = ["Linear"]


class Linear(PointMapping):
    NAME = "linear"

    def _weights_impl(self, source: np.ndarray, target: np.ndarray) -> np.ndarray:
        W = np.zeros((target.size, source.size))
        if source.size == 1:
            W[:, 0] = 1.0
            return W
        k = np.clip(np.searchsorted(source, target, side="right") - 1, 0, source.size - 2)
        s = np.clip((target - source[k]) / (source[k + 1] - source[k]), 0.0, 1.0)
        rows = np.arange(target.size)
        W[rows, k] = 1.0 - s
        W[rows, k + 1] = s
        return W
