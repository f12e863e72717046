"""Extrapolation / interpolation of coupling inputs from the output history.

For macro step [t, t+H] with input order k, the master sends the k+1 samples
u(tau_j), tau_j = :func:`railcosim.protocol.signals.sample_nodes` (t, H, k), of the
Lagrange polynomial through the last k+1 history points (t_i, y_i)::

    p(tau) = sum_i y_i * prod_{m != i} (tau - t_m) / (t_i - t_m)

If the newest point is at t+H (Gauss-Seidel's second solver, or a repeated
start-up pass) this is interpolation; otherwise extrapolation. With fewer
than k+1 points the polynomial has the degree the history allows (reduced
order at the start), but the k+1 samples are always sent, so the solvers see
one input order for the whole run. An input of order k has a local error
O(H^(k+1)), so a non-iterative co-simulation converges with global order k+1
(Busch 2016; the test suite measures it).

Registry: :data:`EXTRAPOLATIONS` maps the order (0 = the paper's
zeroth-order hold) to its class.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from railcosim.protocol.signals import sample_nodes

__all__ = [
    "EXTRAPOLATIONS",
    "Extrapolation",
    "LinearExtrapolation",
    "QuadraticExtrapolation",
    "ZeroOrderHold",
    "lagrange_weights",
]


def lagrange_weights(nodes: np.ndarray, at: np.ndarray) -> np.ndarray:
    """W[j, i] = L_i(at[j]) for the Lagrange basis on ``nodes`` (distinct)."""
    nodes = np.asarray(nodes, dtype=float)
    at = np.asarray(at, dtype=float)
    W = np.ones((at.size, nodes.size))
    for i, ti in enumerate(nodes):
        for m, tm in enumerate(nodes):
            if m != i:
                W[:, i] *= (at - tm) / (ti - tm)
    return W


class Extrapolation:
    """Builds the input samples of order ``ORDER`` from history points.

    :meth:`samples` does the bookkeeping (point selection, reduced order,
    shapes); :meth:`_samples_impl` evaluates the polynomial.
    """

    ORDER: ClassVar[int]

    def __init__(self) -> None:
        # Weights depend only on the node offsets in units of H: on the fixed
        # macro grid a handful of patterns recur, so they are computed once.
        self._weights: dict[tuple[float, ...], np.ndarray] = {}

    def samples(
        self, times: Sequence[float], values: Sequence[np.ndarray], t: float, H: float
    ) -> np.ndarray:
        """Samples of shape (ORDER+1, *value_shape) for [t, t+H].

        ``times``/``values``: history, oldest first; the newest ORDER+1 are
        used (fewer at the start). Raises ValueError on an empty history.
        """
        if len(times) != len(values) or not times:
            raise ValueError("extrapolation needs at least one history point")
        k = self.ORDER
        use = min(k + 1, len(times))
        if use == 1:  # a hold: no weights needed
            y = np.ascontiguousarray(values[-1], dtype=float)
            if k == 0:  # a view, not a copy: history arrays are never mutated
                return y.reshape((1, *y.shape))
            return np.repeat(y[None], k + 1, axis=0)
        offsets = tuple(round((x - t) / H, 9) for x in times[-use:])
        W = self._weights.get(offsets)
        if W is None:
            W = self._weights_impl(np.array(offsets), sample_nodes(0.0, 1.0, k))
            self._weights[offsets] = W
        ys = np.stack([np.asarray(v, dtype=float) for v in values[-use:]])
        out = W @ ys.reshape(use, -1)
        return out.reshape((k + 1, *ys.shape[1:]))

    def _weights_impl(self, nodes: np.ndarray, at: np.ndarray) -> np.ndarray:
        """W[j, i]: weight of history point i in sample j (nodes, at in units of H)."""
        return lagrange_weights(nodes, at)


class ZeroOrderHold(Extrapolation):
    """Order 0: the newest output held over the step (paper §3, ZOH)."""

    ORDER = 0


class LinearExtrapolation(Extrapolation):
    """Order 1: line through the two newest outputs."""

    ORDER = 1


class QuadraticExtrapolation(Extrapolation):
    """Order 2: parabola through the three newest outputs."""

    ORDER = 2


EXTRAPOLATIONS: dict[int, type[Extrapolation]] = {
    0: ZeroOrderHold,
    1: LinearExtrapolation,
    2: QuadraticExtrapolation,
}
