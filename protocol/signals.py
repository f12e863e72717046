"""Coupling inputs over one macro step, as samples of a polynomial in time.

The master sends, for each input variable and each macro step [t, t+H], the
values of a polynomial of order k (0, 1 or 2) at the k+1 equally spaced nodes

    tau_j = t + j*H/k,  j = 0..k        (k >= 1);   tau_0 = t  (k = 0)

(PROTOCOL.md §5.4). Order 0 is the zeroth-order hold of the paper (§3). A
solver evaluates the Lagrange interpolant through those samples at each of
its own microsteps; extrapolation and interpolation policy live in the master
only, so every solver needs nothing but :meth:`InputSignal.evaluate`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAX_ORDER", "InputSignal", "sample_nodes"]

MAX_ORDER = 2


def sample_nodes(t: float, H: float, order: int) -> np.ndarray:
    """The times at which an order-``order`` input is sampled on [t, t+H]."""
    if order == 0:
        return np.array([t])
    return t + H * np.arange(order + 1) / order


class InputSignal:
    """u(tau) on [t, t+H] from polynomial samples of shape (order+1, *shape).

    ``evaluate`` writes into a caller-owned array so that a solver's hot loop
    allocates nothing per microstep.

    ``finite`` is True when the samples are already known to hold no NaN or
    infinity: the server runtime checks every input array on admission
    (PROTOCOL.md §7), so :meth:`railcosim.protocol.solver.Solver.step` need not check
    them again; a signal built by hand says False and is checked there.
    """

    __slots__ = ("H", "_weights_buf", "finite", "order", "samples", "shape", "t")

    def __init__(self, t: float, H: float, samples: np.ndarray):
        if type(samples) is not np.ndarray or samples.dtype != np.float64:
            samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim < 1 or not 1 <= samples.shape[0] <= MAX_ORDER + 1:
            raise ValueError(
                f"input samples must have shape (order+1, ...) with order in 0..{MAX_ORDER}, "
                f"got shape {samples.shape}"
            )
        if not H > 0.0:
            raise ValueError(f"macro step H must be > 0, got {H!r}")
        self.t = float(t)
        self.H = float(H)
        self.samples = samples
        self.order = samples.shape[0] - 1
        self.shape = samples.shape[1:]
        self._weights_buf: np.ndarray | None = None  # allocated on first use
        self.finite = False

    @classmethod
    def _from_admitted(cls, t: float, H: float, samples: np.ndarray) -> InputSignal:
        """For the runtime: samples it has validated (float64, shape (order+1, ...) with
        order <= MAX_ORDER, finite), t and H finite floats. No check repeated; H > 0 is
        checked by ``Solver.step`` before the signal is evaluated."""
        sig = cls.__new__(cls)
        sig.t = t
        sig.H = H
        sig.samples = samples
        sig.order = samples.shape[0] - 1
        sig.shape = samples.shape[1:]
        sig._weights_buf = None
        sig.finite = True
        return sig

    def weights(self, tau: float) -> np.ndarray:
        """Lagrange weights w_j(tau) such that u(tau) = sum_j w_j * samples[j]."""
        w = self._weights_buf
        k = self.order
        if w is None:
            w = self._weights_buf = np.empty(k + 1)
        if k == 0:
            w[0] = 1.0
            return w
        s = (tau - self.t) / self.H * k  # position in units of node spacing
        if k == 1:
            w[0] = 1.0 - s
            w[1] = s
        else:  # k == 2, nodes 0, 1, 2
            w[0] = 0.5 * (s - 1.0) * (s - 2.0)
            w[1] = -s * (s - 2.0)
            w[2] = 0.5 * s * (s - 1.0)
        return w

    def evaluate(self, tau: float, out: np.ndarray | None = None) -> np.ndarray:
        """u(tau); into ``out`` (shape ``self.shape``) when given."""
        w = self.weights(tau)
        if out is None:
            out = np.empty(self.shape)
        np.multiply(self.samples[0], w[0], out=out)
        for j in range(1, self.order + 1):
            out += w[j] * self.samples[j]
        return out

    def derivative(self, tau: float, out: np.ndarray | None = None) -> np.ndarray:
        """du/dtau at tau (zero for order 0)."""
        if out is None:
            out = np.empty(self.shape)
        k = self.order
        if k == 0:
            out[...] = 0.0
            return out
        s = (tau - self.t) / self.H * k
        ds = k / self.H
        if k == 1:
            np.subtract(self.samples[1], self.samples[0], out=out)
            out *= ds
            return out
        d0 = (s - 1.5) * ds
        d1 = -(2.0 * s - 2.0) * ds
        d2 = (s - 0.5) * ds
        np.multiply(self.samples[0], d0, out=out)
        out += d1 * self.samples[1]
        out += d2 * self.samples[2]
        return out

    def coefficients(self) -> np.ndarray:
        """Monomial coefficients c_m with u(t + s) = sum_m c_m s^m, s in [0, H].

        Shape (order+1, *shape). Exact integrators (the oscillator) use these.
        """
        k = self.order
        y = self.samples
        if k == 0:
            return y.copy()
        h = self.H / k
        if k == 1:
            return np.stack([y[0], (y[1] - y[0]) / h])
        c0 = y[0]
        c2 = (y[2] - 2.0 * y[1] + y[0]) / (2.0 * h * h)
        c1 = (y[1] - y[0]) / h - c2 * h
        return np.stack([c0, c1, c2])
