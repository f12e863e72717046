"""The linear track: rail beam elements, railpads, sleepers, ballast (paper Eqs. 1b, 1c, 4).

Geometry (docs/ARCHITECTURE.md): sleeper k sits at x_k, coupling sleeper i at
x_i = (i - (n_c - 1)/2) * L_s; the rail runs from the first to the last
sleeper with ``elements_per_bay`` Euler-Bernoulli elements per bay, nodes
(w, theta) with w upward (m) and theta = dw/dx (rad).

Rail end conditions: both rail ends are **free** (no imposed w or theta);
each end node rests on the outermost sleeper's railpad, as a rail cut at the
last sleeper would.

DOF ordering (chosen so the matrices are banded with half-bandwidth
max(4, 2)): for each rail node j: w_j, theta_j, then the sleeper under it
if there is one; the wheel's vertical displacement z_v is the last DOF. The
wheel has mass only; it is coupled to the rail by the contact alone
(:mod:`railcosim.vehicle_server.contact`), which is not part of these linear matrices.

Equations (absolute displacements from the unloaded, unstressed state):

    M q'' + C q' + K q = f_g + B_k q_g(t) + B_d q_g'(t) - g(x_c) f_c

with f_g the weights (rail: consistent load of rho*A*g; sleepers m_s*g;
wheel m_v*g; all downward), q_g, q_g' the ground motion of the coupling
sleepers (zero under the start and end zones: paper Eq. 4), and the last
term the contact force (:mod:`railcosim.vehicle_server.contact`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .banded import bandwidth
from .parameters import VehicleParams

__all__ = ["DofMap", "TrackMatrices", "assemble", "beam_element"]


@dataclass(frozen=True)
class DofMap:
    """Where each physical quantity lives in the DOF vector q."""

    n_dof: int
    #: rail node j: DOF of w_j and of theta_j, node abscissa (m)
    rail_w: np.ndarray
    rail_theta: np.ndarray
    node_x: np.ndarray
    #: sleeper k: DOF and abscissa (m); the rail node under it is k * elements_per_bay
    sleeper: np.ndarray
    sleeper_x: np.ndarray
    #: the coupling-zone sleepers (n_c): index into ``sleeper`` and their DOFs
    coupling: np.ndarray
    coupling_dof: np.ndarray
    #: the wheel's vertical displacement
    wheel: int
    element_length: float

    @property
    def n_nodes(self) -> int:
        return len(self.rail_w)

    @property
    def n_elements(self) -> int:
        return len(self.rail_w) - 1

    @property
    def x_start(self) -> float:
        return float(self.node_x[0])

    @property
    def x_end(self) -> float:
        return float(self.node_x[-1])


@dataclass(frozen=True)
class TrackMatrices:
    """Linear mass, damping and stiffness matrices and load terms of the model.

    ``ground_k``/``ground_d`` (n_dof x n_c): the ballast load of the ground
    motion, f = ground_k @ q_g + ground_d @ q_g'. ``f_gravity``: weights (N).
    ``kd``: half-bandwidth of M, C, K.
    """

    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix
    f_gravity: np.ndarray
    ground_k: sp.csr_matrix
    ground_d: sp.csr_matrix
    dofs: DofMap
    kd: int


def beam_element(EI: float, rhoA: float, L: float) -> tuple[np.ndarray, np.ndarray]:
    """Euler-Bernoulli element stiffness and consistent mass, DOFs (w1, th1, w2, th2).

    K = EI/L^3 [12 6L -12 6L; 6L 4L^2 -6L 2L^2; ...],
    M = rho A L/420 [156 22L 54 -13L; 22L 4L^2 13L -3L^2; ...] (Przemieniecki).
    """
    k = EI / L**3 * np.array(
        [
            [12.0, 6 * L, -12.0, 6 * L],
            [6 * L, 4 * L * L, -6 * L, 2 * L * L],
            [-12.0, -6 * L, 12.0, -6 * L],
            [6 * L, 2 * L * L, -6 * L, 4 * L * L],
        ]
    )
    m = rhoA * L / 420.0 * np.array(
        [
            [156.0, 22 * L, 54.0, -13 * L],
            [22 * L, 4 * L * L, 13 * L, -3 * L * L],
            [54.0, 13 * L, 156.0, -22 * L],
            [-13 * L, -3 * L * L, -22 * L, 4 * L * L],
        ]
    )
    return k, m


def _dof_map(p: VehicleParams) -> DofMap:
    s = p.sleeper
    epb = p.rail.elements_per_bay
    n_nodes = epb * (s.count - 1) + 1
    x_lo, _ = p.rail_extent
    L_e = s.spacing / epb
    node_x = x_lo + L_e * np.arange(n_nodes)
    rail_w = np.empty(n_nodes, dtype=np.int64)
    rail_theta = np.empty(n_nodes, dtype=np.int64)
    sleeper = np.empty(s.count, dtype=np.int64)
    n = 0
    for j in range(n_nodes):
        rail_w[j], rail_theta[j] = n, n + 1
        n += 2
        if j % epb == 0:
            sleeper[j // epb] = n
            n += 1
    coupling = np.arange(s.n_start, s.n_start + s.n_coupling, dtype=np.int64)
    return DofMap(
        n_dof=n + 1,
        rail_w=rail_w,
        rail_theta=rail_theta,
        node_x=node_x,
        sleeper=sleeper,
        sleeper_x=s.positions(),
        coupling=coupling,
        coupling_dof=sleeper[coupling],
        wheel=n,
        element_length=L_e,
    )


def assemble(p: VehicleParams) -> TrackMatrices:
    """Assemble M, C, K, the weights and the ground-motion load of model ``p``."""
    dm = _dof_map(p)
    N = dm.n_dof
    L = dm.element_length
    k_e, m_e = beam_element(p.rail.EI, p.rail.mass_per_length, L)
    rows, cols, kv, mv, cv = [], [], [], [], []

    # rail elements (vectorised over elements)
    ne = dm.n_elements
    edofs = np.stack(
        [dm.rail_w[:-1], dm.rail_theta[:-1], dm.rail_w[1:], dm.rail_theta[1:]], axis=1
    )
    r = np.repeat(edofs, 4, axis=1).ravel()
    c = np.tile(edofs, (1, 4)).ravel()
    rows.append(r)
    cols.append(c)
    kv.append(np.tile(k_e.ravel(), ne))
    mv.append(np.tile(m_e.ravel(), ne))
    cv.append(np.zeros(16 * ne))

    # railpads: rail node w <-> sleeper; ballast: sleeper <-> ground; sleeper masses
    pad_w = dm.rail_w[:: p.rail.elements_per_bay]
    sl = dm.sleeper
    for a, b in ((pad_w, pad_w), (sl, sl), (pad_w, sl), (sl, pad_w)):
        sign = 1.0 if a is b else -1.0
        rows.append(a)
        cols.append(b)
        kv.append(np.full(len(a), sign * p.railpad.k))
        cv.append(np.full(len(a), sign * p.railpad.d))
        mv.append(np.zeros(len(a)))
    rows.append(sl)
    cols.append(sl)
    kv.append(np.full(len(sl), p.ballast.k))
    cv.append(np.full(len(sl), p.ballast.d))
    mv.append(np.full(len(sl), p.sleeper.mass))
    # the wheel: mass only (coupled through the contact)
    rows.append(np.array([dm.wheel]))
    cols.append(np.array([dm.wheel]))
    kv.append(np.zeros(1))
    cv.append(np.zeros(1))
    mv.append(np.array([p.wheelset.mass]))

    rr, cc = np.concatenate(rows), np.concatenate(cols)

    def build(vals: list[np.ndarray]) -> sp.csr_matrix:
        return sp.csr_matrix(sp.coo_matrix((np.concatenate(vals), (rr, cc)), shape=(N, N)))

    K, M, C = build(kv), build(mv), build(cv)

    g = p.gravity
    f = np.zeros(N)
    q_rail = -p.rail.mass_per_length * g  # N/m, downward
    fe = q_rail * L * np.array([0.5, L / 12.0, 0.5, -L / 12.0])
    np.add.at(f, edofs.ravel(), np.tile(fe, ne))
    f[sl] -= p.sleeper.mass * g
    f[dm.wheel] -= p.wheelset.mass * g

    n_c = len(dm.coupling)
    gk = sp.csr_matrix(
        (np.full(n_c, p.ballast.k), (dm.coupling_dof, np.arange(n_c))), shape=(N, n_c)
    )
    gd = sp.csr_matrix(
        (np.full(n_c, p.ballast.d), (dm.coupling_dof, np.arange(n_c))), shape=(N, n_c)
    )
    kd = max(bandwidth(K), bandwidth(M), bandwidth(C))  # 4 with this DOF ordering
    return TrackMatrices(M=M, C=C, K=K, f_gravity=f, ground_k=gk, ground_d=gd, dofs=dm, kd=kd)
