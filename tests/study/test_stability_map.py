"""``railcosim stability``: the linearised co-simulation map's verdicts before any run.

The acceptance check: on the paper's configurations the map's verdict is the verdict of
the instability alarm of real runs (``railcosim.run``, and ``railcosim run`` exiting 3)
of the same scenario — a small soft-soil box with the paper's element size along the
track (hx = 0.3 m, hy = hz = 0.6 m: rigid-surface mass 208 kg) under 5 coupling
sleepers, the wheel at 4 m/s so that it stays on the short rail (docs/stability.md):

* Jacobi X-T, HHT soil, H = 1e-3 s: unstable (map: sigma = +31.9 1/s at 65 Hz);
* Jacobi X-X, Gauss-Seidel X-T and X-X (HHT), Jacobi X-T with the explicit soil, and
  Jacobi X-T with HHT at H = 1e-4 s: stable.

Units of the map (railcosim.monolithic.cosim_map.growth_spectrum): checked on maps whose
spectrum is known in closed form — a scalar map (dense path, round-off) and an
orthogonally mixed block-diagonal map of 600 entries with neutral modes at lambda = 1,
a cluster near 1 and one rotation outside the unit circle (the ARPACK path on T^m).
Bad options are typed errors naming the option, and exit 2 naming the flag.
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from railcosim.monolithic.cosim_map import DENSE_LIMIT, growth_spectrum
from railcosim.railway.cli import main
from railcosim.railway.results_reader import read_results
from railcosim.railway.stability_map import StabilityMapError, stability_map

import railcosim

CLI = [sys.executable, "-c", "from railcosim.railway.cli import main; main()",
       "--log-level", "WARNING"]

BOX = """
[run]
coupling = "x-t"
scheme = "jacobi"
order = 0
macro_step = 1e-3
t_end = 0.4               # s: the unstable run is flagged at 0.2 s, before it diverges

[vehicle.sleeper]
n_start = 2
n_coupling = 5
n_end = 2

[vehicle.wheelset]
speed = 4.0               # m/s: 1.6 m in 0.4 s, on the short rail

[soil]
material = "soft"

[soil.mesh]
element_size = [0.3, 0.6, 0.6]
margin_x = 1.2
half_width = 2.4
depth = 2.4

[soil.integrator]
kind = "hht"

[outputs]
results = "{dir}/{{name}}.h5"
receiver_distances = [0.0]
"""

#: The paper's configurations: (coupling, scheme, integrator, H) -> stable.
PAPER = [
    (("x-t", "jacobi", "hht", 1e-3), False),
    (("x-x", "jacobi", "hht", 1e-3), True),
    (("x-t", "gauss-seidel", "hht", 1e-3), True),
    (("x-x", "gauss-seidel", "hht", 1e-3), True),
    (("x-t", "jacobi", "explicit", 1e-3), True),
    # 62k macro steps of a factorised soil solve for the map, minutes: a paper-scale run.
    pytest.param(("x-t", "jacobi", "hht", 1e-4), True, marks=pytest.mark.slow),
]


@pytest.fixture(scope="module")
def box(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("box")
    path = d / "box.toml"
    path.write_text(BOX.format(dir=d), encoding="utf-8")
    return path


# ---- the map against the alarm of real runs ---------------------------------------------------


@pytest.mark.parametrize(("case", "stable"), PAPER, ids=lambda v: "-".join(map(str, v))
                         if isinstance(v, tuple) else str(v))
def test_map_verdict_is_the_alarms(box, case, stable):
    coupling, scheme, integrator, h = case
    table = stability_map(box, macro_steps=[h], schemes=[scheme], couplings=[coupling],
                          integrators=[integrator])
    row = table.row(h, scheme, coupling, integrator)
    print(f"map {case}: rho = {row.rho:.6f}, sigma = {row.sigma:+.2f} 1/s at "
          f"{row.frequency:.1f} Hz, {row.verdict}, {row.steps} steps in {row.seconds:.1f} s")
    assert row.verdict == ("stable" if stable else "unstable")
    res = railcosim.run(box, coupling=coupling, scheme=scheme, macro_step=h,
                        soil_integrator=integrator)
    v = res.verdict
    print(f"alarm {case}: {v.describe()}")
    assert v.stable == stable
    if stable:
        # rho leaves out the soil box's neutral drift modes (lambda = 1 at 0 Hz); the
        # leading mode left decays (measured -4.2 1/s at 22.5 Hz for X-X with HHT).
        assert row.sigma < 0.0
    else:
        # The map measured 31.9 1/s at 65 Hz (docs/stability.md). The alarm's rate is
        # fitted over its first windows, where the load's own response still adds to the
        # envelope (measured 22.8 1/s): it must be the same growth, within 40 %.
        assert 25.0 < row.sigma < 40.0
        assert 55.0 < row.frequency < 75.0
        assert v.rate == pytest.approx(row.sigma, rel=0.4)


def test_run_command_exits_3_where_the_map_says_unstable(box, tmp_path):
    out = tmp_path / "jacobi-xt-hht.h5"
    proc = subprocess.run([*CLI, "run", str(box), "--scheme", "jacobi", "--coupling", "x-t",
                           "--soil-integrator", "hht", "-o", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert read_results(out).unstable
    r = CliRunner().invoke(main, ["stability", str(box), "-H", "1e-3", "--scheme", "jacobi",
                                  "--coupling", "x-t", "--soil-integrator", "hht",
                                  "-o", str(tmp_path / "map.csv")])
    assert r.exit_code == 0, r.output
    assert "unstable" in r.output.splitlines()[1]
    csv = (tmp_path / "map.csv").read_text().splitlines()
    assert csv[0].startswith("macro_step,scheme,coupling,integrator,rho,sigma,frequency,verdict")
    assert csv[1].split(",")[7] == "unstable"


# ---- the spectral routine on maps with a known spectrum --------------------------------------


def test_scalar_map_is_exact():
    for a, h in ((1.03, 1e-3), (-0.5, 2e-4), (0.999, 1e-4)):
        g = growth_spectrum(lambda z, a=a: a * z, 1, h)
        assert g.method == "dense"
        assert g.spectrum.rho == pytest.approx(abs(a), rel=1e-15)
        assert g.spectrum.rate == pytest.approx(math.log(abs(a)) / h, rel=1e-12)
        assert g.spectrum.frequencies[0] == (0.0 if a > 0 else pytest.approx(1 / (2 * h)))


def _blocks(n_rot: int, seed: int = 3):
    """A 600-entry map: Q D Q^T with D block-diagonal (2x2 rotations r R(theta), and
    4 neutral eigenvalues 1), Q a product of two Householder reflections (orthogonal),
    applied matrix-free; returns (apply, exact eigenvalues)."""
    rng = np.random.default_rng(seed)
    H = 1e-3
    # A crowd of slow modes near 1 (sigma in [-8, -1] 1/s, 5-60 Hz) ...
    sig = rng.uniform(-8.0, -1.0, n_rot)
    f = rng.uniform(5.0, 60.0, n_rot)
    # ... one growing mode, sigma = +12 1/s at 47 Hz, and one fast-decaying at 400 Hz.
    sig[:2], f[:2] = (12.0, -300.0), (47.0, 400.0)
    r, th = np.exp(sig * H), 2 * np.pi * f * H
    n = 2 * n_rot + 4
    u1, u2 = (v / np.linalg.norm(v) for v in rng.standard_normal((2, n)))

    def house(z, u):
        return z - 2.0 * u * (u @ z)

    def apply(z):
        y = house(house(z, u1), u2)  # Q^T z
        x = y.copy()
        a, b = y[:2 * n_rot:2], y[1:2 * n_rot:2]
        x[:2 * n_rot:2] = r * (np.cos(th) * a - np.sin(th) * b)
        x[1:2 * n_rot:2] = r * (np.sin(th) * a + np.cos(th) * b)
        return house(house(x, u2), u1)  # Q x

    lam = np.concatenate([r * np.exp(1j * th), r * np.exp(-1j * th), np.ones(4)])
    return apply, n, H, lam


def test_arpack_path_finds_the_growing_mode_and_the_neutral_ones():
    apply, n, H, lam = _blocks(298)
    assert n > DENSE_LIMIT
    g = growth_spectrum(apply, n, H)
    assert (g.method, g.converged, g.m) == ("arpack", True, 10)
    s = g.spectrum
    # T is normal: a Ritz value's error is O(residual^2 / gap), far below the relative
    # residual 1e-4 on |mu| = |lambda|^10; the rate to 1e-3 1/s, the frequency (from the
    # Rayleigh quotient) to 1e-3 Hz.
    assert s.rho == pytest.approx(math.exp(12.0 * H), rel=1e-7)
    assert s.rate == pytest.approx(12.0, abs=1e-3)
    assert s.frequencies[0] == pytest.approx(47.0, abs=1e-3)
    # The neutral modes follow the conjugate pair: |lambda| = 1 at 0 Hz. lambda = 1 is a
    # repeated eigenvalue, and a Krylov space from one start vector holds one direction
    # per distinct eigenvalue of a normal T in exact arithmetic: how many copies ARPACK
    # finds is round-off's to decide, so at least one is asked for, not all four.
    neutral = np.abs(np.abs(s.eigenvalues) - 1.0) <= 1e-7
    assert neutral[2] and np.allclose(s.frequencies[neutral], 0.0, atol=1e-3)
    # Every value found is one of the exact spectrum's, to the accuracy above.
    gap = np.min(np.abs(s.eigenvalues[:, None] - lam[None, :]), axis=1)
    assert np.all(gap <= 1e-7 * np.abs(s.eigenvalues)), gap


def test_budget_exhausted_is_unconverged():
    apply, n, H, _ = _blocks(298, seed=4)
    g = growth_spectrum(apply, n, H, max_steps=10, k=8, ncv=20)
    assert not g.converged


# ---- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(("kw", "field"), [
    ({"couplings": ["x-y"]}, "coupling"),
    ({"schemes": ["implicit"]}, "scheme"),
    ({"integrators": ["newmark"]}, "integrator"),
    ({"macro_steps": [0.0]}, "macro_step"),
    ({"macro_steps": [-1e-3]}, "macro_step"),
    ({"macro_steps": [math.nan]}, "macro_step"),
    ({"order": 1}, "order"),
    ({"max_steps": 0}, "max_steps"),
])
def test_bad_option_is_a_typed_error_naming_it(box, kw, field):
    with pytest.raises(StabilityMapError) as exc:
        stability_map(box, **kw)
    assert exc.value.field == field


@pytest.mark.parametrize(("args", "flag", "needle"), [
    (["--coupling", "x-y"], "--coupling", "x-t"),
    (["--scheme", "implicit"], "--scheme", "gauss-seidel"),
    (["--soil-integrator", "newmark"], "--soil-integrator", "hht"),
    (["-H", "0"], "-H", "> 0 s"),
    (["-H", "-1e-3"], "-H", "> 0 s"),
    (["--order", "2"], "--order", "order [0]"),
])
def test_bad_flag_exits_2_naming_it(box, args, flag, needle):
    r = CliRunner().invoke(main, ["stability", str(box), *args])
    assert r.exit_code == 2, r.output
    assert f"Invalid value for {flag}" in r.output
    assert needle in r.output


def test_figure_without_matplotlib_says_the_extra_is_needed(box, monkeypatch, tmp_path):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "matplotlib" else real(name, *a))
    r = CliRunner().invoke(main, ["stability", str(box), "--figure", str(tmp_path / "m.png")])
    assert r.exit_code == 2
    assert "'plots'" in r.output and "--figure" in r.output


def test_table_and_figure_without_and_with_matplotlib(box, monkeypatch, tmp_path):
    args = ["stability", str(box), "-H", "1e-3", "--scheme", "jacobi", "--coupling", "x-t",
            "--soil-integrator", "hht"]
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "matplotlib", None)  # any import of it fails
        r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert r.output.splitlines()[0].split()[:2] == ["H", "(s)"]
    if importlib.util.find_spec("matplotlib") is not None:
        png = tmp_path / "map.png"
        r = CliRunner().invoke(main, [*args, "--figure", str(png)])
        assert r.exit_code == 0, r.output
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
