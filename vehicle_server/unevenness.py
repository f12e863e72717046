"""Random vertical rail unevenness from a standard PSD (spectral representation).

Spectra, one-sided, of the wavenumber n (cycles/m), Phi(n) in m^3 = m^2 / (cycles/m):

* ``"iso8608"``: ISO 8608:2016, "Mechanical vibration - Road surface profiles - Reporting
  of measured data", the road classes: Phi(n) = Phi(n0) (n / n0)^-w with n0 = 0.1 cycles/m,
  w = 2 and the class's geometric-mean Phi(n0) = 16e-6 m^3 (class A) times 4 per class
  up to H (262 144e-6 m^3). Roughness grows from A to H.
* ``"fra"``: the Federal Railroad Administration's vertical-profile PSD (Hamid, A. &
  Yang, T.-L., "Analytical description of track-geometry variations", Transportation
  Research Record 838, 1981; the FRA track classes as tabulated e.g. by Lei, X. &
  Noda, N.-A., J. Sound Vib. 258 (2002) 147-165): S(Omega) = k A_v Omega_c^2 /
  ((Omega^2 + Omega_c^2) Omega^2) in m^2 / (rad/m), Omega = 2 pi n (rad/m), k = 0.25,
  Omega_c = 0.8245 rad/m and A_v (cm^2 rad/m) = 1.2107, 1.0181, 0.6816, 0.5376, 0.2095,
  0.0339 for classes 1..6 (roughness falls from class 1 to 6). Phi(n) = 2 pi S(2 pi n).

Generation (the spectral representation, Shinozuka & Jan 1972): the grid is
x_j = x_lo + j dx, j = 0..N-1, with x_lo the rail's first sleeper and N = ceil(max(rail
length, 8 wavelength_max) / dx) + 1, periodic over L = N dx, so the wavenumbers are the
bins n_k = k / L. The band [1 / wavelength_max, 1 / wavelength_min] is cut into the bins'
cells [n_k - 1/(2L), n_k + 1/(2L)] (clipped to the band); each bin k that meets the band
gets the amplitude a_k = sqrt(2 I_k), I_k = the closed-form integral of Phi over its
cell, and a phase phi_k drawn, in increasing k, by
``numpy.random.Generator(numpy.random.PCG64(seed)).uniform(0, 2 pi, K)``. Then

    r(x) = sum_k a_k cos(2 pi n_k (x - x_lo) + phi_k),

evaluated on the grid by one inverse FFT (the same sum, to rounding) and anywhere else
by the sum itself (:meth:`Unevenness.evaluate`). Over a full period the samples' mean
square is sum a_k^2 / 2 = the integral of Phi over the band exactly; the rail, shorter
than or equal to a period, sees a realisation of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .parameters import UnevennessParams

__all__ = [
    "FRA_A_V",
    "FRA_K",
    "FRA_OMEGA_C",
    "ISO8608_N0",
    "ISO8608_PHI0",
    "Unevenness",
    "band_integral",
    "psd",
]

ISO8608_N0 = 0.1  # cycles/m
ISO8608_W = 2.0
#: Phi(n0) (m^3) of classes A..H: 16e-6 times 4 per class.
ISO8608_PHI0 = {c: 16e-6 * 4.0**i for i, c in enumerate("ABCDEFGH")}
FRA_K = 0.25
FRA_OMEGA_C = 0.8245  # rad/m, every class
#: A_v (m^2 rad/m) of classes 1..6.
FRA_A_V = {i + 1: a * 1e-4 for i, a in enumerate((1.2107, 1.0181, 0.6816, 0.5376, 0.2095,
                                                  0.0339))}


def psd(spectrum: str, klass: str | int, n: np.ndarray) -> np.ndarray:
    """One-sided Phi(n) (m^3) at wavenumbers n > 0 (cycles/m)."""
    n = np.asarray(n, dtype=np.float64)
    if spectrum == "iso8608":
        return ISO8608_PHI0[klass] * (n / ISO8608_N0) ** -ISO8608_W
    om = 2.0 * math.pi * n
    s = FRA_K * FRA_A_V[klass] * FRA_OMEGA_C**2 / ((om**2 + FRA_OMEGA_C**2) * om**2)
    return 2.0 * math.pi * s


def _primitive(spectrum: str, klass: str | int, n: np.ndarray) -> np.ndarray:
    """An antiderivative of Phi in n (closed form)."""
    if spectrum == "iso8608":
        return -ISO8608_PHI0[klass] * ISO8608_N0**2 / n
    om = 2.0 * math.pi * n  # Phi dn = S dOmega, S = k A_v (1/Omega^2 - 1/(Omega^2 + Omega_c^2))
    return FRA_K * FRA_A_V[klass] * (-1.0 / om - np.arctan(om / FRA_OMEGA_C) / FRA_OMEGA_C)


def band_integral(spectrum: str, klass: str | int, n_lo: np.ndarray | float,
                  n_hi: np.ndarray | float) -> np.ndarray:
    """The integral of Phi over [n_lo, n_hi] (m^2), closed form."""
    lo = np.asarray(n_lo, dtype=np.float64)
    hi = np.asarray(n_hi, dtype=np.float64)
    return _primitive(spectrum, klass, hi) - _primitive(spectrum, klass, lo)


@dataclass(frozen=True)
class Unevenness:
    """One realisation over the rail [x_lo, x_hi] (module docstring)."""

    params: UnevennessParams
    x_lo: float
    x: np.ndarray  # the grid (N,)
    r: np.ndarray  # r on the grid (N,)
    wavenumbers: np.ndarray  # n_k (K,)
    amplitudes: np.ndarray  # a_k (K,)
    phases: np.ndarray  # phi_k (K,)

    @classmethod
    def generate(cls, params: UnevennessParams, x_lo: float, x_hi: float) -> Unevenness:
        dx = params.dx
        n_pts = math.ceil(max(x_hi - x_lo, 8.0 * params.wavelength_max) / dx) + 1
        length = n_pts * dx
        n_lo, n_hi = 1.0 / params.wavelength_max, 1.0 / params.wavelength_min
        k = np.arange(max(1, math.floor(n_lo * length + 0.5)),
                      math.ceil(n_hi * length - 0.5) + 1)
        lo = np.maximum((k - 0.5) / length, n_lo)
        hi = np.minimum((k + 0.5) / length, n_hi)
        keep = hi > lo
        k, lo, hi = k[keep], lo[keep], hi[keep]
        amp = np.sqrt(2.0 * band_integral(params.spectrum, params.klass, lo, hi))
        rng = np.random.Generator(np.random.PCG64(params.seed))
        phases = rng.uniform(0.0, 2.0 * math.pi, k.shape[0])
        spectrum = np.zeros(n_pts, dtype=np.complex128)
        spectrum[k] = amp * np.exp(1j * phases)
        r = np.real(np.fft.ifft(spectrum)) * n_pts
        x = x_lo + dx * np.arange(n_pts, dtype=np.float64)
        return cls(params, float(x_lo), x, np.ascontiguousarray(r), k / length, amp, phases)

    @property
    def period(self) -> float:
        """L = N dx (m)."""
        return self.x.shape[0] * self.params.dx

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """r at any x (m): the sum of cosines, in chunks."""
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        out = np.empty_like(x)
        step = max(1, (1 << 22) // max(1, self.wavenumbers.shape[0]))
        for i in range(0, x.shape[0], step):
            arg = (2.0 * math.pi * np.outer(x[i:i + step] - self.x_lo, self.wavenumbers)
                   + self.phases)
            out[i:i + step] = np.cos(arg) @ self.amplitudes
        return out

    def target_rms(self) -> float:
        """sqrt of the integral of Phi over the band (m)."""
        p = self.params
        return float(np.sqrt(band_integral(p.spectrum, p.klass, 1.0 / p.wavelength_max,
                                           1.0 / p.wavelength_min)))

    def info(self, x_hi: float) -> dict[str, object]:
        """The generation's parameters and the rms of the samples on the rail."""
        p = self.params
        on = self.x <= x_hi
        return {"spectrum": p.spectrum, "class": p.klass, "seed": p.seed,
                "wavelength_min": p.wavelength_min, "wavelength_max": p.wavelength_max,
                "dx": p.dx, "samples": int(self.x.shape[0]), "period": self.period,
                "generator": "numpy PCG64, spectral representation (inverse FFT)",
                "rms": float(np.sqrt(np.mean(self.r[on] ** 2))),
                "rms_target": self.target_rms()}
