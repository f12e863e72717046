"""Accelerations of the coupling iteration within a macro step (DESIGN §2, beyond the paper).

The iteration (:mod:`master.iteration`) looks for the fixed point x = S(x) of
one macro step's interface map: x holds the iterated coupling outputs at
t_{n+1} (scaled, flattened: :class:`master.iteration.InterfaceVector`),
S(x) what the solvers return when their inputs interpolate through x. The
residual is r = S(x) - x. An acceleration proposes the next x from the
pairs (x_k, S(x_k)) seen in the current macro step:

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
  updates (tested); columns of earlier macro steps are not reused.

Registry: :data:`ACCELERATIONS`, name -> class; every entry is tested
against the same contract (tests/master/test_master_acceleration.py).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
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
        self.start()

    def start(self) -> None:
        """Forget the previous macro step's iterations."""
        self._size: int | None = None
        self._start_impl()

    def next(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The next iterate from x_k and S(x_k) (1-D, same size throughout a macro step)."""
        x = np.asarray(x, dtype=float)
        s = np.asarray(s, dtype=float)
        if x.ndim != 1 or x.shape != s.shape:
            raise ValueError(f"x and S(x) must be 1-D of one size, got {x.shape} and {s.shape}")
        if self._size is None:
            self._size = x.size
        elif x.size != self._size:
            raise ValueError(
                f"interface size changed within a macro step: {self._size} -> {x.size}"
            )
        return np.asarray(self._next_impl(x, s), dtype=float)

    @abstractmethod
    def _start_impl(self) -> None: ...

    @abstractmethod
    def _next_impl(self, x: np.ndarray, s: np.ndarray) -> np.ndarray: ...


class ConstantRelaxation(Acceleration):
    NAME = "constant"

    def _start_impl(self) -> None:
        pass

    def _next_impl(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        return x + self.omega * (s - x)


class Aitken(Acceleration):
    NAME = "aitken"

    def _start_impl(self) -> None:
        self._r_prev: np.ndarray | None = None
        self.current = self.omega  # omega_k, readable for diagnostics

    def _next_impl(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        r = s - x
        if self._r_prev is None:
            self.current = self.omega
        else:
            dr = r - self._r_prev
            denom = float(dr @ dr)
            if denom > 0.0:  # else r repeats exactly: keep the last factor
                self.current = -self.current * float(self._r_prev @ dr) / denom
        self._r_prev = r
        return x + self.current * r


class IQNILS(Acceleration):
    NAME = "iqn-ils"

    #: Singular values below this fraction of the largest are dropped (nearly
    #: dependent difference columns), as a truncated least-squares solve.
    RCOND = 1e-10

    def _start_impl(self) -> None:
        self._r: list[np.ndarray] = []
        self._s: list[np.ndarray] = []

    def _next_impl(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        r = s - x
        self._r.append(r)
        self._s.append(s)
        if len(self._r) == 1:
            return x + self.omega * r
        # Newest differences first; at most as many columns as unknowns.
        keep = min(len(self._r) - 1, x.size)
        V = np.column_stack([self._r[-1 - i] - self._r[-2 - i] for i in range(keep)])
        W = np.column_stack([self._s[-1 - i] - self._s[-2 - i] for i in range(keep)])
        c, *_ = np.linalg.lstsq(V, -r, rcond=self.RCOND)
        return s + W @ c


ACCELERATIONS: dict[str, type[Acceleration]] = {
    cls.NAME: cls for cls in (ConstantRelaxation, Aitken, IQNILS)
}
