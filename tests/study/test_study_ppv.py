"""Vibration indicators (railway/ppv.py) against closed-form references.

* PPV (paper Eq. 6a/6b) of sines of known amplitude;
* the KB weighting's gain against |s/(s + w0)| = 1/sqrt(1 + (f0/f)^2);
* KB_F of a constant (exact: A sqrt(1 - exp(-t/tau))) and of a stationary sine
  (mean square (A g)^2/2 and peak from the analytic steady state);
* one-third-octave bands: IEC 61260-1 nominal centres, a pure tone in the
  right band at the right level, Parseval's identity for the band sums;
* CSV round trips and typed errors for bad input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument
from railcosim.railway import ppv

FS = 2000.0  # Hz: sampling of the synthetic records (the soil's receivers sample faster)


def _t(duration: float, fs: float = FS) -> np.ndarray:
    return np.arange(round(duration * fs) + 1) / fs


# ---- PPV -----------------------------------------------------------------------------


def test_ppv_of_sines_is_their_amplitude():
    t = _t(1.0)
    amps = np.array([1e-3, 2.5e-4, 7e-6])
    # 10 Hz sampled at 2 kHz: the peaks (t = 0.025 + k/10 s) are samples, so max|v_z| = A
    # to rounding; the sin/cos pair has |v| = A at every sample.
    vz = amps[None, :] * np.sin(2 * np.pi * 10.0 * t)[:, None]
    np.testing.assert_allclose(ppv.ppv_vertical(vz), amps, rtol=1e-12)
    v = np.zeros((t.size, 3, 3))
    v[..., 0] = amps * np.cos(2 * np.pi * 7.0 * t)[:, None]
    v[..., 1] = amps * np.sin(2 * np.pi * 7.0 * t)[:, None]
    np.testing.assert_allclose(ppv.ppv_total(v), amps, rtol=1e-12)
    # Eq. 6b <= Eq. 6a always; here v_z = 0 so 6b is 0.
    np.testing.assert_array_equal(ppv.ppv_vertical(v[..., 2]), 0.0)


def test_ppv_total_of_3d_vector():
    v = np.array([[[3.0, 4.0, 12.0]], [[-1.0, 0.0, 2.0]]])  # |v| = 13 at the first sample
    assert ppv.ppv_total(v)[0] == pytest.approx(13.0, rel=1e-15)
    assert ppv.ppv_vertical(v[..., 2])[0] == 12.0


def test_ppv_table_columns():
    t = _t(2.0)
    d = np.array([0.0, 5.0, 10.0])
    amps = np.array([1e-3, 3e-4, 1e-4])
    v = np.zeros((t.size, 3, 3))
    v[..., 2] = amps * np.sin(2 * np.pi * 20.0 * t)[:, None]
    v[..., 0] = 0.5 * amps * np.sin(2 * np.pi * 20.0 * t)[:, None]
    tab = ppv.ppv_table(d, v, t)
    np.testing.assert_array_equal(tab.distance, d)
    np.testing.assert_allclose(tab.ppv_z, amps, rtol=1e-12)
    np.testing.assert_allclose(tab.ppv_tot, amps * math.sqrt(1.25), rtol=1e-12)
    _, peak = ppv.kb_f_sine_steady(1.0, 20.0)
    # Settled after 2 s (16 tau). 1e-4: the peak of the 40 Hz ripple of KB_F is sampled at
    # 2 kHz (measured error 2e-5); the FOH discretisation itself is below 1e-7.
    np.testing.assert_allclose(tab.kb_fmax, amps * peak, rtol=1e-4)


# ---- KB weighting and KB_F -----------------------------------------------------------


@pytest.mark.parametrize("f", [2.0, 5.6, 20.0, 80.0])
def test_kb_weighting_gain(f):
    t = _t(3.0)
    kb = ppv.kb_weighting(np.sin(2 * np.pi * f * t), t)
    settled = kb[t > 2.0]  # transient exp(-2 pi f0 t) < 1e-30 by then
    # Amplitude from a least-squares sine fit (no sampled-peak error) vs |H_KB(f)|.
    A = np.column_stack([np.sin(2 * np.pi * f * t[t > 2.0]), np.cos(2 * np.pi * f * t[t > 2.0])])
    coef, *_ = np.linalg.lstsq(A, settled, rcond=None)
    # 1e-6: the FOH-exact recursion differs from the continuous filter by O((w h)^2)
    # terms that are small here (measured <= 5e-8 at 80 Hz sampled at 2 kHz).
    assert math.hypot(*coef) == pytest.approx(float(ppv.kb_gain(f)), rel=1e-6)


def test_fast_running_rms_of_constant_is_exact():
    t = _t(1.0)
    out = ppv.kb_f(np.full(t.size, 2e-3), t, f0=None)
    # m' = (v^2 - m)/tau from rest: KB_F = A sqrt(1 - exp(-t/tau)); the FOH recursion is exact.
    np.testing.assert_allclose(out, 2e-3 * np.sqrt(-np.expm1(-t / ppv.KB_TAU)), rtol=1e-12,
                               atol=1e-18)


@pytest.mark.parametrize("f", [8.0, 40.0])
@pytest.mark.parametrize("weighted", [True, False])
def test_kb_f_of_stationary_sine(f, weighted):
    A = 3e-3
    t = _t(4.0)
    f0 = ppv.KB_F0 if weighted else None
    out = ppv.kb_f(A * np.sin(2 * np.pi * f * t), t, f0=f0)
    rms, peak = ppv.kb_f_sine_steady(A, f, f0=f0)
    g = float(ppv.kb_gain(f)) if weighted else 1.0
    assert rms == pytest.approx(A * g / math.sqrt(2.0), rel=1e-15)
    # Settled: 3 s = 24 tau after the start. The mean square over whole periods of the
    # ripple (frequency 2f) is (A g)^2/2: tolerance 1e-6 (FOH discretisation, measured
    # <= 2e-8). The peak is the analytic steady-state peak: tolerance 5e-4, since the
    # ripple's crest is sampled (25 samples per ripple period at 40 Hz; measured 8e-5).
    late = t >= 3.0
    per = round(FS / (2 * f))
    n = (late.sum() // per) * per
    ms = np.mean(out[late][:n] ** 2)
    assert ms == pytest.approx(rms**2, rel=1e-6)
    assert out[late].max() == pytest.approx(peak, rel=5e-4)
    # The start (from rest) never overshoots the steady peak.
    assert float(ppv.kb_fmax(A * np.sin(2 * np.pi * f * t), t, f0=f0)) <= peak * (1 + 5e-4)


def test_non_uniform_sampling_matches_uniform():
    rng = np.random.default_rng(3)
    t_u = _t(2.0, 4000.0)
    t_n = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0.0, 2.0, t_u.size - 2)]))

    def sig(t):
        return np.sin(2 * np.pi * 12.0 * t) + 0.3 * np.sin(2 * np.pi * 3.0 * t)

    a = ppv.kb_f(sig(t_u), t_u)
    b = ppv.kb_f(sig(t_n), t_n)
    # Both solve the same ODE for the same input (the loop vs the IIR path); only the
    # FOH interpolation between samples differs (measured 6e-6); tolerance 1e-4.
    assert b[-1] == pytest.approx(a[-1], rel=1e-4)
    assert b.max() == pytest.approx(a.max(), rel=1e-4)


# ---- one-third-octave bands ----------------------------------------------------------


def test_band_centres_are_iec_61260():
    nominal, exact, edges = ppv.third_octave_bands(1.0, 100.0)
    np.testing.assert_array_equal(
        nominal,
        [1, 1.25, 1.6, 2, 2.5, 3.15, 4, 5, 6.3, 8, 10, 12.5, 16, 20, 25, 31.5, 40, 50, 63, 80, 100],
    )
    x = np.arange(-30, -9)
    np.testing.assert_allclose(exact, 1000.0 * 10.0 ** (x / 10.0), rtol=1e-14)
    np.testing.assert_allclose(edges[1:, 0], edges[:-1, 1], rtol=1e-14)  # contiguous
    np.testing.assert_allclose(edges[:, 1] / edges[:, 0], 10.0**0.1, rtol=1e-14)
    # Every nominal value is within 2 % of the exact one (IEC 61260-1 Annex E rounding).
    np.testing.assert_allclose(nominal, exact, rtol=0.02)


def test_pure_tone_lands_in_its_band_with_its_level():
    fs, dur = 1000.0, 4.0
    t = np.arange(round(fs * dur)) / fs  # periodic record: the tone is one FFT bin
    A, f = 2e-4, 31.0  # 31 Hz: band 31.5 Hz (28.18 .. 35.48 Hz)
    bl = ppv.band_levels(A * np.sin(2 * np.pi * f * t + 0.4), t, f_lo=1.0)
    k = int(np.argmax(bl.level))
    assert bl.nominal[k] == 31.5
    assert bl.edges[k, 0] <= f < bl.edges[k, 1]
    expected = 20 * math.log10(A / math.sqrt(2) / ppv.V_REF)
    assert bl.level[k] == pytest.approx(expected, abs=1e-9)
    others = np.delete(bl.v_rms, k)
    assert np.all(others < 1e-12 * bl.v_rms[k])  # nothing leaks from a whole-bin tone


def test_non_periodic_tone_level_within_leakage():
    fs = 1000.0
    t = np.arange(2000) / fs
    A, f = 1e-3, 44.3  # not a bin frequency; band 40 Hz (35.48 .. 44.67 Hz)
    bl = ppv.band_levels(A * np.sin(2 * np.pi * f * t), t)
    k = int(np.argmax(bl.level))
    assert bl.nominal[k] == 40.0
    # Rectangular-window leakage: the 0.37 Hz gap to the upper edge is 0.74 bins, so part
    # of the power falls in the 50 Hz band; the sum of the two bands keeps it all
    # but for the far sidelobes (< 1 %).
    two = math.sqrt(bl.v_rms[k] ** 2 + bl.v_rms[k + 1] ** 2)
    assert two == pytest.approx(A / math.sqrt(2), rel=1e-2)


def test_parseval_band_sums():
    rng = np.random.default_rng(7)
    fs, n = 1024.0, 4096
    t = np.arange(n) / fs
    _, _, edges = ppv.third_octave_bands(2.0, 400.0)
    freqs = np.fft.rfftfreq(n, 1 / fs)
    inside = (freqs >= edges[0, 0]) & (freqs < edges[-1, 1])
    spec = (rng.normal(size=freqs.size) + 1j * rng.normal(size=freqs.size)) * inside
    x = np.fft.irfft(spec, n)  # white noise band-limited to the covered range
    bl = ppv.band_levels(np.column_stack([x, 2 * x]), t, f_lo=2.0, f_hi=400.0)
    # Sum over bands of the band mean squares = time-domain mean square (rounding only).
    np.testing.assert_allclose(np.sum(bl.v_rms**2, axis=0), [np.mean(x**2), 4 * np.mean(x**2)],
                               rtol=1e-12)
    assert np.all(np.isfinite(bl.level))


# ---- CSV -------------------------------------------------------------------------------


def test_ppv_csv_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    tab = ppv.PPVTable(np.linspace(0, 20, 5), rng.random(5) / 3, rng.random(5) / 7,
                       rng.random(5) * 1e-9)
    back = ppv.read_ppv_csv(ppv.write_ppv_csv(tmp_path / "ppv.csv", tab))
    for name in ("distance", "ppv_z", "ppv_tot", "kb_fmax"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tab, name))  # bit-exact


def test_bands_csv_round_trip(tmp_path):
    t = np.arange(2048) / 1024.0
    v = np.column_stack([np.sin(2 * np.pi * 50 * t), 1e-3 * np.sin(2 * np.pi * 10 * t)])
    bl = ppv.band_levels(v, t, f_lo=4.0, f_hi=200.0)
    nom, cen, names, lv = ppv.read_bands_csv(
        ppv.write_bands_csv(tmp_path / "b.csv", bl, ["near", "far"])
    )
    assert names == ["near", "far"]
    np.testing.assert_array_equal(nom, bl.nominal)
    np.testing.assert_array_equal(cen, bl.centre)
    np.testing.assert_array_equal(lv, bl.level)  # -inf round-trips too
    # ... as an empty cell, which spreadsheets and csv readers take: no "-inf" text.
    bl = ppv.band_levels(np.column_stack([v[:, 0], 0.0 * t]), t, f_lo=4.0, f_hi=200.0)
    nom, cen, names, lv = ppv.read_bands_csv(
        ppv.write_bands_csv(tmp_path / "b.csv", bl, ["near", "still"]))
    np.testing.assert_array_equal(lv, bl.level)
    text = (tmp_path / "b.csv").read_text()
    assert "an empty cell: no energy in that band" in text.splitlines()[0]
    import csv

    rows = list(csv.reader(ln for ln in text.splitlines() if not ln.startswith("#")))
    assert np.isneginf(bl.level).any() and not any("inf" in c.lower() for r in rows for c in r)
    empty = [r for r in rows[1:] if "" in r]
    assert len(empty) == int(np.isneginf(bl.level).any(axis=-1).sum())


def test_read_ppv_csv_refuses_other_files(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(InvalidArgument, match="header"):
        ppv.read_ppv_csv(p)


# ---- bad input ---------------------------------------------------------------------------


def test_bad_inputs_are_named():
    t = _t(0.1)
    with pytest.raises(InvalidArgument, match=r"^v: must have shape \(n_t, \.\.\., 3\)"):
        ppv.ppv_total(np.zeros((t.size, 2)))
    with pytest.raises(InvalidArgument, match="non-finite"):
        ppv.ppv_vertical(np.array([0.0, np.nan]))
    with pytest.raises(InvalidArgument, match=r"^times: must be strictly increasing"):
        ppv.kb_f(np.zeros(3), np.array([0.0, 0.2, 0.1]))
    with pytest.raises(InvalidArgument, match=r"^times: must have shape"):
        ppv.kb_f(np.zeros(3), np.array([0.0, 0.1]))
    with pytest.raises(InvalidArgument, match=r"^dt:"):
        ppv.kb_f(np.zeros(3), -1.0)
    with pytest.raises(InvalidArgument, match="uniform sampling"):
        ppv.band_levels(np.zeros(4), np.array([0.0, 0.1, 0.3, 0.4]))
    with pytest.raises(InvalidArgument, match=r"^f_hi: .*Nyquist"):
        ppv.band_levels(np.zeros(100), 1e-3, f_hi=600.0)
    with pytest.raises(InvalidArgument, match=r"^distance:"):
        ppv.ppv_table([0.0], np.zeros((5, 2, 3)), 1e-3)
