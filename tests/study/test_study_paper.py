"""The paper's findings (§5-7) on the CI-size mesh: the acceptance criteria of the study.

Every run is the CI scenario (scenarios/ci.toml: the paper's Tables 1-3 and
300 km/h on a short track and a 14,850-DOF soil box, 0.24 s) through the
production run path with the scenario's instability alarm (study_cases).
Paper parameters are not tuned; where a finding does not reproduce, the test
asserts what is measured, with the evidence in its docstring.

Findings checked:

* Jacobi X-X at H = 1e-3 s on soft soil is stable (Figs. 7b, 11);
* Jacobi X-T at H = 1e-3 s on soft soil is flagged unstable (Figs. 7a, 10) — with the
  paper's soil integrator (HHT-alpha) on a run long enough for the growth to show
  (study_cases.RUN_OUT); with the explicit soil integrator it stays stable (measured);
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
from railcosim.railway.compare import run_errors
from railcosim.railway.indicators import ppv_of
from study_cases import ci_monolithic, ci_run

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


def _max_ground_velocity(res, t_lo: float, t_hi: float) -> float:
    """Largest |q_g-dot| over every coupling point and t in [t_lo, t_hi]."""
    keep = (res.time >= t_lo) & (res.time <= t_hi)
    return float(np.max(np.abs(res.output("lower", "ground_motion")[keep, :, 1])))


def test_jacobi_xt_soft_is_flagged_unstable():
    """Paper Figs. 7a, 10: Jacobi X-T at H = 1e-3 s on soft soil is unstable — with the
    paper's soil integrator (ABAQUS HHT-alpha, here soil_server's HHT, alpha = -0.05) and
    the run-out variant (study_cases.RUN_OUT) so that the growth outlives the pass.

    Measured: after the wheel has left the coupling zone the ground velocity grows like
    exp(11 t) (0.37 m/s at 0.18 s, 10.5 m/s at 0.46 s with --keep-going) and the alarm
    stops the run at t = 0.215 s — the coupling has created half the energy it carried
    (energy criterion; the energy it created then grows like exp(23 t), twice the
    amplitudes' rate: 2.5 kJ at 0.215 s, 173 kJ at 0.4 s)."""
    res = ci_run("x-t", "jacobi", 1e-3, integrator="hht", run_out=True)
    v = res.verdict
    assert res.unstable and res.status == f"unstable: {v.describe()}"
    assert res.time[-1] == pytest.approx(v.t_detected) and v.t_detected < 0.47  # stopped
    assert v.reason in ("growth", "energy")
    # The evidence: a growth rate of the coupling variables near the measured 11 1/s (the
    # fitted envelope over the last window), and the ground moving faster at the stop than
    # when the wheel had just left (the physical response decays there: GS, X-X below).
    if v.reason == "growth":
        assert 5.0 < v.evidence["amplitude_rate"] < 30.0, v.evidence
    else:  # flagged on the energy created, before the pass has left the growth window
        assert v.evidence["energy_ratio"] > 0.5 and v.evidence["energy_residual"] > 0.0
    assert _max_ground_velocity(res, v.t_detected - 0.01, v.t_detected) > \
        _max_ground_velocity(res, 0.17, 0.19)


def test_iterated_jacobi_xt_is_stable_where_the_explicit_one_is_not():
    """Beyond the paper: the flagged configuration above (Jacobi X-T, H = 1e-3 s, soft
    soil, HHT soil, run-out), every macro step iterated to convergence (IQN-ILS, input
    order 1; railcosim.master.iteration). The coupling no longer creates energy: the run completes,
    the alarm finds it stable and the ground velocity decays after the pass as in the
    Gauss-Seidel control (measured: 0.31 m/s at 0.17-0.19 s, 0.015 m/s after 0.40 s;
    the explicit run reaches 10.5 m/s at 0.46 s). About a minute: 7 passes per step."""
    res = ci_run("x-t", "jacobi", 1e-3, integrator="hht", run_out=True,
                 iteration="iqn-ils", order=1)
    assert res.status == "completed" and res.verdict is not None and res.verdict.stable
    assert res.time[-1] == pytest.approx(0.47)
    assert _max_ground_velocity(res, 0.40, 0.47) < 0.1 * _max_ground_velocity(res, 0.17, 0.19)
    assert res.summary["iteration"]["unconverged_steps"] == 0


def test_jacobi_xx_soft_is_stable_with_the_same_integrator():
    """Paper Figs. 7b, 11: the same run with X-X coupling stays stable (HHT soil, run-out):
    the ground velocity decays to about 1 % of its peak after the pass."""
    res = ci_run("x-x", "jacobi", 1e-3, integrator="hht", run_out=True)
    assert res.status == "completed" and res.verdict.stable, res.verdict.describe()
    peak = _max_ground_velocity(res, 0.0, 0.47)
    assert _max_ground_velocity(res, 0.40, 0.47) < 0.05 * peak


def test_jacobi_xt_soft_with_the_explicit_soil_is_stable():
    """What does not carry over to the explicit soil integrator (central differences,
    lumped mass, microstep = H on this mesh): the same Jacobi X-T run stays stable and
    decays like Gauss-Seidel's, also on the run-out (0.011 m/s at 0.46 s; 0.74 m/s and
    growing with HHT at 0.24 s). The paper's instability is a property of the coupling
    *with* its soil integrator; the alarm rightly says stable here."""
    res = ci_run("x-t", "jacobi", 1e-3, run_out=True)
    assert res.status == "completed" and res.verdict.stable, res.verdict.describe()
    peak = _max_ground_velocity(res, 0.0, 0.47)
    assert _max_ground_velocity(res, 0.40, 0.47) < 0.05 * peak
    gs = ci_run("x-t", "gauss-seidel", 1e-3)
    # Jacobi's one-step lag still shows: its peak under the mid sleeper is above GS's.
    assert _peak_mid(ci_run("x-t", "jacobi", 1e-3)) > _peak_mid(gs)


@pytest.mark.slow
def test_gauss_seidel_xt_soft_is_stable_with_the_hht_soil():
    """The control for the flagged run: Gauss-Seidel, same integrator and run-out (decays
    to 0.012 m/s at 0.46 s, residual 0.005 J)."""
    res = ci_run("x-t", "gauss-seidel", 1e-3, integrator="hht", run_out=True)
    assert res.status == "completed" and res.verdict.stable, res.verdict.describe()
    assert _max_ground_velocity(res, 0.40, 0.47) < 0.05 * _max_ground_velocity(res, 0, 0.47)


def test_gauss_seidel_xt_ppv_within_15_percent_of_fine_step():
    coarse = ppv_of(ci_run("x-t", "gauss-seidel", 1e-3))
    fine = ppv_of(ci_run("x-t", "gauss-seidel", 1e-4))
    np.testing.assert_allclose(coarse.distance, fine.distance)
    rel = np.abs(coarse.ppv_z - fine.ppv_z) / fine.ppv_z
    # 15 %: the acceptance bound of the study (paper §7: "comparable results").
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
    """The error against the monolithic solution of the same discretisation shrinks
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
