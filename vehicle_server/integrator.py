"""Newmark trapezoidal integration with Hertz contact and an adaptive microstep.

Scheme (beta = 1/4, gamma = 1/2: the trapezoidal rule, second order, no
numerical damping; paper §4), microstep h from t_i to t_{i+1}:

    q_{i+1} = q_i + h v_i + h^2/4 (a_i + a_{i+1}),  v_{i+1} = v_i + h/2 (a_i + a_{i+1})

solved in increments dq = q_{i+1} - q_i (so rounding stays at the level of
dq even for tiny h):

    K_eff dq + g f(g.(q_i + dq) + r) = F(t_{i+1}) - K q_i + M (4/h v_i + a_i) + C v_i,
    K_eff = K + 2/h C + 4/h^2 M.

The only nonlinearity is the scalar Hertz force on the contact vector g, so
the step is condensed exactly (a bordered system of size one): with
dq_b = K_eff^-1 rhs and y = K_eff^-1 g (one factorisation, two solves),
dq = dq_b - y f and the compression solves the scalar equation
delta + (g.y) k_Hz delta^1.5 = g.(q_i + dq_b) + r by Newton
(:func:`~railcosim.vehicle_server.contact.compression_root`): no refactorisation per
Newton iteration, and no Newton at all while out of contact.

Adaptive microstep: h = H / 2^m, m in [min_halvings, max_halvings], so the
banded Cholesky factor of K_eff is computed once per level (and per H) and
cached. The local displacement error of a step is estimated as
e = h^2/12 |a_{i+1} - a_i| (Zienkiewicz & Xie 1991: (beta - 1/6) h^2 da);
with err = max_j w_j e_j / tolerance (w = 1, rotations scaled by the rail
element length) a step with err > 1 is rejected and redone on a finer level
(e ~ h^3: ceil(log2(2 err)/3) levels finer); after an accepted step with
err < 1/16 the next one is taken on the coarser level when the time is on
that level's grid. Microsteps are counted in integer units of
H / 2^max_halvings, so the last one ends exactly on t + H.

At the start of each macro step the acceleration is re-evaluated from the
equation of motion with the new inputs, M a = F(t) - C v - K q - g f, so a
jump of a zeroth-order-hold input between macro steps acts from the start of
the step (not half-weighted by the trapezoidal rule).

Everything per microstep runs in one compiled call per macro step
(:func:`macro_step`) on preallocated arrays: the hot loop allocates nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from .banded import band_cholesky, band_matvec, band_matvec3, band_solve, band_solve2
from .contact import compression_root, hermite, hertz_force, locate
from .profile import profile_value

__all__ = [
    "STATUS_MESSAGES",
    "KernelData",
    "Newmark",
    "Status",
    "equilibrium_acceleration",
    "macro_step",
]


class Status:
    """Return codes of :func:`macro_step`."""

    OK = 0
    NEWTON = 1  # contact Newton did not converge
    TOLERANCE = 2  # error above tolerance at the finest level
    OFF_RAIL = 3  # the contact point left the rail
    NOT_SPD = 4  # effective matrix not positive definite (non-physical parameters)
    NON_FINITE = 5
    BUDGET = 6  # max_microsteps tried, accepted and rejected, before reaching t + H
    PAUSED = -1  # not a result: the kernel hands back between two microsteps


STATUS_MESSAGES = {
    Status.NEWTON: "Newton iterations on the Hertz contact did not converge",
    Status.TOLERANCE: "local error above the tolerance at the finest microstep",
    Status.OFF_RAIL: "the wheel left the rail",
    Status.NOT_SPD: "effective matrix is not positive definite",
    Status.NON_FINITE: "state became non-finite",
    Status.BUDGET: "the step needs more microsteps than integrator.max_microsteps",
}

# indices into the float parameter vector fpar
F_X0, F_SPEED, F_T0, F_XSTART, F_XEND, F_LE, F_KHZ, F_LOAD, F_KB, F_DB, F_TOL, F_NTOL = range(12)
# indices into the integer parameter vector ipar
I_NEL, I_MODE, I_MAXH, I_MINH, I_ADAPT, I_NMAX, I_WHEEL, I_BUDGET = range(8)
# indices into the loop vector that carries a macro step across paused calls
R_P, R_TRIALS, R_STARTED = range(3)
#: A macro step pauses after about this many DOF x tried microsteps (~0.1 s), so that a
#: stop request is seen between them: 4,000 microsteps of the paper's 500-DOF track (a
#: whole step but the longest), two of a million-DOF one.
PAUSE_WORK = 1 << 21
# indices into the statistics vector
(S_MICRO, S_ITER, S_REJ, S_LOST, S_HMIN, S_HMAX, S_FORCE, S_DELTA, S_XC, S_TFAIL,
 S_ERRMAX) = range(11)
N_STATS = 11

MODE_HERTZ = 0
MODE_MOVING_FORCE = 1


@dataclass
class KernelData:
    """Everything :func:`macro_step` reads besides the state (built once at configure)."""

    Mb: np.ndarray  # (N, 2 KD + 1) row band form of M (see railcosim.vehicle_server.banded)
    Cb: np.ndarray
    Kb: np.ndarray
    Mfac: np.ndarray  # (N, KD + 1) Cholesky factor of M
    f_gravity: np.ndarray  # (N,)
    rail_dofs: np.ndarray  # (n_nodes, 2) int64: w, theta DOF of each rail node
    coupling_dofs: np.ndarray  # (n_c,) int64
    err_weight: np.ndarray  # (N,)
    prof_x: np.ndarray
    prof_c: np.ndarray
    fpar: np.ndarray
    ipar: np.ndarray
    lfac: np.ndarray  # (levels, N, KD + 1) cache of K_eff factors
    lfac_h: np.ndarray  # (levels,) h each cached factor is for (0 = none)
    work: np.ndarray  # (8, N) scratch


@numba.njit(cache=True)
def _horner(c: np.ndarray, s: float) -> float:
    acc = 0.0
    for m in range(c.shape[0] - 1, -1, -1):
        acc = acc * s + c[m]
    return acc


@numba.njit(cache=True)
def _load(s, gcoef, fpar, f_gravity, coupling_dofs, out):
    """out = F(t + s): weights plus the ballast load of the ground motion (Eq. 4)."""
    out[:] = f_gravity
    kb = fpar[F_KB]
    db = fpar[F_DB]
    for i in range(coupling_dofs.shape[0]):
        qg = _horner(gcoef[:, i, 0], s)
        vg = _horner(gcoef[:, i, 1], s)
        out[coupling_dofs[i]] += kb * qg + db * vg


@numba.njit(cache=True)
def _contact_geometry(t, fpar, ipar, rail_dofs, prof_x, prof_c, nvec, dofs):
    """Shape functions and DOFs at the contact point at time t; returns (x_c, r, on_rail)."""
    x = fpar[F_X0] + fpar[F_SPEED] * (t - fpar[F_T0])
    on_rail = fpar[F_XSTART] - 1e-9 <= x <= fpar[F_XEND] + 1e-9
    e, xi = locate(x, fpar[F_XSTART], fpar[F_LE], ipar[I_NEL])
    hermite(xi, fpar[F_LE], nvec)
    dofs[0] = rail_dofs[e, 0]
    dofs[1] = rail_dofs[e, 1]
    dofs[2] = rail_dofs[e + 1, 0]
    dofs[3] = rail_dofs[e + 1, 1]
    dofs[4] = ipar[I_WHEEL]
    return x, profile_value(x, prof_x, prof_c), on_rail


@numba.njit(cache=True)
def _gdot(nvec, dofs, x):
    """g . x with g = [N on the element DOFs, -1 on the wheel]."""
    return (
        nvec[0] * x[dofs[0]]
        + nvec[1] * x[dofs[1]]
        + nvec[2] * x[dofs[2]]
        + nvec[3] * x[dofs[3]]
        - x[dofs[4]]
    )


@numba.njit(cache=True)
def equilibrium_acceleration(t, t_step, q, v, a, Mb, Cb, Kb, Mfac, f_gravity, rail_dofs,
                             coupling_dofs, gcoef, prof_x, prof_c, fpar, ipar, work):
    """a = M^-1 (F(t) - C v - K q - g f(q)); returns the contact force f."""
    nvec = np.empty(4)
    dofs = np.empty(5, dtype=np.int64)
    rhs = work[0]
    tmp = work[1]
    _load(t - t_step, gcoef, fpar, f_gravity, coupling_dofs, rhs)
    band_matvec(Kb, q, tmp)
    rhs -= tmp
    band_matvec(Cb, v, tmp)
    rhs -= tmp
    _, r, _ = _contact_geometry(t, fpar, ipar, rail_dofs, prof_x, prof_c, nvec, dofs)
    if ipar[I_MODE] == MODE_HERTZ:
        f = hertz_force(_gdot(nvec, dofs, q) + r, fpar[F_KHZ])
    else:
        f = fpar[F_LOAD]
    for k in range(4):
        rhs[dofs[k]] -= nvec[k] * f
    rhs[dofs[4]] += f
    band_solve(Mfac, rhs)
    a[:] = rhs
    return f


@numba.njit(cache=True)
def _factor(level, H, Mb, Cb, Kb, lfac, lfac_h):
    """Cached Cholesky factor of K_eff for h = H / 2^level; False if not SPD."""
    h = H / (1 << level)
    if lfac_h[level] == h:
        return True
    c0 = 4.0 / (h * h)
    c2 = 2.0 / h
    keff = np.empty_like(Kb)  # only on a cache miss (a new H or level), not per microstep
    for i in range(Kb.shape[0]):
        for c in range(Kb.shape[1]):
            keff[i, c] = Kb[i, c] + c2 * Cb[i, c] + c0 * Mb[i, c]
    ok = band_cholesky(keff, lfac[level])
    lfac_h[level] = h if ok else 0.0
    return ok


@numba.njit(cache=True)
def _trial(h, s_new, t_new, q, v, a, q1, v1, a1, L, Mb, Cb, Kb, f_gravity, rail_dofs,
           coupling_dofs, err_weight, gcoef, prof_x, prof_c, fpar, ipar, work, nvec, dofs, out):
    """One Newmark microstep from (q, v, a) into (q1, v1, a1).

    out = [f, delta, x_c, iterations, max_j w_j |a1_j - a_j|] (the last for
    the error estimate, computed in the same pass).

    Incremental form (solving for dq = q1 - q keeps the rounding error of
    small microsteps at the level of dq, not of 4/h^2 M q):

        K_eff dq = F(t1) - K q + M (4/h v + a) + C v - g f,
        a1 = 4/h^2 dq - 4/h v - a,   v1 = 2/h dq - v.

    Returns a Status code.
    """
    n = q.shape[0]
    c0 = 4.0 / (h * h)
    c1 = 4.0 / h
    c2 = 2.0 / h
    w1 = work[2]
    dq = work[3]
    y = work[4]
    for i in range(n):
        w1[i] = c1 * v[i] + a[i]
    x, r, on_rail = _contact_geometry(t_new, fpar, ipar, rail_dofs, prof_x, prof_c, nvec, dofs)
    if not on_rail:
        out[2] = x
        return 3  # Status.OFF_RAIL
    _load(s_new, gcoef, fpar, f_gravity, coupling_dofs, dq)
    band_matvec3(Mb, w1, Cb, v, Kb, q, dq)
    y[:] = 0.0
    for k in range(4):
        y[dofs[k]] = nvec[k]
    y[dofs[4]] = -1.0
    # dq = dq_b (the step without contact force) and y = K_eff^-1 g in one sweep
    band_solve2(L, dq, y)
    delta0 = _gdot(nvec, dofs, q) + _gdot(nvec, dofs, dq) + r
    f = 0.0
    delta = delta0
    iters = 0
    hertz = ipar[I_MODE] == MODE_HERTZ
    if not (hertz and delta0 <= 0.0):
        if hertz:
            c = _gdot(nvec, dofs, y)
            delta, iters = compression_root(delta0, c, fpar[F_KHZ], fpar[F_NTOL], ipar[I_NMAX])
            if iters < 0:
                return 1  # Status.NEWTON
            f = hertz_force(delta, fpar[F_KHZ])
        else:
            f = fpar[F_LOAD]
            delta = delta0 - _gdot(nvec, dofs, y) * f
        for i in range(n):
            dq[i] -= y[i] * f
    da = 0.0
    for i in range(n):
        q1[i] = q[i] + dq[i]
        ai = c0 * dq[i] - c1 * v[i] - a[i]
        a1[i] = ai
        v1[i] = c2 * dq[i] - v[i]
        d = err_weight[i] * abs(ai - a[i])
        if d > da:
            da = d
    out[0] = f
    out[1] = delta
    out[2] = x
    out[3] = iters
    out[4] = da
    return 0


@numba.njit(cache=True)
def _error(h, da, tol):
    """h^2/12 max_j w_j |a1_j - a_j| / tol (Zienkiewicz-Xie estimate for beta = 1/4)."""
    e = da * h * h / (12.0 * tol)
    if not math.isfinite(e):
        return math.inf
    return e


@numba.njit(cache=True)
def _refined_level(err, level, finest):
    """Level for the retry of a rejected step: e ~ h^3, aim at err = 1/2."""
    if not math.isfinite(err):
        return finest
    jump = math.ceil(math.log2(2.0 * err) / 3.0)
    return min(finest, level + max(1, jump))


@numba.njit(cache=True)
def _count_accepted(stats, h, err, force):
    """An accepted microstep of size h in the step statistics."""
    stats[S_MICRO] += 1
    stats[S_HMIN] = min(stats[S_HMIN], h)
    stats[S_HMAX] = max(stats[S_HMAX], h)
    stats[S_ERRMAX] = max(stats[S_ERRMAX], err)
    if force == 0.0:
        stats[S_LOST] = 1.0


@numba.njit(cache=True)
def _begin(t_n, q, v, a, level_io, Mb, Cb, Kb, Mfac, f_gravity, rail_dofs, coupling_dofs,
           gcoef, prof_x, prof_c, fpar, ipar, work, stats, loop, out):
    """The start of a macro step: statistics cleared, the acceleration from the equation of
    motion with the step's inputs, the starting level within [min_halvings, max_halvings]."""
    stats[:] = 0.0
    stats[S_HMIN] = math.inf
    out[:] = 0.0
    loop[:] = 0
    loop[R_STARTED] = 1
    equilibrium_acceleration(t_n, t_n, q, v, a, Mb, Cb, Kb, Mfac, f_gravity, rail_dofs,
                             coupling_dofs, gcoef, prof_x, prof_c, fpar, ipar, work)
    level = level_io[0]
    if ipar[I_ADAPT] == 0 or level < ipar[I_MINH]:
        level = ipar[I_MINH]
    level_io[0] = min(level, ipar[I_MAXH])


@numba.njit(cache=True)
def _settle(swapped, q, v, a, q1, v1, a1):
    """Put the state reached (q, v, a) back in the caller's arrays, which are q1, v1, a1
    after an odd number of accepted microsteps (``swapped``)."""
    if swapped:
        q1[:] = q
        v1[:] = v
        a1[:] = a


@numba.njit(cache=True)
def macro_step(t_n, H, q, v, a, level_io, Mb, Cb, Kb, Mfac, f_gravity, rail_dofs,
               coupling_dofs, err_weight, gcoef, prof_x, prof_c, fpar, ipar, lfac, lfac_h,
               work, stats, loop, out, pause_after):
    """Advance (q, v, a) in place from t_n to exactly t_n + H; see the module docstring.

    ``level_io[0]``: the microstep level to start from, updated to the level
    at the end. ``gcoef`` (k+1, n_c, 2): monomial coefficients of the ground
    motion in s = t - t_n. ``stats`` (N_STATS,) receives the step statistics.
    On a failure the return value is a Status code and (q, v, a) are
    partially advanced: the caller keeps its own copy (the solver does). At most
    ``ipar[I_BUDGET]`` microsteps are tried (accepted and rejected): the step then
    fails with BUDGET, ``stats[S_TFAIL]`` the time it had reached.

    A step is taken in calls of at most ``pause_after`` tried microsteps, so that the
    caller can look up between them (a stop request): a call that has tried that many
    returns PAUSED with (q, v, a) the state reached and ``loop`` (R_*), ``level_io``,
    ``stats`` and ``out`` what the next call, with the same arrays, goes on from. The
    microsteps are those of one call: nothing is recomputed, the state only copied back.
    ``loop[R_STARTED] = 0`` starts a step.
    """
    M = ipar[I_MAXH]
    mmin = ipar[I_MINH]
    adaptive = ipar[I_ADAPT] != 0
    n_end = np.int64(1) << M
    nvec = np.empty(4)
    dofs = np.empty(5, dtype=np.int64)
    # the trial state; accepted steps swap it with the current one instead of copying
    q1 = work[6]
    v1 = work[7]
    a1 = work[1]  # free during the trial (equilibrium_acceleration is done by then)
    swapped = False
    if loop[R_STARTED] == 0:
        _begin(t_n, q, v, a, level_io, Mb, Cb, Kb, Mfac, f_gravity, rail_dofs, coupling_dofs,
               gcoef, prof_x, prof_c, fpar, ipar, work, stats, loop, out)
    level = level_io[0]
    p = loop[R_P]
    budget = ipar[I_BUDGET]
    trials = loop[R_TRIALS]
    pause = trials + pause_after
    while p < n_end:
        if trials >= budget:
            stats[S_TFAIL] = t_n + H * (p / n_end)
            return 6  # Status.BUDGET
        if trials >= pause:
            _settle(swapped, q, v, a, q1, v1, a1)
            loop[R_P] = p
            loop[R_TRIALS] = trials
            level_io[0] = level
            return -1  # Status.PAUSED
        trials += 1
        inc = np.int64(1) << (M - level)
        h = H / (1 << level)
        # the last microstep lands on t + H exactly
        s_new = H if p + inc >= n_end else H * ((p + inc) / n_end)
        t_new = t_n + s_new
        if not _factor(level, H, Mb, Cb, Kb, lfac, lfac_h):
            stats[S_TFAIL] = t_new
            return 4  # Status.NOT_SPD
        code = _trial(h, s_new, t_new, q, v, a, q1, v1, a1, lfac[level], Mb, Cb, Kb, f_gravity,
                      rail_dofs, coupling_dofs, err_weight, gcoef, prof_x, prof_c, fpar, ipar,
                      work, nvec, dofs, out)
        stats[S_ITER] += out[3]
        if code != 0:
            stats[S_TFAIL] = t_new
            stats[S_XC] = out[2]
            return code
        err = _error(h, out[4], fpar[F_TOL])
        if adaptive and err > 1.0:
            stats[S_REJ] += 1
            if level >= M:
                stats[S_TFAIL] = t_new
                stats[S_ERRMAX] = err
                return 2  # Status.TOLERANCE
            level = _refined_level(err, level, M)
            continue
        if not (math.isfinite(out[0]) and math.isfinite(q1[0])):
            stats[S_TFAIL] = t_new
            return 5  # Status.NON_FINITE
        q, q1 = q1, q
        v, v1 = v1, v
        a, a1 = a1, a
        swapped = not swapped
        p += inc
        _count_accepted(stats, h, err, out[0])
        if adaptive and err < 1.0 / 16.0 and level > mmin and p % (2 * inc) == 0:
            level -= 1
    _settle(swapped, q, v, a, q1, v1, a1)  # the result must end in the caller's arrays
    stats[S_FORCE] = out[0]
    stats[S_DELTA] = out[1]
    stats[S_XC] = out[2]
    level_io[0] = level
    return 0


class Newmark:
    """Python handle on :func:`macro_step`: the state (q, v, a), the level and buffers.

    ``advance(t, H, gcoef)`` integrates from t to t + H and returns
    ``(status, stats)``; the state is only replaced on success (the kernel
    advances a second buffer), so a failed step leaves it as it was.
    ``gcoef`` (k+1, n_c, 2) holds the monomial coefficients of the ground
    motion in s = t' - t (``InputSignal.coefficients()``); None = rigid ground.
    """

    def __init__(self, data: KernelData, n_coupling: int):
        self.data = data
        n = data.f_gravity.shape[0]
        self._rows = np.zeros((3, n))
        self._trial = np.zeros((3, n))
        self.level = np.zeros(1, dtype=np.int64)
        self.stats = np.zeros(N_STATS)
        self._rigid = np.zeros((1, n_coupling, 2))
        self._loop = np.zeros(3, dtype=np.int64)
        self._out = np.zeros(5)
        self._pause = max(1, PAUSE_WORK // n)

    @property
    def q(self) -> np.ndarray:
        return self._rows[0]

    @property
    def v(self) -> np.ndarray:
        return self._rows[1]

    @property
    def a(self) -> np.ndarray:
        return self._rows[2]

    def set_state(self, q: np.ndarray, v: np.ndarray | None = None, level: int = 0) -> None:
        self._rows[0] = q
        self._rows[1] = 0.0 if v is None else v
        self._rows[2] = 0.0  # re-evaluated from the equation of motion at each step start
        self.level[0] = level

    def save(self) -> tuple[np.ndarray, int]:
        return self._rows.copy(), int(self.level[0])

    def restore(self, state: tuple[np.ndarray, int]) -> None:
        rows, level = state
        self._rows[:] = rows
        self.level[0] = level

    def advance(self, t: float, H: float, gcoef: np.ndarray | None = None,
                check: Callable[[], None] | None = None) -> tuple[int, np.ndarray]:
        """``check``: called between the kernel's calls (:data:`PAUSE_WORK`), may raise (a
        stop request); the state is then left as it was, like on a failure."""
        d = self.data
        g = self._rigid if gcoef is None else np.ascontiguousarray(gcoef, dtype=np.float64)
        trial = self._trial
        trial[:] = self._rows
        level = self.level.copy()
        loop = self._loop
        loop[:] = 0
        try:
            while True:
                code = macro_step(  # float(): one compiled signature, whatever is passed
                    float(t), float(H), trial[0], trial[1], trial[2], level, d.Mb, d.Cb,
                    d.Kb, d.Mfac, d.f_gravity, d.rail_dofs, d.coupling_dofs, d.err_weight, g,
                    d.prof_x, d.prof_c, d.fpar, d.ipar, d.lfac, d.lfac_h, d.work, self.stats,
                    loop, self._out, self._pause,
                )
                if code != Status.PAUSED:
                    break
                if check is not None:
                    check()
        except ArithmeticError:
            d.lfac_h[:] = 0.0  # a factor may be half written: refactor every level next time
            raise
        if code == Status.OK:
            self._rows, self._trial = trial, self._rows
            self.level[0] = level[0]
        return code, self.stats
