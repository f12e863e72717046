"""Ground-vibration indicators from receiver velocity histories (paper §7).

Pure functions on arrays, SI units throughout (velocities in m/s, times in s).

Peak particle velocity (paper Eq. 6a/6b, Kouroussis et al. [39])::

    PPV_tot = max_t sqrt(v_x^2 + v_y^2 + v_z^2)        (6a)
    PPV     = max_t |v_z|                               (6b)

Effective velocity v_eff = KB_F(t) (DIN 4150-2:1999, §3 and Annex; the
"Fast"-weighted running RMS of the frequency-weighted velocity):

1. frequency weighting ``KB(t)``: the velocity through the first-order
   high-pass H_KB(f) = 1 / sqrt(1 + (f0/f)^2), f0 = 5.6 Hz, i.e. the
   transfer function s / (s + omega0), omega0 = 2 pi f0;
2. exponential running RMS with time constant tau = 0.125 s ("Fast")::

       KB_F(t) = sqrt( 1/tau * integral_0^t exp(-(t - xi)/tau) KB(xi)^2 dxi )

3. ``KB_Fmax`` = max_t KB_F(t).

Both filters are first-order linear ODEs (z' = (x - z)/T) and are integrated
*exactly* for an input that is piecewise linear between the samples (first-order
hold), so the result does not depend on the sampling beyond that
interpolation, and non-uniform sampling is allowed. DIN 4150-2 states KB in
mm/s; here KB_F is in m/s (multiply by 1000 for the DIN number).
For a stationary sine of amplitude A at f, KB_F settles to
A g / sqrt(2) with g = H_KB(f), with a ripple at 2f (see :func:`kb_f_sine_steady`).

One-third-octave band velocity levels (IEC 61260-1:2014, base-10 system)::

    f_m = 1000 Hz * 10^(x/10),   x integer;   band edges f_m * 10^(-1/20), f_m * 10^(1/20)
    L_v = 20 log10(v_rms / v_ref),   v_ref = 1e-9 m/s

v_rms of a band is obtained by summing the one-sided FFT power of the whole
record (rectangular window, uniform sampling) over the bins whose frequency
lies in [lower edge, upper edge): an ideal band-pass filter. Parseval's
identity makes the sum of the band mean squares equal the mean square of the
record over the covered range (tested).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from railcosim.protocol.errors import InvalidArgument
from scipy.signal import lfilter

__all__ = [
    "KB_F0",
    "KB_TAU",
    "V_REF",
    "BandLevels",
    "PPVTable",
    "band_levels",
    "kb_f",
    "kb_f_sine_steady",
    "kb_fmax",
    "kb_gain",
    "kb_weighting",
    "ppv_table",
    "ppv_total",
    "ppv_vertical",
    "read_bands_csv",
    "read_ppv_csv",
    "third_octave_bands",
    "write_bands_csv",
    "write_ppv_csv",
]

#: DIN 4150-2 KB weighting: corner frequency of the first-order high-pass (Hz).
KB_F0 = 5.6
#: DIN 4150-2 "Fast" exponential time constant (s).
KB_TAU = 0.125
#: Reference velocity of velocity levels (m/s): L_v = 20 log10(v / 1e-9 m/s).
V_REF = 1e-9

# IEC 61260-1 Annex E nominal mid-band frequencies of one decade (R10 series).
_NOMINAL_DECADE = (1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0, 5.0, 6.3, 8.0)


# ---- input checks -------------------------------------------------------------------


def _velocity(v: np.ndarray, name: str, components: int | None) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if components is None:
        if a.ndim not in (1, 2):
            raise InvalidArgument(name, f"must have shape (n_t,) or (n_t, n_r), got {a.shape}")
    elif a.ndim < 2 or a.shape[-1] != components:
        raise InvalidArgument(
            name, f"must have shape (n_t, ..., {components}) [v_x, v_y, v_z], got {a.shape}"
        )
    if a.shape[0] < 1:
        raise InvalidArgument(name, "needs at least one time sample")
    if not np.all(np.isfinite(a)):
        raise InvalidArgument(name, "contains non-finite values")
    return a


def _times(t: np.ndarray | float, n: int, name: str = "times") -> np.ndarray:
    """Sample times (n,) from an array, or from a sampling interval dt (float)."""
    if np.ndim(t) == 0:
        dt = float(t)  # type: ignore[arg-type]
        if not (math.isfinite(dt) and dt > 0.0):
            raise InvalidArgument("dt", f"sampling interval must be > 0 s, got {t!r}")
        return dt * np.arange(n, dtype=np.float64)
    ts = np.asarray(t, dtype=np.float64)
    if ts.shape != (n,):
        raise InvalidArgument(name, f"must have shape ({n},) like the velocity, got {ts.shape}")
    if n > 1 and not np.all(np.diff(ts) > 0.0):
        raise InvalidArgument(name, "must be strictly increasing")
    return ts


def _uniform_dt(t: np.ndarray | float, n: int) -> float:
    if np.ndim(t) == 0:
        return float(_times(t, 2)[1])
    ts = _times(t, n)
    if n < 2:
        raise InvalidArgument("times", "needs at least two samples")
    d = np.diff(ts)
    dt = float(np.mean(d))
    if np.max(np.abs(d - dt)) > 1e-6 * dt:
        raise InvalidArgument(
            "times", "one-third-octave levels need uniform sampling (FFT); resample first"
        )
    return dt


# ---- PPV (Eq. 6a / 6b) ---------------------------------------------------------------


def ppv_vertical(v_z: np.ndarray) -> np.ndarray:
    """PPV = max_t |v_z| (paper Eq. 6b) per receiver; ``v_z`` (n_t,) or (n_t, n_r), m/s."""
    a = _velocity(v_z, "v_z", None)
    return np.max(np.abs(a), axis=0)


def ppv_total(v: np.ndarray) -> np.ndarray:
    """PPV_tot = max_t ||v|| (paper Eq. 6a) per receiver; ``v`` (n_t, ..., 3), m/s."""
    a = _velocity(v, "v", 3)
    return np.max(np.sqrt(np.sum(a * a, axis=-1)), axis=0)


# ---- KB weighting and Fast running RMS (DIN 4150-2) ------------------------------------


def kb_gain(f: np.ndarray | float, f0: float = KB_F0) -> np.ndarray:
    """|H_KB(f)| = 1 / sqrt(1 + (f0/f)^2) (DIN 4150-2 KB weighting)."""
    f = np.asarray(f, dtype=np.float64)
    return 1.0 / np.sqrt(1.0 + (f0 / f) ** 2)


def _first_order_lowpass(x: np.ndarray, t: np.ndarray, T: float) -> np.ndarray:
    """z' = (x - z)/T, z(t_0) = 0, exact for x piecewise linear between samples.

    Over one interval h with a = h/T, e = exp(-a)::

        z1 = e z0 + (1 - g) x1 + (g - e) x0,   g = (1 - e)/a
    """
    h = np.diff(t)
    a = h / T
    e = np.exp(-a)
    # (1 - e)/a -> 1 as a -> 0; expm1 keeps it accurate for tiny steps.
    safe = np.where(a > 1e-12, a, 1.0)
    g = np.where(a > 1e-12, -np.expm1(-a) / safe, 1.0 - 0.5 * a)
    c0 = g - e  # coefficient of x0
    c1 = 1.0 - g  # coefficient of x1
    if h.size == 0:
        return np.zeros_like(x)
    if np.max(np.abs(h - h[0])) <= 1e-9 * h[0]:
        # Uniform sampling: the same recursion as an IIR filter, z_{-1} state set so z_0 = 0.
        zi = (-c1[0] * x[0])[None, ...]
        z, _ = lfilter([c1[0], c0[0]], [1.0, -e[0]], x, axis=0, zi=zi)
        z[0] = 0.0
        return z
    shape = (-1,) + (1,) * (x.ndim - 1)
    drive = c0.reshape(shape) * x[:-1] + c1.reshape(shape) * x[1:]
    z = np.empty_like(x)
    z[0] = 0.0
    for k in range(h.size):  # non-uniform sampling: the recursion step by step
        z[k + 1] = e[k] * z[k] + drive[k]
    return z


def kb_weighting(v: np.ndarray, times: np.ndarray | float, f0: float = KB_F0) -> np.ndarray:
    """KB(t): ``v`` (n_t,) or (n_t, n_r) through s/(s + 2 pi f0), from rest (m/s).

    High-pass = input minus its first-order low-pass with T = 1/(2 pi f0).
    """
    a = _velocity(v, "v", None)
    t = _times(times, a.shape[0])
    if not (math.isfinite(f0) and f0 > 0.0):
        raise InvalidArgument("f0", f"corner frequency must be > 0 Hz, got {f0!r}")
    # The filter starts from rest with the input's first value: KB(t0) = v(t0).
    return a - _first_order_lowpass(a, t, 1.0 / (2.0 * math.pi * f0))


def kb_f(
    v: np.ndarray,
    times: np.ndarray | float,
    *,
    tau: float = KB_TAU,
    f0: float | None = KB_F0,
) -> np.ndarray:
    """KB_F(t) (m/s): exponential running RMS (time constant ``tau``) of KB(t).

    ``f0 = None`` skips the KB weighting (the running RMS of v itself).
    The average of KB^2 is the exact solution of m' = (KB^2 - m)/tau, m(t0) = 0,
    with KB^2 piecewise linear between samples.
    """
    a = _velocity(v, "v", None)
    t = _times(times, a.shape[0])
    if not (math.isfinite(tau) and tau > 0.0):
        raise InvalidArgument("tau", f"time constant must be > 0 s, got {tau!r}")
    w = a if f0 is None else kb_weighting(a, t, f0)
    m = _first_order_lowpass(w * w, t, tau)
    return np.sqrt(np.maximum(m, 0.0))


def kb_fmax(
    v: np.ndarray, times: np.ndarray | float, *, tau: float = KB_TAU, f0: float | None = KB_F0
) -> np.ndarray:
    """KB_Fmax = max_t KB_F(t) per receiver (m/s)."""
    return np.max(kb_f(v, times, tau=tau, f0=f0), axis=0)


def kb_f_sine_steady(
    amplitude: float, f: float, *, tau: float = KB_TAU, f0: float | None = KB_F0
) -> tuple[float, float]:
    """(mean-square value, max) of KB_F for the stationary sine A sin(2 pi f t).

    The weighted sine has amplitude A g (g = H_KB(f)); its square
    (A g)^2/2 (1 - cos 2wt) through 1/(1 + s tau) gives the steady state
    (A g)^2/2 (1 - cos(2wt - phi)/sqrt(1 + (2 w tau)^2)), so KB_F oscillates
    around A g/sqrt(2) and peaks at A g/sqrt(2) sqrt(1 + 1/sqrt(1 + (2 w tau)^2)).
    """
    g = 1.0 if f0 is None else float(kb_gain(f, f0))
    rms = amplitude * g / math.sqrt(2.0)
    w = 2.0 * math.pi * f
    return rms, rms * math.sqrt(1.0 + 1.0 / math.sqrt(1.0 + (2.0 * w * tau) ** 2))


# ---- one-third-octave bands (IEC 61260-1, base 10) -----------------------------------


def third_octave_bands(f_lo: float, f_hi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bands whose exact mid frequency lies in [f_lo, f_hi] (Hz).

    Returns (nominal mid frequencies, exact mid frequencies f_m, edges (n, 2)).
    f_m = 1000 * 10^(x/10); edges f_m * 10^(-+1/20) (IEC 61260-1 Eqs. 2, 4, 5).
    """
    if not (math.isfinite(f_lo) and math.isfinite(f_hi) and 0.0 < f_lo <= f_hi):
        raise InvalidArgument("bands", f"need 0 < f_lo <= f_hi, got [{f_lo!r}, {f_hi!r}] Hz")
    x_lo = math.ceil(10.0 * math.log10(f_lo / 1000.0) - 1e-9)
    x_hi = math.floor(10.0 * math.log10(f_hi / 1000.0) + 1e-9)
    x = np.arange(x_lo, x_hi + 1)
    exact = 1000.0 * 10.0 ** (x / 10.0)
    nominal = np.array(
        [_NOMINAL_DECADE[int(k) % 10] * 10.0 ** (3 + int(k) // 10) for k in x], dtype=np.float64
    )
    edges = np.stack([exact * 10.0 ** (-0.05), exact * 10.0 ** 0.05], axis=-1)
    return nominal, exact, edges


@dataclass(frozen=True)
class BandLevels:
    """One-third-octave velocity spectrum of each receiver.

    ``v_rms`` and ``level`` have shape (n_bands, n_r); ``level`` in dB re 1e-9 m/s
    (-inf where a band holds no energy).
    """

    nominal: np.ndarray
    centre: np.ndarray
    edges: np.ndarray
    v_rms: np.ndarray

    @property
    def level(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(self.v_rms / V_REF)


def band_levels(
    v: np.ndarray, times: np.ndarray | float, *, f_lo: float = 1.0, f_hi: float | None = None
) -> BandLevels:
    """One-third-octave band RMS velocities and levels of ``v`` (n_t,) or (n_t, n_r).

    Mean square of the record in band [f1, f2): (1/N^2) sum_k w_k |V_k|^2 over the
    rfft bins with f1 <= k/(N dt) < f2, w_k = 2 except for DC and Nyquist (1).
    ``f_hi`` defaults to the highest band below the Nyquist frequency.
    """
    a = _velocity(v, "v", None)
    n = a.shape[0]
    dt = _uniform_dt(times, n)
    nyq = 0.5 / dt
    top = nyq * 10.0 ** (-0.05) if f_hi is None else float(f_hi)
    if top > nyq * 10.0 ** (-0.05) * (1.0 + 1e-9):
        raise InvalidArgument(
            "f_hi", f"the band at {top:g} Hz reaches above the Nyquist frequency {nyq:g} Hz"
        )
    nominal, exact, edges = third_octave_bands(f_lo, top)
    spec = np.fft.rfft(a, axis=0)
    power = np.abs(spec) ** 2 / float(n) ** 2
    weight = np.full(power.shape[0], 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0  # the Nyquist bin has no mirror
    power *= weight.reshape((-1,) + (1,) * (a.ndim - 1))
    freqs = np.fft.rfftfreq(n, dt)
    ms = np.stack(
        [power[(freqs >= lo) & (freqs < hi)].sum(axis=0) for lo, hi in edges], axis=0
    )
    return BandLevels(nominal, exact, edges, np.sqrt(ms))


# ---- PPV table and CSV ---------------------------------------------------------------


@dataclass(frozen=True)
class PPVTable:
    """Indicators per receiver: distance (m), PPV (6b), PPV_tot (6a), KB_Fmax (m/s)."""

    distance: np.ndarray
    ppv_z: np.ndarray
    ppv_tot: np.ndarray
    kb_fmax: np.ndarray

    COLUMNS = ("distance_m", "ppv_z_m_per_s", "ppv_tot_m_per_s", "kb_fmax_m_per_s")

    def rows(self) -> list[tuple[float, float, float, float]]:
        return [
            (float(d), float(a), float(b), float(c))
            for d, a, b, c in zip(self.distance, self.ppv_z, self.ppv_tot, self.kb_fmax,
                                  strict=True)
        ]


def ppv_table(
    distance: Sequence[float] | np.ndarray, v: np.ndarray, times: np.ndarray | float
) -> PPVTable:
    """All indicators from receiver velocities ``v`` (n_t, n_r, 3) at ``distance`` (n_r,)."""
    a = _velocity(v, "v", 3)
    if a.ndim != 3:
        raise InvalidArgument("v", f"must have shape (n_t, n_r, 3), got {a.shape}")
    d = np.asarray(distance, dtype=np.float64)
    if d.shape != (a.shape[1],):
        raise InvalidArgument(
            "distance", f"needs one distance per receiver ({a.shape[1]}), got shape {d.shape}"
        )
    return PPVTable(d, ppv_vertical(a[..., 2]), ppv_total(a), kb_fmax(a[..., 2], times))


_PPV_HEADER = (
    "# railcosim PPV vs distance from the track centre line; paper Eq. 6b (ppv_z = max|v_z|), "
    "Eq. 6a (ppv_tot = max||v||), DIN 4150-2 KB_Fmax of v_z (f0 = 5.6 Hz, tau = 0.125 s); "
    "SI units; an empty cell: not defined (no samples)"
)


def write_ppv_csv(path: str | Path, table: PPVTable) -> Path:
    """Write ``table`` as CSV (a comment line, a header row, one row per receiver).

    Floats are written with repr(), which round-trips float64 exactly.
    """
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as fh:
        fh.write(_PPV_HEADER + "\n")
        w = csv.writer(fh)
        w.writerow(PPVTable.COLUMNS)
        for row in table.rows():
            w.writerow([_cell(x) for x in row])
    return p


def _data_rows(path: str | Path) -> tuple[list[str], list[list[str]]]:
    text = Path(path).read_text(encoding="utf-8")
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    if not rows:
        raise InvalidArgument(str(path), "no header row")
    return rows[0], rows[1:]


def read_ppv_csv(path: str | Path) -> PPVTable:
    """Read a file written by :func:`write_ppv_csv`."""
    header, rows = _data_rows(path)
    if tuple(header) != PPVTable.COLUMNS:
        raise InvalidArgument(str(path), f"header {header} is not {list(PPVTable.COLUMNS)}")
    cols = np.array([[float(x) if x else np.nan for x in r] for r in rows],
                    dtype=np.float64).reshape(-1, 4)
    return PPVTable(cols[:, 0].copy(), cols[:, 1].copy(), cols[:, 2].copy(), cols[:, 3].copy())


def write_bands_csv(path: str | Path, bands: BandLevels, names: Sequence[str]) -> Path:
    """One row per band: nominal and exact mid frequency (Hz), then L_v (dB re 1e-9 m/s)
    per receiver (columns named ``names``)."""
    lv = np.asarray(bands.level).reshape(len(bands.centre), -1)
    if lv.shape[1] != len(names):
        raise InvalidArgument("names", f"need {lv.shape[1]} receiver names, got {len(names)}")
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as fh:
        fh.write("# railcosim one-third-octave velocity levels L_v = 20 log10(v_rms / 1e-9 m/s), "
                 "dB; IEC 61260-1 base-10 bands (ideal FFT band sums); an empty cell: no "
                 "energy in that band (the level is -infinity)\n")
        w = csv.writer(fh)
        w.writerow(["nominal_hz", "centre_hz", *names])
        for i in range(len(bands.centre)):
            w.writerow([repr(float(bands.nominal[i])), repr(float(bands.centre[i])),
                        *(_cell(x) for x in lv[i])])
    return p


def _cell(x: float) -> str:
    """A CSV cell every spreadsheet and parser reads: repr() (exact), "" when not finite."""
    x = float(x)
    return repr(x) if np.isfinite(x) else ""


def read_bands_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """(nominal, centre, receiver names, levels (n_bands, n_r)) from :func:`write_bands_csv`."""
    header, rows = _data_rows(path)
    if header[:2] != ["nominal_hz", "centre_hz"]:
        raise InvalidArgument(str(path), f"header {header[:2]} is not ['nominal_hz', 'centre_hz']")
    a = np.array([[float(x) if x else -np.inf for x in r] for r in rows],
                 dtype=np.float64).reshape(-1, len(header))
    return a[:, 0].copy(), a[:, 1].copy(), header[2:], a[:, 2:].copy()
