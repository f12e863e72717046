"""Banded linear algebra for the track matrices (compiled kernels, half-bandwidth 4).

With the track's DOF ordering (rail node w, theta, then its sleeper; see
:mod:`railcosim.vehicle_server.track`) every matrix of the model has half-bandwidth
KD = 4 (w_j ... theta_{j+1} with a sleeper between), so the kernels are
written for KD = 4 with the inner loops unrolled: a triangular solve is a
latency-bound recurrence and this is what makes it fast. Storage, row-wise
so each row is contiguous:

* a matrix A as ``rows`` (n, 2 KD + 1): ``rows[i, c] = A[i, i - KD + c]``
  (zero outside the matrix);
* the Cholesky factor L (A = L L^T) as ``fac`` (n, KD + 1):
  ``fac[i, c] = L[i, i - KD + c]`` for c < KD and ``fac[i, KD] = 1 / L[i, i]``
  (the reciprocal, so the solves only multiply).

A factorisation costs O(n KD^2), a solve O(n KD): microseconds for ~500
DOF. :func:`band_solve2` solves two right-hand sides in the same sweep, which
hides the recurrence's latency (the second solve is almost free). All
kernels work in place on caller-owned arrays.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.sparse as sp

__all__ = [
    "KD",
    "band_cholesky",
    "band_matvec",
    "band_matvec3",
    "band_solve",
    "band_solve2",
    "bandwidth",
    "to_rows",
]

KD = 4


def bandwidth(A: sp.spmatrix) -> int:
    """Half-bandwidth of a sparse matrix (max |i - j| over its stored entries)."""
    coo = sp.coo_matrix(A)
    if coo.nnz == 0:
        return 0
    return int(np.max(np.abs(coo.row - coo.col)))


def to_rows(A: sp.spmatrix) -> np.ndarray:
    """Row band form (n, 2 KD + 1) of the sparse matrix ``A`` (half-bandwidth <= KD)."""
    coo = sp.coo_matrix(A)
    n = A.shape[0]
    c = coo.col - coo.row + KD
    if np.any((c < 0) | (c > 2 * KD)):
        raise ValueError(f"matrix half-bandwidth {bandwidth(A)} exceeds {KD}")
    rows = np.zeros((n, 2 * KD + 1))
    np.add.at(rows, (coo.row, c), coo.data)
    return rows


@numba.njit(cache=True)
def band_cholesky(rows: np.ndarray, fac: np.ndarray) -> bool:
    """Cholesky factor of the symmetric positive definite A (row band form) into ``fac``.

    Returns False (``fac`` partly written) if A is not positive definite.
    """
    n = rows.shape[0]
    for i in range(n):
        m0 = max(0, i - KD)
        for k in range(m0, i + 1):
            s = rows[i, k - i + KD]
            for m in range(m0, k):
                s -= fac[i, m - i + KD] * fac[k, m - k + KD]
            if k == i:
                if not s > 0.0:
                    return False
                fac[i, KD] = 1.0 / math.sqrt(s)
            else:
                fac[i, k - i + KD] = s * fac[k, KD]
    return True


@numba.njit(cache=True)
def band_solve(fac: np.ndarray, x: np.ndarray) -> None:
    """Solve L L^T x = b in place (``x`` holds b on entry)."""
    n = fac.shape[0]
    for i in range(min(n, KD)):
        s = x[i]
        for c in range(KD - i, KD):
            s -= fac[i, c] * x[i - KD + c]
        x[i] = s * fac[i, KD]
    for i in range(KD, n):
        x[i] = (
            x[i] - fac[i, 0] * x[i - 4] - fac[i, 1] * x[i - 3] - fac[i, 2] * x[i - 2]
            - fac[i, 3] * x[i - 1]
        ) * fac[i, KD]
    for i in range(n - 1, max(n - 1 - KD, -1), -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= fac[k, i - k + KD] * x[k]
        x[i] = s * fac[i, KD]
    for i in range(n - 1 - KD, -1, -1):
        x[i] = (
            x[i] - fac[i + 1, 3] * x[i + 1] - fac[i + 2, 2] * x[i + 2]
            - fac[i + 3, 1] * x[i + 3] - fac[i + 4, 0] * x[i + 4]
        ) * fac[i, KD]


@numba.njit(cache=True)
def band_solve2(fac: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    """Two solves L L^T x = b, L L^T y = c in one sweep, in place."""
    n = fac.shape[0]
    for i in range(min(n, KD)):
        s = x[i]
        u = y[i]
        for c in range(KD - i, KD):
            s -= fac[i, c] * x[i - KD + c]
            u -= fac[i, c] * y[i - KD + c]
        x[i] = s * fac[i, KD]
        y[i] = u * fac[i, KD]
    for i in range(KD, n):
        f0, f1, f2, f3, d = fac[i, 0], fac[i, 1], fac[i, 2], fac[i, 3], fac[i, KD]
        x[i] = (x[i] - f0 * x[i - 4] - f1 * x[i - 3] - f2 * x[i - 2] - f3 * x[i - 1]) * d
        y[i] = (y[i] - f0 * y[i - 4] - f1 * y[i - 3] - f2 * y[i - 2] - f3 * y[i - 1]) * d
    for i in range(n - 1, max(n - 1 - KD, -1), -1):
        s = x[i]
        u = y[i]
        for k in range(i + 1, n):
            s -= fac[k, i - k + KD] * x[k]
            u -= fac[k, i - k + KD] * y[k]
        x[i] = s * fac[i, KD]
        y[i] = u * fac[i, KD]
    for i in range(n - 1 - KD, -1, -1):
        g1, g2, g3, g4, d = fac[i + 1, 3], fac[i + 2, 2], fac[i + 3, 1], fac[i + 4, 0], fac[i, KD]
        x[i] = (x[i] - g1 * x[i + 1] - g2 * x[i + 2] - g3 * x[i + 3] - g4 * x[i + 4]) * d
        y[i] = (y[i] - g1 * y[i + 1] - g2 * y[i + 2] - g3 * y[i + 3] - g4 * y[i + 4]) * d


@numba.njit(cache=True)
def band_matvec(rows: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A x for A in row band form."""
    n = rows.shape[0]
    w = 2 * KD + 1
    for i in range(n):
        lo = KD - i if i < KD else 0
        hi = n - i + KD if i >= n - KD else w
        s = 0.0
        for c in range(lo, hi):
            s += rows[i, c] * x[i - KD + c]
        out[i] = s


@numba.njit(cache=True)
def band_matvec3(A: np.ndarray, x: np.ndarray, B: np.ndarray, y: np.ndarray, C: np.ndarray,
                 z: np.ndarray, out: np.ndarray) -> None:
    """out += A x + B y - C z for A, B, C in row band form (one fused pass)."""
    n = A.shape[0]
    w = 2 * KD + 1
    for i in range(min(KD, n)):  # first rows: the band is cut on the left
        s = 0.0
        for c in range(KD - i, min(w, n - i + KD)):
            j = i - KD + c
            s += A[i, c] * x[j] + B[i, c] * y[j] - C[i, c] * z[j]
        out[i] += s
    for i in range(KD, n - KD):  # interior rows: fixed trip count, no bounds
        s = 0.0
        for c in range(w):
            j = i - KD + c
            s += A[i, c] * x[j] + B[i, c] * y[j] - C[i, c] * z[j]
        out[i] += s
    for i in range(max(KD, n - KD), n):  # last rows: the band is cut on the right
        s = 0.0
        for c in range(0, n - i + KD):
            j = i - KD + c
            s += A[i, c] * x[j] + B[i, c] * y[j] - C[i, c] * z[j]
        out[i] += s
