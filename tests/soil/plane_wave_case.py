"""Plane P and SV waves on the Lysmer-Kuhlemeyer boundary: theory and the model's own.

Theory (Lysmer & Kuhlemeyer 1969, "Finite dynamic model for infinite media", with
a = b = 1): the solid x < 0 ends at x = 0 on dashpots, traction sigma_xx = -rho c_p v_x,
sigma_xy = -rho c_s v_y. A plane wave u = U d exp(i(k.r - omega t)) (k = omega/c n)
has sigma_ij = i U (lambda delta_ij k.d + mu (k_i d_j + k_j d_i)) and v = -i omega U d;
the incident wave and the reflected P and SV waves (Snell: sin/c the same for all
three) satisfy both conditions at x = 0: two linear equations for the two reflected
amplitudes (:func:`reflection_theory`). Each reflected wave's share of the incident
energy is its flux normal to the boundary, rho c omega^2 |U|^2 |n_x| / 2, over the
incident one's.

The model (:func:`reflection_fe`): a plane-strain slab of the soil's own hexahedra
(assembly.stiffness_csr, assembly.lumped_mass) and dashpots (boundary.dashpot_diagonal)
on x_max, two elements thick in z (z faces symmetric: u_z = 0), y in [0, Y] between
symmetric faces. Between symmetric faces y = 0 and y = Y the field u_x ~ cos(pi y / Y),
u_y ~ sin(pi y / Y) is exactly the pair of plane waves at +-theta with k_y = pi / Y (each
face is a mirror plane of the pair), and the reflected P and SV waves have the same
profile, so the slab is a plane-wave experiment at one k_y. A wave packet of the
incident mode (its continuum dispersion omega = c sqrt(k_x^2 + k_y^2), spectrum set by
FFT along x, its mean wavenumber k0 at theta = asin(k_y / k0)) runs to the boundary;
once both reflected packets are clear of it, the energy of each (int (lambda + 2 mu)
div^2 u for P, int mu |curl u|^2 for SV: a travelling wave's kinetic plus strain
energy) over the incident packet's, measured alike, is the model's energy ratio. The
theory is averaged over the packet's spectrum (energy weights omega^2 |a(k)|^2).
The explicit time stepping is the soil integrator's scheme (central differences, the
dashpots averaged over the step) written out on the assembled matrices.
"""

from __future__ import annotations

import math

import numpy as np
from railcosim.soil_server.assembly import lumped_mass, mesh_tables, stiffness_csr
from railcosim.soil_server.boundary import Faces, constrained_mask, dashpot_diagonal
from railcosim.soil_server.mesh import BoxMesh
from railcosim.soil_server.parameters import Material

MAT = Material(beta=0.0)
FACES = Faces(x_min="free", x_max="absorbing", y_min="symmetric", y_max="symmetric",
              z_min="symmetric", z_max="symmetric")


def _waves(kind: str, theta: float, c_p: float, c_s: float):
    """(direction n, polarisation d, speed c) of the incident, reflected P, reflected SV
    waves; None when the converted wave is evanescent (beyond the critical angle)."""
    s = math.sin(theta) / (c_p if kind == "p" else c_s)  # horizontal slowness
    if max(s * c_p, s * c_s) > 1.0:
        return None
    cp, cs = math.sqrt(1.0 - (s * c_p) ** 2), math.sqrt(1.0 - (s * c_s) ** 2)
    sp, ss = s * c_p, s * c_s
    rp = (np.array([-cp, sp]), np.array([-cp, sp]), c_p)
    rs = (np.array([-cs, ss]), np.array([ss, cs]), c_s)
    if kind == "p":
        inc = (np.array([cp, sp]), np.array([cp, sp]), c_p)
    else:
        inc = (np.array([cs, ss]), np.array([-ss, cs]), c_s)
    return inc, rp, rs


def reflection_theory(kind: str, theta: float, mat: Material = MAT, a: float = 1.0,
                      b: float = 1.0) -> tuple[float, float]:
    """Energy ratios (reflected P, reflected SV) of a plane ``kind`` ("p" or "sv") wave
    at incidence ``theta`` (rad from the normal) on the viscous boundary sigma_xx =
    -a rho c_p v_x, sigma_xy = -b rho c_s v_y (Lysmer and Kuhlemeyer's a = b = 1; a = b =
    0 is the free surface)."""
    waves = _waves(kind, theta, mat.c_p, mat.c_s)
    if waves is None:
        raise ValueError(f"the converted wave is evanescent at {math.degrees(theta):g} deg")
    lam, mu, rho = mat.lam, mat.mu, mat.rho
    omega = 1.0

    def rows(n, d, c):
        k = omega / c * n
        sxx = 1j * (lam * (k @ d) + 2.0 * mu * k[0] * d[0])
        sxy = 1j * mu * (k[0] * d[1] + k[1] * d[0])
        v = -1j * omega * d
        return np.array([sxx + a * rho * mat.c_p * v[0], sxy + b * rho * mat.c_s * v[1]])

    inc, rp, rs = waves
    A = np.column_stack([rows(*rp), rows(*rs)])
    U = np.linalg.solve(A, -rows(*inc))
    flux = [w[2] * abs(w[0][0]) for w in (inc, rp, rs)]
    return (float(abs(U[0]) ** 2 * flux[1] / flux[0]), float(abs(U[1]) ** 2 * flux[2] / flux[0]))


def reflection_fe(kind: str, theta: float, h: float = 0.125, per_wavelength: float = 20.0,
                  sigma_wavelengths: float = 1.5):
    """The model's energy ratios (reflected P, reflected SV) and the theory averaged over
    the packet's spectrum, for a ``kind`` packet at mean incidence ``theta``."""
    c_in = MAT.c_p if kind == "p" else MAT.c_s
    if theta > 0.0:  # a whole number of elements across Y = pi / k_y, theta exact
        ny = max(2, round(per_wavelength / (2.0 * math.sin(theta))))
        ky = math.pi / (ny * h)
        k0 = ky / math.sin(theta)
    else:
        ny, ky, k0 = 2, 0.0, 2.0 * math.pi / (per_wavelength * h)
    kx0 = math.sqrt(k0**2 - ky**2)
    theta_true = math.atan2(ky, kx0)
    lx = 2.0 * math.pi / kx0
    sigma = sigma_wavelengths * lx
    waves = _waves(kind, theta_true, MAT.c_p, MAT.c_s)
    speeds = [w[2] * abs(w[0][0]) for w in waves]  # group speed along x: c cos(angle)
    half = 3.5 * sigma
    t_hit = half / speeds[0]  # packet centre at the boundary
    t_end = t_hit + 1.2 * half / min(speeds[1:])  # both reflected packets clear of it
    length = half + max(speeds[1:]) * (t_end - t_hit) + half + 2.0 * lx
    nx = math.ceil(length / h) + 1
    mesh = BoxMesh((-(nx - 1) * h, 0.0, 0.0), (h, h, h), (nx, ny + 1, 3))
    tables = mesh_tables(mesh, MAT, FACES)
    K = stiffness_csr(mesh, tables)
    m = lumped_mass(mesh, MAT).ravel()
    c = dashpot_diagonal(mesh, FACES, MAT).ravel()
    free = ~constrained_mask(mesh, FACES).ravel()
    x, y = mesh.axis(0), mesh.axis(1)
    # the incident packet: spectrum along x by FFT, each component its own mode
    kk = np.fft.fftfreq(nx, d=h) * 2.0 * math.pi
    env = np.exp(-0.5 * ((x + half) / sigma) ** 2) * np.exp(1j * kx0 * (x + half))
    a = np.fft.fft(env)
    a[kk <= 0.0] = 0.0  # forward-going part only (toward +x)
    omega = c_in * np.sqrt(kk**2 + ky**2)
    ang = np.arctan2(ky, np.where(kk > 0.0, kk, 1.0))
    if kind == "p":  # polarisation per component
        px, py = np.cos(ang), np.sin(ang)
    else:
        px, py = -np.sin(ang), np.cos(ang)
    # u_x = Re[px A] cos(ky y), u_y = Re[i py A] sin(ky y) (the +-theta pair)
    u = np.zeros(mesh.shape)
    v = np.zeros(mesh.shape)
    for comp, pol, phase, prof in ((0, px, 1.0, np.cos(ky * y)), (1, py, 1j, np.sin(ky * y))):
        u[comp] = np.real(phase * np.fft.ifft(pol * a))[None, None, :] * prof[None, :, None]
        v[comp] = np.real(phase * np.fft.ifft(pol * -1j * omega * a))[None, None, :] * (
            prof[None, :, None])
    u = u.ravel() * free
    v = v.ravel() * free
    e_p0, e_s0 = _wave_energies(mesh, u)
    # central differences, dashpots averaged over the step (the explicit integrator's form)
    lam_max = float(np.max(np.asarray(abs(K).sum(axis=1)).ravel() / m))
    n_steps = math.ceil(t_end / (0.8 * 2.0 / math.sqrt(lam_max)))  # Gershgorin: stable
    dt = t_end / n_steps
    A1 = np.where(free, (m - 0.5 * dt * c) / (m + 0.5 * dt * c), 0.0)
    A2 = np.where(free, dt / (m + 0.5 * dt * c), 0.0)
    vh = v + 0.5 * dt * (K @ u) / m * free  # leapfrog start: v(-dt/2) = v(0) - dt/2 a(0)
    for _ in range(n_steps):
        vh = A1 * vh - A2 * (K @ u)
        u = u + dt * vh
    e_p, e_s = _wave_energies(mesh, u)
    e0 = e_p0 + e_s0
    # theory averaged over the spectrum (energy weights omega^2 |a|^2)
    w = np.abs(a) ** 2 * omega**2
    sel = w > 1e-6 * w.max()
    th = [reflection_theory(kind, float(t)) for t in ang[sel]]  # refused past critical
    theory = tuple(float(np.sum(w[sel] * np.array([r[i] for r in th])) / w[sel].sum())
                   for i in range(2))
    return (e_p / e0, e_s / e0), theory, math.degrees(theta_true), mesh.n_dofs


def _wave_energies(mesh: BoxMesh, u: np.ndarray) -> tuple[float, float]:
    """P and S wave energies of the displacement field ``u``: int (lambda + 2 mu) div^2 and
    int mu |curl|^2 (each a travelling wave's kinetic plus strain energy), the
    derivatives at element centres of the trilinear field."""
    f = u.reshape(mesh.shape)
    hx, hy, hz = mesh.h

    def d(comp, axis):
        g = np.diff(f[comp], axis=2 - axis) / mesh.h[axis]
        for other in (0, 1, 2):  # average onto element centres along the other axes
            if other != axis:
                sl = [slice(None)] * 3
                lo, hi = sl.copy(), sl.copy()
                lo[2 - other], hi[2 - other] = slice(None, -1), slice(1, None)
                g = 0.5 * (g[tuple(lo)] + g[tuple(hi)])
        return g

    div = d(0, 0) + d(1, 1) + d(2, 2)
    cx, cy, cz = d(2, 1) - d(1, 2), d(0, 2) - d(2, 0), d(1, 0) - d(0, 1)
    vol = hx * hy * hz
    return (float((MAT.lam + 2.0 * MAT.mu) * np.sum(div**2) * vol),
            float(MAT.mu * np.sum(cx**2 + cy**2 + cz**2) * vol))
