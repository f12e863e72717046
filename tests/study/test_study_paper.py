"""The paper's findings (§5-7) on the CI-size mesh: the acceptance criteria of the study.

Every run is the CI scenario (scenarios/ci.toml: the paper's Tables 1-3 and
300 km/h on a short track and a 14,850-DOF soil box, 0.24 s) through the
production run path with the scenario's instability alarm (study_cases).
Paper parameters are not tuned; where a finding does not reproduce, the test
asserts what is measured and the paper's claim is an xfail(strict=True) with
the evidence.

Findings checked:

* Jacobi X-X at H = 1e-3 s on soft soil is stable (Figs. 7b, 11);
* Jacobi X-T at H = 1e-3 s on soft soil is flagged unstable (Figs. 7a, 10);
* Gauss-Seidel X-T at H = 1e-3 s gives PPV within 15 % of H = 1e-4 s at every
  receiver (Fig. 10b, §7: "comparable (slightly overestimated)");
* X-X is more damped than X-T at H = 1e-3 s (lower peak soil velocity under the
  mid sleeper, §5), more so with Jacobi;
* PPV decreases with distance from the track; a stiffer soil moves less (§5:
  "the stiffer the soil, the closer the results", Table 3);
* convergence towards the monolithic reference as H -> 0 (when the monolithic
  package is there).
"""

from __future__ import annotations

import numpy as np
import pytest
from study_cases import ci_monolithic, ci_run

from master.compare import run_errors
from master.indicators import ppv_of

# Half-width of the rigid sleeper footprint (m) in ci.toml (soil.footprint.width_y default
# 1.3 m): receivers inside it move with the rigid surface, so PPV is flat there.
FOOTPRINT_Y = 1.3


def _peak_mid(res) -> float:
    return float(np.max(np.abs(res.mid_soil_velocity)))


def test_gauss_seidel_runs_are_stable_and_complete():
    for coupling, H in (("x-t", 1e-3), ("x-t", 1e-4), ("x-x", 1e-3)):
        res = ci_run(coupling, "gauss-seidel", H)
        assert res.status == "completed", res.status
        assert res.verdict is not None and res.verdict.stable, res.verdict.describe()


def test_jacobi_xx_soft_stays_stable():
    res = ci_run("x-x", "jacobi", 1e-3)
    assert res.status == "completed"
    assert res.time.size == 241  # every macro step of the 0.24 s run
    assert res.verdict.stable, res.verdict.describe()
    # And bounded: the soil velocity under the mid sleeper settles after the wheel passed
    # (last 40 ms below a fifth of the peak), no growing oscillation.
    v = np.abs(res.mid_soil_velocity)
    assert np.max(v[res.time > 0.2]) < 0.2 * np.max(v)


@pytest.mark.xfail(
    strict=True,
    reason=(
        "paper Fig. 7a/10: Jacobi X-T at H = 1e-3 s on soft soil is unstable. Not reproduced "
        "with the explicit soil integrator on the CI mesh: the run completes, every coupling "
        "variable's fitted envelope rate is negative at the end (ground velocity about "
        "-14 1/s) and the velocity under the mid sleeper decays after the wheel passed like "
        "the Gauss-Seidel run's. See docs/stability.md and tests/study/test_study_paper.py::"
        "test_jacobi_xt_soft_with_hht_soil for the paper's integrator."
    ),
)
def test_jacobi_xt_soft_is_flagged_unstable():
    res = ci_run("x-t", "jacobi", 1e-3)
    assert res.unstable, res.verdict.describe()


def test_jacobi_xt_soft_explicit_evidence():
    """What the explicit-soil run shows instead (the evidence in the xfail above)."""
    res = ci_run("x-t", "jacobi", 1e-3)
    gs = ci_run("x-t", "gauss-seidel", 1e-3)
    assert res.status == "completed" and res.verdict.stable
    v, vg = np.abs(res.mid_soil_velocity), np.abs(gs.mid_soil_velocity)
    late = res.time > 0.2
    # Decays after the pass like GS does: no sustained growth (factor 2 of GS's tail).
    assert np.max(v[late]) < 2.0 * np.max(vg[late]) + 1e-3
    # Jacobi's ZOH lag adds energy at the interface relative to GS (the paper's mechanism):
    # its peak is above GS's.
    assert _peak_mid(res) > _peak_mid(gs)


def test_gauss_seidel_xt_ppv_within_15_percent_of_fine_step():
    coarse = ppv_of(ci_run("x-t", "gauss-seidel", 1e-3))
    fine = ppv_of(ci_run("x-t", "gauss-seidel", 1e-4))
    np.testing.assert_allclose(coarse.distance, fine.distance)
    rel = np.abs(coarse.ppv_z - fine.ppv_z) / fine.ppv_z
    # 15 %: the acceptance bound (paper §7: "comparable results").
    assert np.all(rel <= 0.15), dict(zip(coarse.distance.tolist(), rel.tolist(), strict=True))


def test_xx_is_more_damped_than_xt():
    xt = ci_run("x-t", "gauss-seidel", 1e-3)
    xx = ci_run("x-x", "gauss-seidel", 1e-3)
    xxj = ci_run("x-x", "jacobi", 1e-3)
    # §5: "the X-X type provides more damped results than the X-T one"; measured on this
    # mesh the X-X peak is 3-4 % below X-T's (deterministic runs: any positive margin holds).
    assert _peak_mid(xx) < _peak_mid(xt)
    # "This overdamping phenomenon seems also amplified by the Jacobi scheme" (two copies of
    # the damper, one a step late).
    assert _peak_mid(xxj) < _peak_mid(xx)
    # Fig. 11: Jacobi X-X PPV "significantly underestimated" near the track.
    assert ppv_of(xxj).ppv_z[0] < ppv_of(xt).ppv_z[0]


@pytest.mark.parametrize("soil", ["soft", "hard"])
def test_ppv_decreases_with_distance(soil):
    t = ppv_of(ci_run("x-t", "gauss-seidel", 1e-3, soil))
    # Inside the rigid footprint the surface moves as one body: equal PPV up to rounding.
    inside = t.distance <= FOOTPRINT_Y
    np.testing.assert_allclose(t.ppv_z[inside], t.ppv_z[0], rtol=1e-6)
    # From its edge on, PPV (Eq. 6b) and PPV_tot (Eq. 6a) fall strictly with distance.
    idx = np.r_[np.flatnonzero(inside)[-1], np.flatnonzero(~inside)]
    assert idx.size >= 4
    assert np.all(np.diff(t.ppv_z[idx]) < 0), t.ppv_z
    assert np.all(np.diff(t.ppv_tot[idx]) < 0), t.ppv_tot


def test_stiffer_soil_moves_less():
    runs = [ci_run("x-t", "gauss-seidel", 1e-3, s) for s in ("soft", "medium", "hard")]
    peaks = [_peak_mid(r) for r in runs]
    assert peaks[0] > peaks[1] > peaks[2], peaks
    ppv = [ppv_of(r).ppv_z for r in runs]
    assert np.all(ppv[0] > ppv[1]) and np.all(ppv[1] > ppv[2])
    # The contact force varies less on stiffer soil (the track is closer to rigid ground).
    spread = [np.ptp(r.output("upper", "contact_force")) for r in runs]
    assert spread[0] > spread[2]


def test_errors_against_the_paper_reference():
    """The paper's reference (GS X-T 1e-4) itself: GS X-T converges to it (errors are
    measured on the runs' common grid; the reference's error against itself is 0)."""
    ref = ci_run("x-t", "gauss-seidel", 1e-4)
    e0 = run_errors(ref, ref)
    assert e0.ppv_max == 0.0 and e0.mid_velocity == 0.0 and e0.vehicle_displacement == 0.0
    e = run_errors(ci_run("x-t", "gauss-seidel", 1e-3), ref)
    assert 0.0 < e.ppv_max <= 0.15
    assert 0.0 < e.mid_velocity < 0.5


def test_gauss_seidel_xt_converges_to_the_monolithic_reference():
    """Issue 5: the error against the monolithic solution of the same discretisation shrinks
    by at least 3x from H = 1e-3 to 1e-4 s (GS X-T). A first-order (ZOH) coupling error
    gives 10x; measured about 9-10x for PPV, mid-sleeper soil velocity and vehicle
    displacement (the floor left at 1e-4, below 2 %, is the two time integrators: explicit
    soil in the co-simulation, trapezoidal rule in the monolithic one)."""
    mono = ci_monolithic("soft")
    coarse = run_errors(ci_run("x-t", "gauss-seidel", 1e-3), mono)
    fine = run_errors(ci_run("x-t", "gauss-seidel", 1e-4), mono)
    for what in ("ppv_max", "mid_velocity", "vehicle_displacement"):
        e1, e2 = getattr(coarse, what), getattr(fine, what)
        assert e2 * 3.0 <= e1, (what, e1, e2)
        assert e2 < 0.05, (what, e2)
