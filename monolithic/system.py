"""The coupled linear system [upper ; lower] with the ballast elements between them.

Unknowns: the upper subsystem's DOFs q (vehicle/track, absolute from the
unloaded state, n_v of them) then the lower subsystem's DOFs u (soil, reduced
DOFs, dynamic part from rest, n_s). Coupling sleeper i (upper DOF c_i) and
rigid surface i (lower DOF r_i) are joined by the two-node ballast element
(k_b, d_b), so the global matrices are

    K = [[K_v,            -k_b E_c E_r^T],        C = the same with C_v, C_s, d_b,
         [-k_b E_r E_c^T,  K_s + k_b E_r E_r^T]]  M = blockdiag(M_v, M_s)

with E_c, E_r the selections of the coupling sleepers and the rigid DOFs.
K_v and C_v already carry k_b, d_b on every sleeper's diagonal (the upper
subsystem's own half of the element, railcosim.vehicle_server.model); the lower half is
added here. The force the element puts on the soil (down +) is
k_b (q_g - q_s) + d_b (q_g' - q_s'), and it enters both blocks with opposite
signs: action = reaction by construction.

Loads: F = [f_v ; f_s] constant (f_v the weights, f_s the upward force that
cancels the static ballast force on the soil, so the soil feels only the
dynamic part) and the Hertz contact -g(t) f_c on the upper block
(:class:`Contact`).

The lower block keeps the soil server's structure: lumped (diagonal) mass m,
C_s = beta K_s + diag(c) (stiffness-proportional damping plus the
Lysmer-Kuhlemeyer dashpots, railcosim.soil_server.system.ReducedMatrices).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from railcosim.protocol.errors import InvalidArgument

__all__ = ["Contact", "CoupledSystem", "LowerBlock", "UpperBlock"]


class Contact(Protocol):
    """The wheel/rail contact seen by the integrator (upper DOFs only).

    ``at(t)`` gives the contact vector (DOF indices, values) and the rail
    profile r at time t: compression delta = val . q[idx] + r. ``k_hz``: the
    Hertz constant; ``load``: None for Hertz contact, else the constant force
    of the moving-force model (N, pushing the wheel up and the rail down).
    """

    k_hz: float
    load: float | None

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float]: ...


@dataclass(frozen=True)
class UpperBlock:
    """Vehicle/track block: M, C, K (n_v x n_v, sparse), constant load f (n_v,), coupling DOFs."""

    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix
    f: np.ndarray
    coupling: np.ndarray

    @property
    def n(self) -> int:
        return int(self.K.shape[0])


@dataclass(frozen=True)
class LowerBlock:
    """Soil block: lumped mass m (n_s,), K_s (sparse), C_s = beta K_s + diag(c), rigid DOFs.

    ``f``: constant load (n_s,), upward +.
    """

    m: np.ndarray
    K: sp.csr_matrix
    beta: float
    c: np.ndarray
    rigid: np.ndarray
    f: np.ndarray

    @property
    def n(self) -> int:
        return int(self.K.shape[0])


@dataclass(frozen=True)
class CoupledSystem:
    """Upper block + lower block + the n_c ballast elements (k_b, d_b) + the contact."""

    upper: UpperBlock
    lower: LowerBlock
    k_b: float
    d_b: float
    contact: Contact | None = None
    t0: float = 0.0
    names: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        up, lo = self.upper, self.lower
        nc = up.coupling.shape[0]
        if lo.rigid.shape != (nc,):
            raise InvalidArgument(
                "lower.rigid",
                f"{lo.rigid.shape[0]} rigid DOFs for {nc} coupling sleepers: one each is needed",
            )
        for name, A, n in (("upper.M", up.M, up.n), ("upper.C", up.C, up.n),
                           ("lower.K", lo.K, lo.n)):
            if A.shape != (n, n):
                raise InvalidArgument(name, f"must be {n} x {n}, got {A.shape}")
        for name, v, n in (("upper.f", up.f, up.n), ("lower.m", lo.m, lo.n),
                           ("lower.c", lo.c, lo.n), ("lower.f", lo.f, lo.n)):
            if np.shape(v) != (n,):
                raise InvalidArgument(name, f"must have shape ({n},), got {np.shape(v)}")
        if not np.all(lo.m > 0.0):
            raise InvalidArgument("lower.m", "every lumped mass must be > 0 kg")
        if not (self.k_b >= 0.0 and self.d_b >= 0.0):
            raise InvalidArgument(
                "ballast", f"k_b, d_b must be >= 0, got {self.k_b!r}, {self.d_b!r}"
            )

    @property
    def n_coupling(self) -> int:
        return int(self.upper.coupling.shape[0])

    @property
    def n(self) -> int:
        return self.upper.n + self.lower.n

    # ---- the global matrices (tests, energy, diagnostics; the integrator works by blocks) ----

    def _coupled(self, Av: sp.spmatrix, As: sp.spmatrix, kb: float) -> sp.csr_matrix:
        nv, ns, nc = self.upper.n, self.lower.n, self.n_coupling
        Ec = sp.csr_matrix((np.ones(nc), (self.upper.coupling, np.arange(nc))), shape=(nv, nc))
        Er = sp.csr_matrix((np.ones(nc), (self.lower.rigid, np.arange(nc))), shape=(ns, nc))
        return sp.bmat(
            [[Av, -kb * (Ec @ Er.T)], [-kb * (Er @ Ec.T), As + kb * (Er @ Er.T)]], format="csr"
        )

    def global_K(self) -> sp.csr_matrix:  # noqa: N802 (the paper's symbol)
        return self._coupled(self.upper.K, self.lower.K, self.k_b)

    def global_C(self) -> sp.csr_matrix:  # noqa: N802 (the paper's symbol)
        lo = self.lower
        return self._coupled(self.upper.C, lo.beta * lo.K + sp.diags(lo.c), self.d_b)

    def global_M(self) -> sp.csr_matrix:  # noqa: N802 (the paper's symbol)
        return sp.block_diag([self.upper.M, sp.diags(self.lower.m)], format="csr")

    def global_f(self) -> np.ndarray:
        return np.concatenate([self.upper.f, self.lower.f])

    def ballast_force(
        self, q: np.ndarray, v: np.ndarray, u: np.ndarray, w: np.ndarray
    ) -> np.ndarray:
        """Ballast force on the soil (down +): k_b (q_g - q_s) + d_b (q_g' - q_s')."""
        c, r = self.upper.coupling, self.lower.rigid
        return self.k_b * (u[r] - q[c]) + self.d_b * (w[r] - v[c])
