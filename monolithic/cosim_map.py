"""The linearised discrete co-simulation map: one macro step as a linear operator z -> T z.

For a linear problem a non-iterative coupling with zeroth-order hold is a
linear recursion z_{n+1} = T z_n over the macro steps; it is stable iff the
spectral radius rho(T) < 1, and an unstable mode grows like exp(sigma t),
sigma = ln(rho)/H (the rate the instability alarm, railcosim.master.stability,
measures). Here T is built from exactly what the co-simulation runs:

* the **lower** subsystem is the soil server's own integrator object
  (railcosim.soil_server.explicit.ExplicitIntegrator or railcosim.soil_server.hht.HHTIntegrator,
  built by railcosim.soil_server.solver.INTEGRATORS from the same parameters, with the
  X-X ballast copy k_b, d_b on the rigid DOFs when the coupling is X-X),
  driven through its public ``advance`` / ``ground_motion`` with a held
  (ZOH) force — the very code a co-simulated step runs, so its microstep,
  rigid-surface mass, dashpots and output velocity definition are all in T;
* the **upper** subsystem is the vehicle model of railcosim.vehicle_server.model
  linearised around its static state: the Hertz contact replaced by its
  tangent spring k_t = 1.5 k_Hz delta_s^(1/2) with the wheel frozen at
  ``x_contact``, integrated like the vehicle server (trapezoidal rule,
  h = H / 2^level, acceleration re-evaluated from the equation of motion at
  each macro-step start), as a dense macro-step map [q; v]' = P [q; v] + B u.

State z = [q, v (upper, dynamic part), s (the upper output the lower side
receives next: ballast_force (n_c) in X-T, sleeper_motion (n_c, 2) in X-X),
soil integrator state, y (ground_motion (n_c, 2), the lower output)]. The
data flow is the master's (master/schemes, master/couplings):

* Jacobi: the upper side steps with y_n, the lower with s_n (both from t_n);
* Gauss-Seidel (upper first): the upper side steps with y_n, then the lower
  with s_{n+1} (order 0: the newest value held); lower first: the lower side
  steps with s_n, then the upper with y_{n+1}.

Only zeroth-order hold (the paper's order 0) is a map of this state: a higher
order extrapolates from older outputs, which the state does not hold.

:func:`growth_spectrum` finds the dominant eigenvalues of any such map applied
matrix-free: dense for a small state, else ARPACK on T^m, m macro steps per
operator application (module doc of the function).

The upper output at t_{n+1} uses the input it held over the step, exactly as
railcosim.vehicle_server.solver does: f = k_b (u_q - dq_s) + d_b (u_v - dq_s').
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from railcosim.protocol.errors import InvalidArgument
from railcosim.soil_server.kernels import stencil_apply
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.solver import INTEGRATORS
from railcosim.soil_server.system import SoilSystem
from railcosim.vehicle_server.model import VehicleModel
from scipy.sparse.linalg import LinearOperator, eigs

__all__ = ["CosimMap", "GrowthSpectrum", "LinearVehicle", "SoilOperator", "SpectralResult",
           "growth_spectrum"]

SCHEMES = ("jacobi", "gauss-seidel")
COUPLINGS = ("x-t", "x-x")
#: Which side a Gauss-Seidel macro step runs first (the master's CosimConfig.first).
FIRSTS = ("upper", "lower")


class LinearVehicle:
    """The upper subsystem linearised at its static state, frozen contact, as a macro-step map.

    [q; v]_{n+1} = P [q; v]_n + B u_n with u = [q_g; q_g'] (2 n_c) held over the
    step; q relative to the static state.
    """

    def __init__(self, model: VehicleModel, H: float, level: int, x_contact: float = 0.0):
        self.model = model
        st = model.static_state()
        # freeze the contact at x_contact (time shift of the moving contact point)
        t_c = (x_contact - model.x0) / model.params.wheelset.speed
        idx, val = model.contact_vector(t_c)
        p = model.params
        if p.contact.model == "hertz":
            self.k_t = 1.5 * p.contact.k_hz * math.sqrt(max(st.compression, 0.0))
        else:
            self.k_t = 0.0
        n = model.n_dof
        g = np.zeros(n)
        np.add.at(g, idx, val)
        K = model.K.toarray() + self.k_t * np.outer(g, g)
        M = model.M.toarray()
        C = model.C.toarray()
        G = np.hstack([model.ground_k.toarray(), model.ground_d.toarray()])  # n x 2nc
        self.n = n
        self.nc = G.shape[1] // 2
        self.coupling = model.dofs.coupling_dof
        self.H = H
        self.level = level
        m = 2**level
        h = H / m
        A = K + 2.0 / h * C + 4.0 / (h * h) * M
        Ainv = sla.inv(A)
        Minv = sla.inv(M)
        w = 2 * n + 2 * self.nc
        # columns: [q0 | v0 | u]
        Q = np.zeros((n, w))
        V = np.zeros((n, w))
        Q[:, :n] = np.eye(n)
        V[:, n : 2 * n] = np.eye(n)
        Gu = np.zeros((n, w))
        Gu[:, 2 * n :] = G
        Acc = Minv @ (Gu - C @ V - K @ Q)  # re-evaluated at the macro-step start
        for _ in range(m):
            D = Ainv @ (Gu - K @ Q + M @ (4.0 / h * V + Acc) + C @ V)
            Acc = 4.0 / (h * h) * D - 4.0 / h * V - Acc
            V = 2.0 / h * D - V
            Q = Q + D
        self.P = np.vstack([Q[:, : 2 * n], V[:, : 2 * n]])
        self.B = np.vstack([Q[:, 2 * n :], V[:, 2 * n :]])

    def step(self, qv: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.P @ qv + self.B @ u


class _HeldForce:
    """ZOH upward force on the rigid DOFs (X-T: minus the ballast force, down +)."""

    def __init__(self, up: np.ndarray):
        self.up = up

    def rigid_force(self, tau: float, out: np.ndarray) -> None:
        out[:] = self.up


class SoilOperator:
    """The soil server's integrator as a linear map of (state, held force) (see module doc).

    ``restart``: "as-is" (the server's behaviour) or "equilibrium" — HHT only: before
    each macro step the acceleration is re-evaluated from the equation of motion
    with the new held force, M a = f - C v - K u (what the vehicle server does), a
    model variant showing what the stored acceleration's lag does (docs/stability.md).
    """

    def __init__(self, params: SoilParameters, coupling: str, restart: str = "as-is"):
        self.params = params
        self.system = SoilSystem(params)
        n = self.system.rigid.n
        if coupling == "x-x":
            k_x, d_x = np.full(n, params.ballast.k), np.full(n, params.ballast.d)
        else:
            k_x, d_x = np.zeros(n), np.zeros(n)
        self.integ = INTEGRATORS[params.integrator.kind](self.system, params.integrator, k_x, d_x)
        self.kind = params.integrator.kind
        if restart not in ("as-is", "equilibrium") or (restart != "as-is" and self.kind != "hht"):
            raise InvalidArgument("restart", f"'as-is', or 'equilibrium' for hht; got {restart!r}")
        self.restart = restart
        self.nc = n
        self._fields = self._arrays()
        self.size = sum(a.size for a in self._fields)

    def _arrays(self) -> list[np.ndarray]:
        i = self.integ
        if self.kind == "explicit":
            return [i.w, i.v, i.q, i.vq]
        return [i.u, i.v, i.a]

    def set(self, x: np.ndarray) -> None:
        k = 0
        for a in self._fields:
            a.reshape(-1)[:] = x[k : k + a.size]
            k += a.size
        i = self.integ
        if self.kind == "explicit":
            stencil_apply(i.w, i.Kw, self.system.tables.stencil, self.system.tables.sparse_interior)

    def get(self) -> np.ndarray:
        return np.concatenate([a.reshape(-1) for a in self._fields])

    def step(self, x: np.ndarray, f_up: np.ndarray, H: float) -> tuple[np.ndarray, np.ndarray]:
        """(state, ground_motion (n_c, 2)) after one macro step H under the held force f_up."""
        self.set(x)
        forcing = _HeldForce(f_up)
        if self.restart == "equilibrium":
            i = self.integ
            f = np.zeros_like(i.u)
            f[i.red.rigid_dofs] = f_up
            i.a[:] = (f - i.K @ (i.u + i.beta_d * i.v) - i.dx * i.v - i.kx * i.u) / i.m
        self.integ.advance(0.0, H, forcing)
        y = self.integ.ground_motion(H, forcing)
        return self.get(), y


@dataclass(frozen=True)
class SpectralResult:
    """Dominant eigenvalues of T: |lambda|, growth rates ln|lambda|/H (1/s), frequencies (Hz)."""

    eigenvalues: np.ndarray
    H: float

    @property
    def rho(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def rates(self) -> np.ndarray:
        return np.log(np.abs(self.eigenvalues)) / self.H

    @property
    def rate(self) -> float:
        return math.log(self.rho) / self.H

    @property
    def frequencies(self) -> np.ndarray:
        return np.abs(np.angle(self.eigenvalues)) / (2.0 * math.pi * self.H)


class CosimMap:
    """T for one coupling type, scheme and macro step (see module doc).

    ``vehicle_model``: the vehicle configure map; ``soil``: soil parameters (the
    integrator kind and microstep included); ``level``: the vehicle's microstep
    level, h = H / 2^level; ``x_contact``: where the wheel is frozen (m);
    ``first``: the side a Gauss-Seidel step runs first ("upper", "lower").
    """

    def __init__(
        self,
        vehicle_model: Mapping[str, Any],
        soil: SoilParameters,
        coupling: str,
        scheme: str,
        H: float,
        *,
        level: int = 5,
        x_contact: float = 0.0,
        restart: str = "as-is",
        first: str = "upper",
    ):
        if coupling not in COUPLINGS:
            raise InvalidArgument("coupling", f"must be one of {list(COUPLINGS)}, got {coupling!r}")
        if scheme not in SCHEMES:
            raise InvalidArgument("scheme", f"must be one of {list(SCHEMES)}, got {scheme!r}")
        if first not in FIRSTS:
            raise InvalidArgument("first", f"must be one of {list(FIRSTS)}, got {first!r}")
        if not (math.isfinite(H) and H > 0.0):
            raise InvalidArgument("macro_step", f"must be > 0 s, got {H!r}")
        self.coupling, self.scheme, self.H, self.first = coupling, scheme, float(H), first
        vm = VehicleModel.from_mapping(vehicle_model)
        self.vehicle = LinearVehicle(vm, self.H, level, x_contact)
        self.soil = SoilOperator(soil, coupling, restart)
        if self.soil.nc != self.vehicle.nc:
            raise InvalidArgument(
                "soil.track", f"{self.soil.nc} rigid surfaces for {self.vehicle.nc} sleepers"
            )
        p = vm.params
        self.k_b, self.d_b = float(p.ballast.k), float(p.ballast.d)
        nv, nc = self.vehicle.n, self.vehicle.nc
        self.ns = nc if coupling == "x-t" else 2 * nc
        self.sizes = (2 * nv, self.ns, self.soil.size, 2 * nc)
        self.n = sum(self.sizes)
        self.applications = 0

    # ---- pieces -------------------------------------------------------------------

    def split(self, z: np.ndarray) -> list[np.ndarray]:
        out, k = [], 0
        for s in self.sizes:
            out.append(z[k : k + s])
            k += s
        return out

    def _upper(self, qv: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Upper step with the held ground motion y (n_c, 2): (new [q; v], its output s)."""
        qv1 = self.vehicle.step(qv, np.concatenate([y[:, 0], y[:, 1]]))
        nv, c = self.vehicle.n, self.vehicle.coupling
        qs, vs = qv1[:nv][c], qv1[nv:][c]
        if self.coupling == "x-t":
            s = self.k_b * (y[:, 0] - qs) + self.d_b * (y[:, 1] - vs)
        else:
            s = np.concatenate([qs, vs])
        return qv1, s

    def _lower(self, x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nc = self.vehicle.nc
        # X-T: minus the ballast force (down +); X-X: the imposed end of the soil's element
        f_up = -s if self.coupling == "x-t" else self.k_b * s[:nc] + self.d_b * s[nc:]
        return self.soil.step(x, f_up, self.H)

    def apply(self, z: np.ndarray) -> np.ndarray:
        """T z: one macro step of the scheme."""
        z = np.asarray(z, dtype=float)
        qv, s, x, yflat = self.split(z)
        y = yflat.reshape(-1, 2)
        if self.scheme == "jacobi":
            qv1, s1 = self._upper(qv, y)
            x1, y1 = self._lower(x, s)
        elif self.first == "upper":
            qv1, s1 = self._upper(qv, y)
            x1, y1 = self._lower(x, s1)
        else:
            x1, y1 = self._lower(x, s)
            qv1, s1 = self._upper(qv, y1)
        self.applications += 1
        return np.concatenate([qv1, s1, x1, y1.reshape(-1)])

    # ---- spectra ---------------------------------------------------------------------

    def random_state(self, seed: int = 0) -> np.ndarray:
        rng = np.random.default_rng(seed)
        z = rng.standard_normal(self.n)
        # the soil's constrained/slaved entries are overwritten by the first step anyway
        return z / np.linalg.norm(z)

    def power(self, steps: int, seed: int = 0, tail: float = 0.5) -> tuple[float, np.ndarray]:
        """Power iteration: (growth rate over the last ``tail`` of the run (1/s), log-norms)."""
        z = self.random_state(seed)
        logs = np.zeros(steps + 1)
        acc = 0.0
        for k in range(1, steps + 1):
            z = self.apply(z)
            nz = float(np.sqrt(np.einsum("i,i->", z, z)))
            if not (nz > 0.0 and math.isfinite(nz)):
                raise FloatingPointError(f"power iteration: norm {nz} at step {k}")
            acc += math.log(nz)
            logs[k] = acc
            z /= nz
        k0 = int(steps * (1.0 - tail))
        t = self.H * np.arange(k0, steps + 1)
        rate = float(np.polyfit(t, logs[k0:], 1)[0])
        return rate, logs

    def spectrum(self, k: int = 6, tol: float = 1e-8, maxiter: int | None = None,
                 v0: np.ndarray | None = None, ncv: int | None = None) -> SpectralResult:
        """The k eigenvalues of largest modulus by ARPACK (implicitly restarted Arnoldi)."""
        op = LinearOperator((self.n, self.n), matvec=self.apply, dtype=float)
        vals = eigs(op, k=k, which="LM", tol=tol, maxiter=maxiter,
                    v0=self.random_state() if v0 is None else v0, ncv=ncv,
                    return_eigenvectors=False)
        order = np.argsort(-np.abs(vals))
        return SpectralResult(vals[order], self.H)

    def growth(self, **kw: Any) -> GrowthSpectrum:
        """:func:`growth_spectrum` of this map (keywords as there)."""
        return growth_spectrum(self.apply, self.n, self.H, v0=self.random_state(), **kw)


@dataclass(frozen=True)
class GrowthSpectrum:
    """What :func:`growth_spectrum` found: the dominant eigenvalues of T (``spectrum``),
    whether they converged, the method ("dense" or "arpack"), ``m`` macro steps per
    operator application and the macro steps applied in all (``steps``)."""

    spectrum: SpectralResult
    converged: bool
    method: str
    m: int
    steps: int


#: Below this many state entries T is formed column by column and solved densely.
DENSE_LIMIT = 400


def growth_spectrum(
    apply: Callable[[np.ndarray], np.ndarray],
    n: int,
    H: float,
    *,
    span: float = 1e-2,
    k: int = 8,
    ncv: int = 40,
    tol: float = 1e-4,
    max_steps: int = 200_000,
    v0: np.ndarray | None = None,
) -> GrowthSpectrum:
    """The ``k`` eigenvalues of largest modulus of the linear map ``apply`` (n -> n), one
    macro step ``H`` (s).

    A state of at most :data:`DENSE_LIMIT` entries: T is formed by applying it to the
    unit vectors and its eigenvalues are LAPACK's (round-off accurate). Larger: ARPACK
    (implicitly restarted Arnoldi) on S = T^m, m = max(1, round(span / H)) macro steps
    per application: a co-simulation's spectrum crowds |lambda| ~ 1 (its slow physical
    modes, lambda = exp((sigma + i omega) H) with |sigma| H << 1), and S spreads it to
    exp(sigma span), which ARPACK separates in far fewer macro steps. ``tol`` is
    ARPACK's relative residual on S's eigenvalues mu: sigma = ln|mu| / span is resolved
    to about tol / span (0.01 1/s for the defaults). Each converged eigenvector v of S
    gives T's eigenvalue as its Rayleigh quotient v* T v / v* v (the argument of mu
    fixes the frequency only modulo 1 / span); its modulus is |mu|^(1/m). At most
    ``max_steps`` macro steps are applied: past them the eigenvalues converged so far
    are returned, ``converged`` False.
    """
    from scipy.sparse.linalg import ArpackNoConvergence

    if not (math.isfinite(H) and H > 0.0):
        raise InvalidArgument("macro_step", f"must be > 0 s, got {H!r}")
    if n <= DENSE_LIMIT:
        T = np.column_stack([apply(e) for e in np.eye(n)])
        vals = np.linalg.eigvals(T)
        order = np.argsort(-np.abs(vals))[:k]
        return GrowthSpectrum(SpectralResult(vals[order], H), True, "dense", 1, n)
    m = max(1, round(span / H))
    steps = 0

    def power(z: np.ndarray) -> np.ndarray:
        nonlocal steps
        for _ in range(m):
            z = apply(z)
        steps += m
        return z

    op = LinearOperator((n, n), matvec=power, dtype=float)
    if v0 is None:  # ARPACK's own start is random: the same answer every time instead
        v0 = np.random.default_rng(0).standard_normal(n)
    converged = True
    try:
        mu, vecs = eigs(op, k=k, which="LM", tol=tol, ncv=min(ncv, n - 1),
                        maxiter=max(1, max_steps // (m * ncv)), v0=v0)
    except ArpackNoConvergence as exc:
        mu, vecs, converged = exc.eigenvalues, exc.eigenvectors, False
    lam = np.empty(len(mu), dtype=complex)
    for j in range(len(mu)):
        v = vecs[:, j]
        tv = apply(v.real) + 1j * apply(v.imag)
        rq = np.vdot(v, tv) / np.vdot(v, v)
        lam[j] = abs(mu[j]) ** (1.0 / m) * np.exp(1j * np.angle(rq))
    steps += 2 * len(mu)
    order = np.argsort(-np.abs(lam))
    return GrowthSpectrum(SpectralResult(lam[order], H), converged, "arpack", m, steps)
