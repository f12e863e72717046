"""Sparse direct factorisation of the (symmetric positive definite) HHT effective matrix.

``pardiso`` (Intel MKL PARDISO through the ``pypardiso`` package, multithreaded)
is used where it is installed; ``superlu`` (scipy's SuperLU with a symmetric
ordering) is the portable fallback. ``auto`` picks the first available.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from railcosim.protocol.errors import InvalidArgument, SolverFailure

__all__ = ["Factor", "factorize", "pardiso_available"]

log = logging.getLogger(__name__)


def pardiso_available() -> bool:
    try:
        import pypardiso  # noqa: F401
    except Exception:  # any import failure (missing MKL runtime included) means "not available"
        return False
    return True


class Factor:
    """A factorised matrix: ``solve(b)`` returns A^-1 b; ``name`` says which library."""

    def __init__(self, A: sp.csr_matrix, kind: str):
        self.name = kind
        self._A = A
        self._impl: Any
        if kind == "pardiso":
            import pypardiso

            self._impl = pypardiso.PyPardisoSolver()
            self._impl.factorize(A)
        else:
            self._impl = spla.splu(
                A.tocsc(),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )

    def solve(self, b: np.ndarray) -> np.ndarray:
        if self.name == "pardiso":
            impl = self._impl
            if hasattr(impl, "_call_pardiso") and hasattr(impl, "set_phase"):
                # Phase 33 (solve with the stored factor) directly: pypardiso's public solve
                # first compares A with the factorised copy entry by entry, every call
                # (measured 0.23 s vs 0.13 s per solve at 66k DOF).
                impl.set_phase(33)
                return impl._call_pardiso(self._A, np.asfortranarray(b))
            return impl.solve(self._A, b)
        return self._impl.solve(b)

    @property
    def factor_nnz(self) -> int | None:
        if self.name == "superlu":
            return int(self._impl.L.nnz + self._impl.U.nnz)
        return None


def factorize(A: sp.csr_matrix, kind: str = "auto") -> Factor:
    """Factorise A with ``kind`` in {"auto", "pardiso", "superlu"}."""
    if kind == "auto":
        kind = "pardiso" if pardiso_available() else "superlu"
    elif kind == "pardiso" and not pardiso_available():
        raise InvalidArgument(
            "model.integrator.linear_solver",
            "pardiso requested but pypardiso is not installed (pip install pypardiso)",
        )
    try:
        return Factor(A.tocsr(), kind)
    except Exception as exc:  # pypardiso raises its own error type; SuperLU RuntimeError
        raise SolverFailure(
            f"factorisation of the HHT effective matrix failed ({kind}): {exc}"
        ) from exc
