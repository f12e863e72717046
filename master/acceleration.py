"""Accelerations of the coupling iteration within a macro step (beyond the paper).

The iteration (:mod:`railcosim.master.iteration`) looks for the fixed point x = S(x) of
one macro step's interface map: x holds the iterated coupling outputs at
t_{n+1} (flattened, in their units: :class:`railcosim.master.iteration.InterfaceVector`),
S(x) what the solvers return when their inputs interpolate through x. The
residual is r = S(x) - x. Inner products and least squares are weighted by
``weights`` (one per component: 1 / the variable's magnitude), so forces in
N and motions in m count alike; the iterates themselves stay in their units,
which lets IQN-ILS reuse the differences of earlier macro steps. An
acceleration proposes the next x from the pairs (x_k, S(x_k)) seen so far:

* ``constant`` -- x_{k+1} = x_k + omega r_k (omega = 1: plain fixed-point
  iteration; 0 < omega < 1 under-relaxes);
* ``aitken`` -- dynamic relaxation (Irons & Tuck 1969; Kuettler & Wall 2008):
  omega_k = -omega_{k-1} r_{k-1}^T (r_k - r_{k-1}) / |r_k - r_{k-1}|^2,
  omega_0 = omega at the start of every macro step; exact in one update for
  a scalar linear map;
* ``iqn-ils`` -- interface quasi-Newton with an inverse Jacobian from least
  squares (Degroote, Bathe & Vierendeels 2009): with V = [r_{i+1} - r_i] and
  W = [S(x_{i+1}) - S(x_i)] over this step's iterations, c = argmin
  |V c + r_k| and x_{k+1} = S(x_k) + W c; the first update relaxes with
  omega. For a linear map of dimension m it converges in at most m + 1
  updates (tested). ``reuse`` = q > 0 keeps the columns of the last q macro
  steps as well (newest first, at most m columns in all), so a step starts
  from the Jacobian estimate the previous ones built: on a linear time-
  invariant interface every step after the first converges in one update
  (tested; the oscillator: 2 passes per step instead of 4-5). Not the
  default: on the railway CI case (a moving load, 42 interface values) reuse
  = 8 gave 4.08 passes per step against 4.00 without, the interface
  Jacobian moving with the wheel.

Registry: :data:`ACCELERATIONS`, name -> class; every entry is tested
against the same contract (tests/master/test_master_acceleration.py).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from typing import ClassVar

import numpy as np

__all__ = ["ACCELERATIONS", "IQNILS", "Acceleration", "Aitken", "ConstantRelaxation"]


class Acceleration(ABC):
    """Proposes the next iterate; :meth:`next` checks, :meth:`_next_impl` computes."""

    NAME: ClassVar[str]

    def __init__(self, omega: float = 0.5):
        if not (0.0 < omega <= 2.0):
            raise ValueError(f"relaxation factor omega must be in (0, 2], got {omega!r}")
        self.omega = float(omega)
        self._size: int | None = None
        self.start()

    def start(self) -> None:
        """A new macro step: forget this step's iterations (IQN-ILS may keep past columns)."""
        self._start_impl()

    def next(self, x: np.ndarray, s: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """The next iterate from x_k and S(x_k) (1-D, one size for the whole run).

        ``weights``: positive, one per component (default all 1).
        """
        x = np.asarray(x, dtype=float)
        s = np.asarray(s, dtype=float)
        if x.ndim != 1 or x.shape != s.shape:
            raise ValueError(f"x and S(x) must be 1-D of one size, got {x.shape} and {s.shape}")
        w = np.ones_like(x) if weights is None else np.asarray(weights, dtype=float)
        if w.shape != x.shape or not np.all(w > 0.0):
            raise ValueError(f"weights must be positive and of shape {x.shape}")
        if self._size is None:
            self._size = x.size
        elif x.size != self._size:
            raise ValueError(f"interface size changed: {self._size} -> {x.size}")
        return np.asarray(self._next_impl(x, s, w), dtype=float)

    @abstractmethod
    def _start_impl(self) -> None: ...

    @abstractmethod
    def _next_impl(self, x: np.ndarray, s: np.ndarray, w: np.ndarray) -> np.ndarray: ...


class ConstantRelaxation(Acceleration):
    NAME = "constant"

    def _start_impl(self) -> None:
        pass

    def _next_impl(self, x: np.ndarray, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        return x + self.omega * (s - x)


class Aitken(Acceleration):
    NAME = "aitken"

    def _start_impl(self) -> None:
        self._r_prev: np.ndarray | None = None
        self.current = self.omega  # omega_k, readable for diagnostics

    def _next_impl(self, x: np.ndarray, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        r = s - x
        if self._r_prev is None:
            self.current = self.omega
        else:
            dr = (r - self._r_prev) * w
            denom = float(dr @ dr)
            if denom > 0.0:  # else r repeats exactly: keep the last factor
                self.current = -self.current * float((self._r_prev * w) @ dr) / denom
        self._r_prev = r
        return x + self.current * r


class IQNILS(Acceleration):
    NAME = "iqn-ils"

    #: Singular values below this fraction of the largest are dropped (nearly
    #: dependent difference columns), as a truncated least-squares solve.
    RCOND = 1e-10

    def __init__(self, omega: float = 0.5, reuse: int = 0):
        if isinstance(reuse, bool) or not isinstance(reuse, int) or reuse < 0:
            raise ValueError(f"reuse must be an integer >= 0 (macro steps), got {reuse!r}")
        self.reuse = reuse
        self._past: deque[tuple[list[np.ndarray], list[np.ndarray]]] = deque(maxlen=reuse or 1)
        self._r: list[np.ndarray] = []
        self._s: list[np.ndarray] = []
        super().__init__(omega)

    def _start_impl(self) -> None:
        if self.reuse and len(self._r) > 1:  # the finished step's differences, kept
            dv = [self._r[i + 1] - self._r[i] for i in range(len(self._r) - 1)][::-1]
            dw = [self._s[i + 1] - self._s[i] for i in range(len(self._s) - 1)][::-1]
            self._past.appendleft((dv, dw))
        self._r = []
        self._s = []

    def _columns(self, limit: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Difference columns, newest first: this step's, then the kept steps'."""
        dv = [self._r[-1 - i] - self._r[-2 - i] for i in range(len(self._r) - 1)]
        dw = [self._s[-1 - i] - self._s[-2 - i] for i in range(len(self._s) - 1)]
        if self.reuse:
            for pv, pw in self._past:
                dv += pv
                dw += pw
        return dv[:limit], dw[:limit]

    def _next_impl(self, x: np.ndarray, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        r = s - x
        self._r.append(r)
        self._s.append(s)
        dv, dw = self._columns(x.size)
        if not dv:
            return x + self.omega * r
        V = np.column_stack(dv) * w[:, None]
        c, *_ = np.linalg.lstsq(V, -r * w, rcond=self.RCOND)
        return s + np.column_stack(dw) @ c


ACCELERATIONS: dict[str, type[Acceleration]] = {
    cls.NAME: cls for cls in (ConstantRelaxation, Aitken, IQNILS)
}
