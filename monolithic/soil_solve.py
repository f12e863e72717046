"""Solves with the lower (soil) block of the trapezoidal effective matrix.

    A_s = (1 + 2 beta/h) K_s + diag(4/h^2 m + 2/h c) + c_b E_r E_r^T,   c_b = k_b + 2 d_b/h

At the microsteps the reference uses (h of order 1e-5 s) A_s is the scaled
lumped mass plus a small correction: with D = diag(A_s), the Jacobi iteration
matrix D^-1 (A_s - D) has a norm eps of about (beta h/2 + h^2/4) lambda_max(M^-1 K)
(5e-4 on the soft soil at h = 2.5e-5 s), so conjugate gradients preconditioned
by D (``pcg``) converge by a factor ~eps per iteration: two or three
sparse products per microstep, no factorisation, and no fill-in on 3D meshes.
For stiff soils or long microsteps (eps >= 0.5) ``auto`` takes a sparse direct
factorisation instead (railcosim.soil_server.linear_solver: SuperLU below 50k DOF,
else PARDISO where installed), computed once per microstep size.

The response of the soil block to a unit force on each rigid DOF,
Z = A_s^-1 E_r, is needed once per microstep size (the Schur complement on the
upper block, :mod:`railcosim.monolithic.integrator`). It is local: within one microstep
a force reaches a few mesh hops only (|Z| falls by ~eps per hop), so Z is
stored sparse, dropping entries below 1e-16 of each column's largest.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from railcosim.protocol.errors import InvalidArgument, SolverFailure
from railcosim.soil_server.linear_solver import factorize

from .system import LowerBlock

__all__ = ["SOIL_SOLVERS", "SoilBlockSolver"]

log = logging.getLogger(__name__)

SOIL_SOLVERS = ("auto", "pcg", "direct")

#: Entries of Z below this fraction of their column's largest are dropped.
Z_DROP = 1e-16


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # einsum, not BLAS: BLAS threads on a busy shared host cost milliseconds per call
    return float(np.einsum("i,i->", a, b))


def _norm(a: np.ndarray) -> float:
    return float(np.sqrt(np.einsum("i,i->", a, a)))


class SoilBlockSolver:
    """A_s for one microstep h: ``solve(r)`` returns (A_s^-1 r, iterations)."""

    def __init__(
        self,
        lower: LowerBlock,
        h: float,
        c_b: float,
        kind: str = "auto",
        rtol: float = 1e-9,
        max_iterations: int = 200,
    ):
        if kind not in SOIL_SOLVERS:
            raise InvalidArgument(
                "soil_solver", f"must be one of {list(SOIL_SOLVERS)}, got {kind!r}"
            )
        self.h = h
        self.rtol = rtol
        self.max_iterations = max_iterations
        diag = 4.0 / (h * h) * lower.m + 2.0 / h * lower.c
        diag[lower.rigid] += c_b
        A = ((1.0 + 2.0 * lower.beta / h) * lower.K + sp.diags(diag)).tocsr()
        A.sum_duplicates()
        A.sort_indices()
        self.A = A
        self.d = A.diagonal().copy()
        if not np.all(self.d > 0.0):
            raise SolverFailure("soil effective matrix has a non-positive diagonal")
        self.dinv = 1.0 / self.d
        # Jacobi contraction bound: max_i sum_{j != i} |A_ij| / A_ii.
        absrow = abs(A) @ np.ones(A.shape[0])
        self.jacobi_bound = float(np.max((absrow - np.abs(self.d)) * self.dinv))
        if kind == "auto":
            kind = "pcg" if self.jacobi_bound < 0.5 else "direct"
        self.kind = kind
        # SuperLU below 50k DOF: PARDISO's per-solve thread start-up costs milliseconds
        # on a busy shared host, more than a small factor's solve
        lib = "superlu" if A.shape[0] < 50_000 else "auto"
        self._factor = factorize(A, lib) if kind == "direct" else None
        self.iterations = 0  # total, for statistics
        log.debug(
            "soil block h = %.3g s: %s (Jacobi bound %.3g)", h, kind, self.jacobi_bound
        )

    def matvec(self, x: np.ndarray) -> np.ndarray:
        # scipy's serial product: on a shared 2-core host numba's parallel one and BLAS
        # threads cost more in waits than they gain (measured 6 ms vs 0.8 ms at 14k DOF)
        return self.A @ x

    def solve(self, r: np.ndarray, scale: float | None = None) -> tuple[np.ndarray, int]:
        """x with A_s x = r; PCG stops at ||r - A x|| <= rtol * max(scale, ||r||)."""
        if self._factor is not None:
            return self._factor.solve(r), 1
        bound = self.rtol * max(_norm(r), scale or 0.0)
        x = np.zeros_like(r)
        res = r.copy()
        if bound == 0.0:
            return x, 0
        z = res * self.dinv
        p = z.copy()
        rz = _dot(res, z)
        for it in range(1, self.max_iterations + 1):
            Ap = self.matvec(p)
            alpha = rz / _dot(p, Ap)
            x += alpha * p
            res -= alpha * Ap
            if _norm(res) <= bound:
                self.iterations += it
                return x, it
            np.multiply(res, self.dinv, out=z)
            rz_new = _dot(res, z)
            p *= rz_new / rz
            p += z
            rz = rz_new
        raise SolverFailure(
            f"soil block: conjugate gradients did not reach {self.rtol:g} in "
            f"{self.max_iterations} iterations (Jacobi bound {self.jacobi_bound:.3g}); "
            "use soil_solver = 'direct'"
        )

    def rigid_response(self, rigid: np.ndarray) -> sp.csc_matrix:
        """Z = A_s^-1 E_r as a sparse (n_s, n_c) matrix (entries < Z_DROP x column max dropped)."""
        n = self.A.shape[0]
        cols, rows, vals = [], [], []
        rtol, self.rtol = self.rtol, 1e-14  # Z is reused every microstep: solve it tight
        try:
            zs = []
            for r in rigid:
                e = np.zeros(n)
                e[r] = 1.0
                zs.append(self.solve(e)[0])
        finally:
            self.rtol = rtol
        for i, z in enumerate(zs):
            keep = np.nonzero(np.abs(z) > Z_DROP * float(np.max(np.abs(z))))[0]
            rows.append(keep)
            cols.append(np.full(keep.size, i))
            vals.append(z[keep])
        return sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n, len(rigid)),
        )
