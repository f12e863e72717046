"""Rail unevenness from a PSD and local defects (vehicle_server/unevenness.py, defects.py,
profile.py): the generated profile against its target PSD (Welch), its rms against the
PSD's integral, reproducibility from the seed, the joint dip's exact shape, every bad
input refused by name (solver and scenario), and the contact force's growth with the
roughness class and the speed on a rigid ground."""

from __future__ import annotations

import math

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.solver import CouplingSpec
from railcosim.railway.scenario import ScenarioError, parse_scenario
from railcosim.vehicle_server.defects import defect_value
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.parameters import (
    DefectParams,
    UnevennessParams,
    VehicleParams,
)
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver
from railcosim.vehicle_server.unevenness import Unevenness, band_integral, psd
from scipy.integrate import quad
from scipy.signal import welch
from vehicle_helpers import SHORT, make_solver, merged

#: The CI track: rail from x = -10.8 to 10.8 m.
CI = {"sleeper": {"n_start": 8, "n_coupling": 21, "n_end": 8}}


def _params(spectrum: str = "iso8608", klass: str | int = "C", seed: int = 1,
            lmin: float = 1.0, lmax: float = 20.0, dx: float | None = None) -> UnevennessParams:
    m = {"spectrum": spectrum, "class": klass, "seed": seed, "wavelength_min": lmin,
         "wavelength_max": lmax}
    if dx is not None:
        m["dx"] = dx
    return UnevennessParams.from_mapping(m)


# ---- the spectrum ------------------------------------------------------------------------


@pytest.mark.parametrize(("spectrum", "klass"), [("iso8608", "A"), ("iso8608", "H"),
                                                 ("fra", 1), ("fra", 6)])
def test_band_integral_is_the_integral_of_the_psd(spectrum, klass):
    """The closed-form cell integrals against adaptive quadrature (1e-9 relative)."""
    for lo, hi in ((0.02, 0.05), (0.1, 0.3), (0.5, 2.0)):
        ref, _ = quad(lambda n: float(psd(spectrum, klass, np.array([n]))[0]), lo, hi,
                      epsabs=0.0, epsrel=1e-12)
        assert float(band_integral(spectrum, klass, lo, hi)) == pytest.approx(ref, rel=1e-9)


def test_psd_tables():
    """ISO 8608: Phi(n0 = 0.1) = 16e-6 m^3 for A, times 4 per class, slope -2; FRA class 4
    at Omega = 1 rad/m: k A_v Omega_c^2 / ((1 + Omega_c^2) 1) in m^2/(rad/m), times 2 pi."""
    assert psd("iso8608", "A", np.array([0.1]))[0] == pytest.approx(16e-6, rel=1e-15)
    assert psd("iso8608", "H", np.array([0.1]))[0] == pytest.approx(16e-6 * 4**7, rel=1e-15)
    assert psd("iso8608", "B", np.array([0.2]))[0] == pytest.approx(64e-6 / 4, rel=1e-15)
    om_c = 0.8245
    s = 0.25 * 0.5376e-4 * om_c**2 / ((1.0 + om_c**2) * 1.0)
    assert psd("fra", 4, np.array([1.0 / (2 * math.pi)]))[0] == pytest.approx(
        2 * math.pi * s, rel=1e-12)


# ---- one realisation ---------------------------------------------------------------------


def _octaves(lo: float, hi: float) -> list[tuple[float, float]]:
    out, a = [], lo
    while a * 2.0 <= hi * (1 + 1e-12):
        out.append((a, a * 2.0))
        a *= 2.0
    return out


@pytest.mark.parametrize(("spectrum", "klass"), [("iso8608", "C"), ("fra", 4)])
def test_welch_psd_matches_the_target_in_the_band(spectrum, klass):
    """Welch's estimate (Hann, 8 segments, 50 % overlap) over a full period, averaged over
    octave bands and 4 seeds, against the target's integral over each octave: within 8 %.
    The amplitudes are deterministic and only the phases random, so the estimate's scatter
    comes from the segments' leakage and phase mixing alone: some 4 % on one seed, 2 % on
    the mean of 4 (8 % is 4 of those); a factor-2 error (a one-sided/two-sided mix-up) or
    a slope off by 0.5 (a factor 1.4 across an octave) fails."""
    lmin, lmax = 1.0, 16.0
    band_lo, band_hi = 1.0 / lmax, 1.0 / lmin
    # octaves one Welch resolution cell inside the band edges (the window's leakage)
    cells = {}
    for seed in range(4):
        u = Unevenness.generate(_params(spectrum, klass, seed, lmin, lmax), 0.0, 1000.0)
        nperseg = u.x.shape[0] // 4
        f, p = welch(u.r, fs=1.0 / u.params.dx, window="hann", nperseg=nperseg,
                     noverlap=nperseg // 2, detrend=False, scaling="density")
        df = f[1] - f[0]
        for a, b in _octaves(band_lo * 1.25, band_hi * 0.95):
            sel = (f >= a) & (f < b)
            got = np.sum(p[sel]) * df
            want = float(band_integral(spectrum, klass, f[sel][0] - df / 2, f[sel][-1] + df / 2))
            cells.setdefault((a, b), []).append(got / want)
    ratios = {k: float(np.mean(v)) for k, v in cells.items()}
    assert len(ratios) >= 3
    for (a, b), ratio in ratios.items():
        assert abs(ratio - 1.0) < 0.08, (a, b, ratio)


@pytest.mark.parametrize(("spectrum", "klass"), [("iso8608", "C"), ("fra", 4)])
def test_no_power_outside_the_band(spectrum, klass):
    """The periodogram of one full period (no leakage: the grid is one period): power in
    the bins outside the band below 1e-24 of the total (rounding only)."""
    u = Unevenness.generate(_params(spectrum, klass, 3, 0.8, 12.0), -10.0, 200.0)
    c = np.abs(np.fft.rfft(u.r)) ** 2
    n = np.arange(c.shape[0]) / u.period
    outside = (n < 1.0 / 12.0 - 0.5 / u.period) | (n > 1.0 / 0.8 + 0.5 / u.period)
    assert np.sum(c[outside]) < 1e-24 * np.sum(c)
    assert np.sum(c[~outside]) > 0.0


@pytest.mark.parametrize(("spectrum", "klass"), [("iso8608", "C"), ("fra", 2)])
def test_rms_is_the_integral_of_the_psd(spectrum, klass):
    """Over a full period the mean square is sum a_k^2 / 2 = the integral of Phi over the
    band (Parseval; 1e-10 relative, rounding). On the rail alone (a part of the period)
    one seed's rms is off the target by up to 30 % (the 80 m here hold 4 of the longest
    wavelengths); the root of the 16 seeds' mean square within 10 % (3 times its own
    scatter)."""
    lmin, lmax = 1.0, 20.0
    target = math.sqrt(float(band_integral(spectrum, klass, 1.0 / lmax, 1.0 / lmin)))
    u = Unevenness.generate(_params(spectrum, klass, 5, lmin, lmax), 0.0, 80.0)
    assert u.target_rms() == pytest.approx(target, rel=1e-14)
    assert math.sqrt(np.mean(u.r**2)) == pytest.approx(target, rel=1e-10)
    assert np.sum(u.amplitudes**2) / 2 == pytest.approx(target**2, rel=1e-12)
    ms = [Unevenness.generate(_params(spectrum, klass, s, lmin, lmax), 0.0, 80.0).info(80.0)
          ["rms"] ** 2 for s in range(16)]
    assert math.sqrt(np.mean(ms)) == pytest.approx(target, rel=0.10)


def test_same_seed_same_samples_other_seed_other():
    a = Unevenness.generate(_params(seed=11), -5.0, 5.0)
    b = Unevenness.generate(_params(seed=11), -5.0, 5.0)
    c = Unevenness.generate(_params(seed=12), -5.0, 5.0)
    assert np.array_equal(a.r, b.r) and np.array_equal(a.x, b.x)
    assert a.x.shape == c.x.shape
    assert np.max(np.abs(a.r - c.r)) > 0.5 * np.std(a.r)
    # the documented draw: the phases are PCG64(seed).uniform(0, 2 pi, K), in increasing k
    phases = np.random.Generator(np.random.PCG64(11)).uniform(0, 2 * np.pi, a.phases.size)
    assert np.array_equal(a.phases, phases)


def test_grid_samples_are_the_sum_of_cosines():
    """The inverse FFT on the grid against the direct sum (1e-12 of the rms), and the
    direct sum between grid points differs from the grid (it is another point)."""
    u = Unevenness.generate(_params("fra", 3, 4, 2.0, 25.0), -3.0, 40.0)
    direct = u.evaluate(u.x)
    assert np.max(np.abs(direct - u.r)) < 1e-12 * np.std(u.r)
    assert u.x[1] - u.x[0] == pytest.approx(u.params.dx, rel=1e-12)
    assert u.params.dx == 2.0 / 8  # the default dx


def test_spline_follows_the_unevenness_between_samples():
    """The wheel's r(x) (the spline through the samples) against the exact sum of cosines
    midway between samples: within 2 % of the rms (the spline's error bound at 8 samples
    a shortest wavelength is 0.3 % of that wavelength's amplitude)."""
    model = VehicleModel.from_mapping(merged(SHORT, {"unevenness": {
        "spectrum": "iso8608", "class": "B", "seed": 9, "wavelength_min": 1.0,
        "wavelength_max": 8.0}}))
    u = model.unevenness
    lo, hi = model.params.rail_extent
    mid = u.x[(u.x >= lo) & (u.x < hi - u.params.dx)] + 0.5 * u.params.dx
    spline = np.array([model.rail_profile(v) for v in mid])
    assert np.max(np.abs(spline - u.evaluate(mid))) < 0.02 * u.target_rms()


# ---- defects -----------------------------------------------------------------------------


def test_joint_dip_shape_and_depth():
    d = DefectParams(kind="joint_dip", x=1.5, depth=2e-3, length=0.4)
    x = np.array([1.5, 1.3, 1.7, 1.2, 1.8, 1.4, 1.6, 1.5 + 0.1 / 3])
    r = defect_value(d, x)
    assert r[0] == -2e-3
    assert r[1] == pytest.approx(0.0, abs=1e-20) and r[2] == pytest.approx(0.0, abs=1e-20)
    assert r[3] == 0.0 and r[4] == 0.0
    assert r[5] == pytest.approx(-1e-3, rel=1e-12) and r[6] == pytest.approx(-1e-3, rel=1e-12)
    want = -1e-3 * (1 + math.cos(2 * math.pi * (0.1 / 3) / 0.4))
    assert r[7] == pytest.approx(want, rel=1e-14)


def test_wheel_sees_the_dip_superposed_on_the_profile():
    """The rail the wheel sees: explicit profile + dip, exact at the centre (a knot). The
    spline through the dip's 32 samples a length h = length / 32: inside (|x - x_d| <
    0.4 length) within 1e-4 of the depth (the smooth-function bound 5/384 h^4 r^(4) is
    2e-5 of it, plus the decaying ringing of the ends); at the ends the curvature jumps
    by depth/2 (2 pi / length)^2, which a cubic spline follows to h^2 / 8 times the jump,
    2.4e-3 of the depth: the tolerance over the whole dip."""
    explicit = {"x": [-4.8, 4.8], "r": [1e-4, 1e-4]}
    dip = {"kind": "joint_dip", "x": 0.3, "depth": 1e-3, "length": 0.5}
    model = VehicleModel.from_mapping(merged(SHORT, {"profile": explicit, "defects": [dip]}))
    d = model.params.defects[0]
    x = np.linspace(-1.0, 1.5, 2001)
    got = np.array([model.rail_profile(v) for v in x])
    want = 1e-4 + defect_value(d, x)
    err = np.abs(got - want)
    assert np.max(err) < 2.4e-3 * 1e-3
    assert np.max(err[np.abs(x - 0.3) < 0.4 * 0.5]) < 1e-4 * 1e-3
    assert model.rail_profile(0.3) == pytest.approx(1e-4 - 1e-3, abs=1e-12)


def test_no_unevenness_keeps_the_explicit_profile_as_given():
    explicit = {"x": [-4.8, 0.0, 2.0, 4.8], "r": [0.0, 1e-4, -1e-4, 0.0]}
    model = VehicleModel.from_mapping(merged(SHORT, {"profile": explicit}))
    assert model.profile_samples is model.params.profile
    assert model.unevenness is None
    assert VehicleModel.from_mapping(SHORT).profile[0].shape == (0,)


# ---- outputs and info --------------------------------------------------------------------


def test_profile_under_wheel_output_and_configure_info():
    m = merged(SHORT, {"unevenness": {"spectrum": "fra", "class": 5, "seed": 3,
                                      "wavelength_min": 2.0, "wavelength_max": 20.0},
                       "defects": [{"kind": "joint_dip", "x": 0.0, "depth": 1e-3,
                                    "length": 0.6}]})
    s, res = make_solver(m, ground=False)
    info = res.info["rail_profile"]
    u = info["unevenness"]
    assert (u["spectrum"], u["class"], u["seed"]) == ("fra", 5, 3)
    assert (u["wavelength_min"], u["wavelength_max"], u["dx"]) == (2.0, 20.0, 0.25)
    model = s.model
    _, hi = model.params.rail_extent
    assert u["rms"] == pytest.approx(float(np.sqrt(np.mean(
        model.unevenness.r[model.unevenness.x <= hi] ** 2))), rel=1e-15)
    assert u["rms"] > 0.0 and u["rms_target"] > 0.0
    assert info["defects"] == [{"kind": "joint_dip", "x": 0.0, "depth": 1e-3, "length": 0.6}]
    H = 1e-3
    for k in range(5):
        out = s.step(k * H, H, {}).outputs
        x = out["wheel_position"][0]
        assert out["rail_profile_under_wheel"][0] == model.rail_profile(x)
        assert out["rail_profile_under_wheel"][0] != 0.0


def test_smooth_rail_profile_output_is_zero():
    s, res = make_solver(SHORT, ground=False)
    assert s.step(0.0, 1e-3, {}).outputs["rail_profile_under_wheel"][0] == 0.0
    assert "unevenness" not in res.info["rail_profile"]


# ---- bad input ---------------------------------------------------------------------------

GOOD = {"spectrum": "iso8608", "class": "B", "seed": 1, "wavelength_min": 1.0,
        "wavelength_max": 10.0}


@pytest.mark.parametrize(("change", "field", "match"), [
    ({"spectrum": "pink"}, "model.unevenness.spectrum", "must be one of"),
    ({"class": "Z"}, "model.unevenness.class", "ISO 8608 class"),
    ({"class": 3}, "model.unevenness.class", "ISO 8608 class"),
    ({"spectrum": "fra", "class": 7}, "model.unevenness.class", "FRA track class"),
    ({"spectrum": "fra", "class": 0}, "model.unevenness.class", "FRA track class"),
    ({"spectrum": "fra", "class": "A"}, "model.unevenness.class", "FRA track class"),
    ({"class": True}, "model.unevenness.class", "must be a string"),
    ({"wavelength_min": 10.0}, "model.unevenness.wavelength_max", "> wavelength_min"),
    ({"wavelength_max": 0.5}, "model.unevenness.wavelength_max", "> wavelength_min"),
    ({"wavelength_min": -1.0}, "model.unevenness.wavelength_min", "> 0"),
    ({"dx": 0.2}, "model.unevenness.dx", "too coarse for wavelength_min"),
    ({"dx": 0.0}, "model.unevenness.dx", "> 0"),
    ({"dx": 1e-9}, "model.unevenness.dx", "samples"),
    ({"seed": -1}, "model.unevenness.seed", "integer in"),
    ({"seed": 1.5}, "model.unevenness.seed", "integer"),
    ({"sed": 1}, "model.unevenness.sed", "unknown parameter"),
    ({"seed": None}, "model.unevenness.seed", "integer"),
])
def test_bad_unevenness_refused_by_name(change, field, match):
    with pytest.raises(InvalidArgument) as info:
        VehicleParams.from_mapping(merged(SHORT, {"unevenness": {**GOOD, **change}}))
    assert info.value.field == field, info.value
    assert match in str(info.value)


def test_missing_unevenness_key_refused_by_name():
    bad = {k: v for k, v in GOOD.items() if k != "seed"}
    with pytest.raises(InvalidArgument) as info:
        VehicleParams.from_mapping({"unevenness": bad})
    assert info.value.field == "model.unevenness.seed"


DIP = {"kind": "joint_dip", "x": 0.0, "depth": 1e-3, "length": 0.5}


@pytest.mark.parametrize(("change", "field", "match"), [
    ({"kind": "squat"}, "model.defects[1].kind", "must be one of"),
    ({"depth": -1e-3}, "model.defects[1].depth", "> 0"),
    ({"length": 0.0}, "model.defects[1].length", "> 0"),
    ({"x": 4.7}, "model.defects[1].x", "must lie on the rail"),
    ({"x": -4.6}, "model.defects[1].x", "must lie on the rail"),
    ({"x": "0"}, "model.defects[1].x", "must be a number"),
    ({"width": 1.0}, "model.defects[1].width", "unknown parameter"),
])
def test_bad_defect_refused_by_name(change, field, match):
    with pytest.raises(InvalidArgument) as info:
        VehicleParams.from_mapping(merged(SHORT, {"defects": [DIP, {**DIP, **change}]}))
    assert info.value.field == field, info.value
    assert match in str(info.value)


def test_defects_must_be_a_list():
    with pytest.raises(InvalidArgument) as info:
        VehicleParams.from_mapping({"defects": DIP})
    assert info.value.field == "model.defects"


def test_parameters_round_trip():
    p = VehicleParams.from_mapping(merged(SHORT, {"unevenness": GOOD, "defects": [DIP]}))
    assert VehicleParams.from_mapping(p.to_mapping()) == p


# ---- the scenario ------------------------------------------------------------------------

SCENARIO = """\
[run]
coupling = "x-t"
scheme = "gauss-seidel"
order = 0
macro_step = 1e-3
t_end = 0.24

[vehicle.sleeper]
n_start = 8
n_coupling = 21
n_end = 8

[vehicle.unevenness]
spectrum = "fra"
class = 4
seed = 1
wavelength_min = 3.0
wavelength_max = 30.0

[[vehicle.defects]]
kind = "joint_dip"
x = 2.4
depth = 5e-4
length = 0.6

[soil]
material = "soft"
[soil.mesh]
element_size = 0.6
margin_x = 3.0
half_width = 8.0
depth = 5.0

[outputs]
results = "r/{name}.h5"
receiver_distances = [0.0, 1.2, 2.4]
"""


def _line(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith(needle))


def test_scenario_with_unevenness_parses():
    sc = parse_scenario(SCENARIO, source="ok.toml")
    assert sc.vehicle.unevenness.klass == 4 and sc.vehicle.defects[0].x == 2.4


@pytest.mark.parametrize(("old", "new", "key", "match"), [
    ("seed = 1", "sede = 1", "vehicle.unevenness.sede", "unknown parameter"),
    ("class = 4", "class = 9", "vehicle.unevenness.class", "FRA track class"),
    ("wavelength_min = 3.0", "wavelength_min = 30.0", "vehicle.unevenness.wavelength_max",
     "> wavelength_min"),
])
def test_scenario_unevenness_errors_name_key_and_line(old, new, key, match):
    text = SCENARIO.replace(old, new)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="bad.toml")
    err = info.value
    assert err.key == key, str(err)
    assert err.file == "bad.toml"
    assert err.line == _line(text, key.rsplit(".", 1)[1]), str(err)
    assert str(err).startswith(f"bad.toml:{err.line}: {key}: ")
    assert match in err.reason


def test_scenario_defect_error_names_the_array():
    text = SCENARIO.replace("depth = 5e-4", "depth = -5e-4")
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="bad.toml")
    err = info.value
    assert err.key == "vehicle.defects[0].depth", str(err)
    assert err.line == _line(text, "depth = -5e-4"), str(err)


# ---- physics: the dynamic contact force on a rigid ground ---------------------------------


def _force_std(klass: str, speed: float, distance: float = 12.0, H: float = 1e-3) -> float:
    """Std of the contact force over a pass of ``distance`` m (its first 10 % left out:
    the start from the static state), the vehicle alone on a rigid ground."""
    m = merged(CI, {"wheelset": {"speed": speed}, "unevenness": {
        "spectrum": "iso8608", "class": klass, "seed": 7, "wavelength_min": 3.0,
        "wavelength_max": 30.0}})
    s = VehicleSolver()
    s.configure(m, CouplingSpec("x-t", "upper", (), COUPLING_OUTPUTS, 0, None))
    s.initialize(0.0)
    n = round(distance / speed / H)
    f = np.empty(n)
    for k in range(n):
        out = s.step(k * H, H, {}).outputs
        assert out["loss_of_contact"][0] == 0.0  # the linear regime the argument needs
        f[k] = out["contact_force"][0]
    return float(np.std(f[n // 10:]))


def test_contact_force_grows_with_roughness_class_and_speed():
    """Linear theory: the contact force's spectrum is the profile's PSD Phi(n) times
    |H(f)|^2, H the force per unit profile of the wheel on the track (from the wheel's
    and the rail's receptances), at f = v n. ISO classes A, B, C multiply Phi by 4 each
    with the phases fixed by the seed, so the force's dynamic part doubles per class
    (asserted within 10 %: the smooth rail's sleeper-passing part, about 500 N against
    the 2 to 40 kN here, and the Hertz spring's nonlinearity break exact proportionality).
    At speed v the wheel sees the temporal PSD Phi(f / v) / v ~ v for w = 2: the profile's
    velocity excitation grows like v, its acceleration like v^2 below the resonance of the
    10 t wheelset on the track (sqrt(k / m_v) / 2 pi = 12 Hz, k = 57 MN/m the track's
    static stiffness under the wheel; f <= v / 3 m = 6.7 Hz here), so the std grows with v
    (asserted: by more than 1.5 times from 10 to 15 and from 15 to 20 m/s; v^2 gives
    2.25 and 1.8)."""
    std = {(c, v): _force_std(c, v) for c in ("A", "B", "C") for v in (10.0, 15.0, 20.0)}
    smooth = _force_std_smooth(15.0)
    for v in (10.0, 15.0, 20.0):
        assert std["A", v] < std["B", v] < std["C", v]
        assert std["B", v] / std["A", v] == pytest.approx(2.0, rel=0.10)
        assert std["C", v] / std["B", v] == pytest.approx(2.0, rel=0.10)
    for c in ("A", "B", "C"):
        assert std[c, 15.0] > 1.5 * std[c, 10.0]
        assert std[c, 20.0] > 1.5 * std[c, 15.0]
    assert smooth < 0.25 * std["A", 15.0]


def _force_std_smooth(speed: float, distance: float = 12.0, H: float = 1e-3) -> float:
    s = VehicleSolver()
    s.configure(merged(CI, {"wheelset": {"speed": speed}}),
                CouplingSpec("x-t", "upper", (), COUPLING_OUTPUTS, 0, None))
    s.initialize(0.0)
    n = round(distance / speed / H)
    f = np.array([s.step(k * H, H, {}).outputs["contact_force"][0] for k in range(n)])
    return float(np.std(f[n // 10:]))
