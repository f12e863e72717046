"""Numba kernels of the structured-grid soil: matrix-free K*w, the explicit update, CSR build.

All kernels take nodal fields as (3, nz, ny, nx) float64 arrays and the
per-node-type tables of :mod:`railcosim.soil_server.assembly`. Parallel kernels split
the grid into x-lines (one (k, j) pair each) over the cores with ``prange``;
every output value is written by exactly one thread in a fixed order, so
results are bit-identical from run to run (save/restore relies on it). The
innermost loops run along x over contiguous memory with the 3x3 block
coefficients held in registers, which lets LLVM vectorise them. Only FMA
contraction is allowed (``fastmath={"contract"}``): no reassociation, NaN
semantics kept. Nothing allocates per call except ``stencil_to_csr``.
"""

from __future__ import annotations

import logging
import os

import numba
import numpy as np
from numba import njit, prange

log = logging.getLogger(__name__)

# Numba's default pick on this platform is GNU OpenMP, whose spin-then-sleep wait
# costs ~8 ms per parallel region on a shared 2-vCPU machine (measured: an empty
# prange region 8.0 ms with omp, 0.02 ms with workqueue), which would dominate a
# ~2 ms microstep. The soil server calls its kernels from one thread at a time, the
# case the workqueue layer supports. An explicit NUMBA_THREADING_LAYER wins.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

__all__ = [
    "csr_matvec",
    "explicit_microstep",
    "explicit_update",
    "gather_receivers",
    "interior_zero_pattern_holds",
    "rigid_tentative",
    "rigid_update",
    "stencil_apply",
    "stencil_count",
    "stencil_fill",
    "stencil_to_csr",
]

_FM = {"contract"}


@njit(inline="always")
def _type(i, n):
    if i == 0:
        return 0
    if i == n - 1:
        return 2
    return 1


@njit(inline="always")
def _level(k, nz, rows):
    """Table row of z level k: its type for per-type tables (3 rows), else k itself
    (a mesh graded in depth has one row per level; with nz = 3 the two agree)."""
    if rows == 3:
        return _type(k, nz)
    return k


@njit(inline="always")
def _interior_line(w, o0, o1, o2, S, lk, k, j, nx):  # pragma: no cover - compiled
    """K w on an interior x-line (tj = tk = 1) with the interior stencil's zero blocks skipped.

    For one homogeneous isotropic material on a uniform grid the interior 27-point
    stencil couples u_a to u_b (a != b) only through neighbours offset along both
    axes a and b (the 1D matrix g has a zero diagonal inside the grid): the centre
    block and the four axis neighbours are diagonal, edge neighbours couple one pair,
    corner neighbours are full — 153 of the 243 coefficients, 37 % fewer operations.
    :func:`interior_zero_pattern_holds` checks the pattern before this path is used.
    """
    for dk in range(-1, 2):
        for dj in range(-1, 2):
            w0 = w[0, k + dk, j + dj]
            w1 = w[1, k + dk, j + dj]
            w2 = w[2, k + dk, j + dj]
            a = S[lk, 1, 1, dk + 1, dj + 1, 0]
            b = S[lk, 1, 1, dk + 1, dj + 1, 1]
            c = S[lk, 1, 1, dk + 1, dj + 1, 2]
            if dk == 0 and dj == 0:
                a00, a11, a22 = a[0, 0], a[1, 1], a[2, 2]
                b00, b11, b22 = b[0, 0], b[1, 1], b[2, 2]
                c00, c11, c22 = c[0, 0], c[1, 1], c[2, 2]
                for i in range(1, nx - 1):
                    o0[i] += a00 * w0[i - 1] + b00 * w0[i] + c00 * w0[i + 1]
                    o1[i] += a11 * w1[i - 1] + b11 * w1[i] + c11 * w1[i + 1]
                    o2[i] += a22 * w2[i - 1] + b22 * w2[i] + c22 * w2[i + 1]
            elif dk == 0:
                a00, a01, a10, a11, a22 = a[0, 0], a[0, 1], a[1, 0], a[1, 1], a[2, 2]
                c00, c01, c10, c11, c22 = c[0, 0], c[0, 1], c[1, 0], c[1, 1], c[2, 2]
                b00, b11, b22 = b[0, 0], b[1, 1], b[2, 2]
                for i in range(1, nx - 1):
                    xm0 = w0[i - 1]
                    xm1 = w1[i - 1]
                    xp0 = w0[i + 1]
                    xp1 = w1[i + 1]
                    o0[i] += a00 * xm0 + a01 * xm1 + b00 * w0[i] + c00 * xp0 + c01 * xp1
                    o1[i] += a10 * xm0 + a11 * xm1 + b11 * w1[i] + c10 * xp0 + c11 * xp1
                    o2[i] += a22 * w2[i - 1] + b22 * w2[i] + c22 * w2[i + 1]
            elif dj == 0:
                a00, a02, a20, a22, a11 = a[0, 0], a[0, 2], a[2, 0], a[2, 2], a[1, 1]
                c00, c02, c20, c22, c11 = c[0, 0], c[0, 2], c[2, 0], c[2, 2], c[1, 1]
                b00, b11, b22 = b[0, 0], b[1, 1], b[2, 2]
                for i in range(1, nx - 1):
                    xm0 = w0[i - 1]
                    xm2 = w2[i - 1]
                    xp0 = w0[i + 1]
                    xp2 = w2[i + 1]
                    o0[i] += a00 * xm0 + a02 * xm2 + b00 * w0[i] + c00 * xp0 + c02 * xp2
                    o1[i] += a11 * w1[i - 1] + b11 * w1[i] + c11 * w1[i + 1]
                    o2[i] += a20 * xm0 + a22 * xm2 + b22 * w2[i] + c20 * xp0 + c22 * xp2
            else:
                a00, a01, a02 = a[0, 0], a[0, 1], a[0, 2]
                a10, a11, a12 = a[1, 0], a[1, 1], a[1, 2]
                a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
                c00, c01, c02 = c[0, 0], c[0, 1], c[0, 2]
                c10, c11, c12 = c[1, 0], c[1, 1], c[1, 2]
                c20, c21, c22 = c[2, 0], c[2, 1], c[2, 2]
                b00, b11, b12, b21, b22 = b[0, 0], b[1, 1], b[1, 2], b[2, 1], b[2, 2]
                for i in range(1, nx - 1):
                    xm0 = w0[i - 1]
                    xm1 = w1[i - 1]
                    xm2 = w2[i - 1]
                    x1 = w1[i]
                    x2 = w2[i]
                    xp0 = w0[i + 1]
                    xp1 = w1[i + 1]
                    xp2 = w2[i + 1]
                    o0[i] += (
                        a00 * xm0
                        + a01 * xm1
                        + a02 * xm2
                        + b00 * w0[i]
                        + c00 * xp0
                        + c01 * xp1
                        + c02 * xp2
                    )
                    o1[i] += (
                        a10 * xm0
                        + a11 * xm1
                        + a12 * xm2
                        + b11 * x1
                        + b12 * x2
                        + c10 * xp0
                        + c11 * xp1
                        + c12 * xp2
                    )
                    o2[i] += (
                        a20 * xm0
                        + a21 * xm1
                        + a22 * xm2
                        + b21 * x1
                        + b22 * x2
                        + c20 * xp0
                        + c21 * xp1
                        + c22 * xp2
                    )


@njit(inline="always")
def _end_nodes(w0, w1, w2, o0, o1, o2, s_lo, s_hi, nx):  # pragma: no cover - compiled
    """The two end nodes of an x-line (x faces): their own types, one-sided stencils."""
    for end in range(2):
        i = 0 if end == 0 else nx - 1
        sl = s_lo if end == 0 else s_hi
        for di in range(-1, 2):
            ii = i + di
            if ii < 0 or ii >= nx:
                continue
            s = sl[di + 1]
            x0 = w0[ii]
            x1 = w1[ii]
            x2 = w2[ii]
            o0[i] += s[0, 0] * x0 + s[0, 1] * x1 + s[0, 2] * x2
            o1[i] += s[1, 0] * x0 + s[1, 1] * x1 + s[1, 2] * x2
            o2[i] += s[2, 0] * x0 + s[2, 1] * x1 + s[2, 2] * x2


@njit(inline="always")
def _general_interior(w0, w1, w2, o0, o1, o2, s_mid, nx):  # pragma: no cover - compiled
    """Interior nodes of an x-line from one neighbour line, full 3x3 blocks."""
    for di in range(-1, 2):
        s = s_mid[di + 1]
        c00, c01, c02 = s[0, 0], s[0, 1], s[0, 2]
        c10, c11, c12 = s[1, 0], s[1, 1], s[1, 2]
        c20, c21, c22 = s[2, 0], s[2, 1], s[2, 2]
        for i in range(1, nx - 1):
            x0 = w0[i + di]
            x1 = w1[i + di]
            x2 = w2[i + di]
            o0[i] += c00 * x0 + c01 * x1 + c02 * x2
            o1[i] += c10 * x0 + c11 * x1 + c12 * x2
            o2[i] += c20 * x0 + c21 * x1 + c22 * x2


@njit(parallel=True, fastmath=_FM, cache=True)
def stencil_apply(w, out, S, sparse_interior):  # pragma: no cover - compiled
    """out = K w with the 27-point block stencil ``S[tk,tj,ti,dk+1,dj+1,di+1,a,b]``.

    ``sparse_interior``: use :func:`_interior_line` (zero blocks skipped) on the
    interior lines; only valid when :func:`interior_zero_pattern_holds` (S).
    """
    nz, ny, nx = w.shape[1], w.shape[2], w.shape[3]
    for line in prange(nz * ny):
        k = line // ny
        j = line - k * ny
        tk = _type(k, nz)
        tj = _type(j, ny)
        lk = _level(k, nz, S.shape[0])
        o0 = out[0, k, j]
        o1 = out[1, k, j]
        o2 = out[2, k, j]
        o0[:] = 0.0
        o1[:] = 0.0
        o2[:] = 0.0
        fast = sparse_interior and tk == 1 and tj == 1
        if fast:
            _interior_line(w, o0, o1, o2, S, lk, k, j, nx)
        for dk in range(max(-1, -k), min(2, nz - k)):
            for dj in range(max(-1, -j), min(2, ny - j)):
                w0 = w[0, k + dk, j + dj]
                w1 = w[1, k + dk, j + dj]
                w2 = w[2, k + dk, j + dj]
                st = S[lk, tj]
                if not fast:
                    _general_interior(w0, w1, w2, o0, o1, o2, st[1, dk + 1, dj + 1], nx)
                _end_nodes(w0, w1, w2, o0, o1, o2, st[0, dk + 1, dj + 1], st[2, dk + 1, dj + 1], nx)


@njit(parallel=True, fastmath=_FM, cache=True)
def explicit_update(Kw, v, w, A1, A2, beta, dt, vbound, bad):  # pragma: no cover - compiled
    """Central-difference update of every node (rigid surfaces are fixed up afterwards).

    v_{n+1/2} = A1 v_{n-1/2} - A2 (K w_n)   with A1 = (m - dt c/2)/(m + dt c/2),
    A2 = dt/(m + dt c/2) (zero on constrained DOFs), c the dashpot;
    w_{n+1} = u_{n+1} + beta v_{n+1/2} = w_n + dt v_{n+1/2} + beta (v_{n+1/2} - v_{n-1/2}).
    ``bad[line]`` is set when |v| exceeds ``vbound`` or is not a number.
    """
    nz, ny, nx = w.shape[1], w.shape[2], w.shape[3]
    for line in prange(nz * ny):
        k = line // ny
        j = line - k * ny
        tk = _level(k, nz, A1.shape[0])
        tj = _type(j, ny)
        flag = False
        for c in range(3):
            kwl = Kw[c, k, j]
            vl = v[c, k, j]
            wl = w[c, k, j]
            a1 = A1[tk, tj, 1, c]
            a2 = A2[tk, tj, 1, c]
            for i in range(1, nx - 1):
                vo = vl[i]
                vn = a1 * vo - a2 * kwl[i]
                vl[i] = vn
                wl[i] += dt * vn + beta * (vn - vo)
                flag |= not (abs(vn) <= vbound)
            for end in range(2):
                i = 0 if end == 0 else nx - 1
                ti = 0 if end == 0 else 2
                vo = vl[i]
                vn = A1[tk, tj, ti, c] * vo - A2[tk, tj, ti, c] * kwl[i]
                vl[i] = vn
                wl[i] += dt * vn + beta * (vn - vo)
                flag |= not (abs(vn) <= vbound)
        bad[line] = flag


@njit(cache=True)
def rigid_update(Kz, vz, wz, ptr, nodes, mass, k_x, d_x, f_up, q, vq, beta, dt):  # pragma: no cover
    """Advance each rigid surface's vertical DOF and tie its footprint nodes to it.

    The footprint z-DOFs are slaved, u_z = q (constraint elimination, T^T K T):
    the rigid DOF's mass is the sum of their lumped masses, its elastic force
    the sum of (K w)_z over them. ``k_x``/``d_x`` are extra spring/damper
    coefficients on the rigid DOF (the X-X ballast element, no beta damping),
    the damper integrated like the dashpots (trapezoidal in v).
    """
    for r in range(q.shape[0]):
        s = 0.0
        for p in range(ptr[r], ptr[r + 1]):
            s += Kz[nodes[p]]
        R = f_up[r] - k_x[r] * q[r] - s
        h = 0.5 * dt * d_x[r]
        vn = ((mass[r] - h) * vq[r] + dt * R) / (mass[r] + h)
        q[r] += dt * vn
        vq[r] = vn
        wr = q[r] + beta * vn
        for p in range(ptr[r], ptr[r + 1]):
            vz[nodes[p]] = vn
            wz[nodes[p]] = wr


@njit(cache=True)
def gather_receivers(vflat, dofs, out):  # pragma: no cover - compiled
    """out[r, c] = vflat[dofs[r, c]] (receiver velocities, no allocation)."""
    for r in range(dofs.shape[0]):
        for c in range(3):
            out[r, c] = vflat[dofs[r, c]]


@njit(cache=True)
def stencil_count(S, nx, ny, nz, tol):  # noqa: C901  (flat loops for numba)
    """Non-zeros per row of K (DOF order c*N + node), entries with |s| <= tol dropped."""
    N = nx * ny * nz
    counts = np.zeros(3 * N, dtype=np.int64)
    for a in range(3):
        for k in range(nz):
            tk = _level(k, nz, S.shape[0])
            for j in range(ny):
                tj = _type(j, ny)
                for i in range(nx):
                    ti = _type(i, nx)
                    cnt = 0
                    for b in range(3):
                        for dk in range(-1, 2):
                            if k + dk < 0 or k + dk >= nz:
                                continue
                            for dj in range(-1, 2):
                                if j + dj < 0 or j + dj >= ny:
                                    continue
                                for di in range(-1, 2):
                                    if i + di < 0 or i + di >= nx:
                                        continue
                                    if abs(S[tk, tj, ti, dk + 1, dj + 1, di + 1, a, b]) > tol:
                                        cnt += 1
                    counts[a * N + (k * ny + j) * nx + i] = cnt
    return counts


@njit(parallel=True, cache=True)
def stencil_fill(S, nx, ny, nz, tol, indptr, indices, data):  # pragma: no cover - compiled
    """Fill CSR columns (sorted) and values row by row from the stencil."""
    N = nx * ny * nz
    for line in prange(3 * nz * ny):
        a = line // (nz * ny)
        rest = line - a * nz * ny
        k = rest // ny
        j = rest - k * ny
        tk = _level(k, nz, S.shape[0])
        tj = _type(j, ny)
        for i in range(nx):
            ti = _type(i, nx)
            row = a * N + (k * ny + j) * nx + i
            p = indptr[row]
            for b in range(3):
                for dk in range(-1, 2):
                    if k + dk < 0 or k + dk >= nz:
                        continue
                    for dj in range(-1, 2):
                        if j + dj < 0 or j + dj >= ny:
                            continue
                        for di in range(-1, 2):
                            if i + di < 0 or i + di >= nx:
                                continue
                            val = S[tk, tj, ti, dk + 1, dj + 1, di + 1, a, b]
                            if abs(val) > tol:
                                indices[p] = b * N + ((k + dk) * ny + j + dj) * nx + i + di
                                data[p] = val
                                p += 1


def stencil_to_csr(
    S: np.ndarray, nx: int, ny: int, nz: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR arrays (indptr, indices, data) of K from the stencil; int32 indices when they fit."""
    tol = 1e-13 * float(np.abs(S).max())
    counts = stencil_count(S, nx, ny, nz, tol)
    nnz = int(counts.sum())
    itype = np.int32 if max(nnz, 3 * nx * ny * nz) < 2**31 - 1 else np.int64
    indptr = np.zeros(counts.shape[0] + 1, dtype=itype)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(nnz, dtype=itype)
    data = np.empty(nnz)
    stencil_fill(S, nx, ny, nz, tol, indptr, indices, data)
    return indptr, indices, data


@njit(cache=True)
def rigid_tentative(Kz, ptr, nodes, mass, k_x, d_x, f_up, q, vq, dt, out):  # pragma: no cover
    """The rigid DOFs' next half-step velocity, without committing it (for outputs at t_n)."""
    for r in range(q.shape[0]):
        s = 0.0
        for p in range(ptr[r], ptr[r + 1]):
            s += Kz[nodes[p]]
        R = f_up[r] - k_x[r] * q[r] - s
        h = 0.5 * dt * d_x[r]
        out[r] = ((mass[r] - h) * vq[r] + dt * R) / (mass[r] + h)


@njit(parallel=True, cache=True)
def csr_matvec(indptr, indices, data, x, out):  # pragma: no cover - compiled
    """out = A x for CSR A, rows split over the cores, no allocation."""
    for row in prange(out.shape[0]):
        s = 0.0
        for p in range(indptr[row], indptr[row + 1]):
            s += data[p] * x[indices[p]]
        out[row] = s


def interior_zero_pattern_holds(S: np.ndarray) -> bool:
    """True when the interior stencil has the zero blocks :func:`_interior_line` skips."""
    tol = 1e-12 * float(np.abs(S).max())
    # Interior rows: type 1 of per-type tables; every level but the ends when graded.
    for lk in ([1] if S.shape[0] == 3 else range(1, S.shape[0] - 1)):
        inner = S[lk, 1, 1]
        for dk in range(3):
            for dj in range(3):
                for di in range(3):
                    off = (di != 1, dj != 1, dk != 1)  # offset along x, y, z
                    blk = inner[dk, dj, di]
                    for a in range(3):
                        for b in range(3):
                            if a != b and not (off[a] and off[b]) and abs(blk[a, b]) > tol:
                                return False
    return True


@njit(fastmath=_FM, cache=True)
def explicit_microstep(
    Kw, v, w, A1, A2, beta, dt, vbound, bad, Kz, vz, wz, ptr, nodes, mass, k_x, d_x, f_up, q, vq
):  # pragma: no cover - compiled
    """One explicit microstep but the K*w pass: node update, then the rigid surfaces.

    :func:`explicit_update` over the grid, then :func:`rigid_update` (which
    overwrites the footprint nodes' vertical motion), in one call so the Python
    loop pays one dispatch (the grid pass keeps its own prange). Returns False when
    a velocity left [-vbound, vbound].
    """
    explicit_update(Kw, v, w, A1, A2, beta, dt, vbound, bad)
    rigid_update(Kz, vz, wz, ptr, nodes, mass, k_x, d_x, f_up, q, vq, beta, dt)
    ok = True
    for line in range(bad.shape[0]):
        if bad[line]:
            ok = False
    for r in range(vq.shape[0]):
        if not (abs(vq[r]) <= vbound):
            ok = False
    return ok
