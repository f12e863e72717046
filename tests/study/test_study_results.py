"""The run loop's instability hook and the results file's receivers, reader and statistics.

* The alarm in :class:`railcosim.master.cosimulation.Cosimulation`: on the two-mass
  oscillator's Jacobi X-T run at H = 0.02 s (co-simulation map spectral radius
  1.147, tests/study/test_study_stability.py) the run stops early with status
  "unstable: ..." and the verdict in the summary, the file keeps every step up
  to there, both sessions are finalized; ``keep_going`` runs to the end.
* ``/receivers``: the varying-length receiver samples of every step,
  concatenated, equal what the soil returned step by step.
* :func:`railcosim.railway.results_reader.read_results` round trip and refusals;
  :func:`railcosim.master.results.write_reference` files read like runs.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.results import ResultsWriter, add_statistics, write_reference
from railcosim.master.stability import AlarmCriteria, InstabilityAlarm
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.results_reader import read_results
from railcosim.railway.runs import execute_run
from railcosim.railway.scenario import parse_scenario
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver
from study_cases import CI

MODEL = {"kc": 1000.0, "d1": 5.0, "d2": 5.0}  # test_study_stability: Jacobi rho = 1.147


def _oscillator(tmp_path, keep_going: bool):
    cfg = CosimConfig(t_end=10.0, H=0.02, coupling="x-t", scheme="jacobi", order=0,
                      models={"upper": MODEL, "lower": MODEL})
    eps = {r: LocalEndpoint(OscillatorSolver(), f"mass-{r}") for r in ("upper", "lower")}
    path = tmp_path / f"osc-{keep_going}.h5"
    sim = Cosimulation(cfg, eps, results=ResultsWriter(path), scenario={"name": "osc"},
                       progress=False, alarm=InstabilityAlarm(AlarmCriteria(window=2.0)),
                       keep_going=keep_going)
    return sim.run(), path, eps


def test_unstable_run_stops_early_with_the_verdict(tmp_path):
    result, path, eps = _oscillator(tmp_path, keep_going=False)
    v = result.verdict
    assert not v.stable and result.stopped_early
    assert result.status == f"unstable: {v.describe()}"
    # Detected once the first window (2 s) is full — by the energy test at once or the
    # growth test after its persistence blocks (3 x 0.2 s) — long before the 10 s end
    # (test_study_stability checks the rate against the map's ln(rho)/H).
    assert 2.0 <= v.t_detected <= 2.7
    n = result.record.n_done
    assert n == round(v.t_detected / 0.02)
    res = read_results(path)
    assert res.status.startswith("unstable: UNSTABLE (")
    assert res.time.size == n + 1 and res.time[-1] == pytest.approx(v.t_detected)
    assert res.unstable and res.verdict == v
    assert res.summary["steps"] == n and res.summary["steps_planned"] == 500
    assert {ep.runtime.state.value for ep in eps.values()} == {"FINALIZED"}


def test_a_solver_failing_on_the_step_after_the_verdict_still_ends_the_run_as_unstable(
        tmp_path):
    """The verdict on step n comes while step n+1 is already out (the master books a step
    while the next one computes): if a solver then fails, diverging as unstable runs do,
    the run ends on the verdict, exactly as if step n+1 had not been sent."""
    from railcosim.protocol.errors import Divergence

    first, _, _ = _oscillator(tmp_path, keep_going=False)
    n_stop = first.record.n_done  # the steps 0 .. n_stop - 1 were recorded

    class DivergesAfterTheVerdict(OscillatorSolver):
        def _step_impl(self, t, H, inputs):
            if round(t / H) >= n_stop:
                raise Divergence(f"|v| beyond the bound at t = {t + H:.3f} s (test)", t=t + H)
            return super()._step_impl(t, H, inputs)

    cfg = CosimConfig(t_end=10.0, H=0.02, coupling="x-t", scheme="jacobi", order=0,
                      models={"upper": MODEL, "lower": MODEL})
    eps = {"upper": LocalEndpoint(OscillatorSolver(), "mass-upper"),
           "lower": LocalEndpoint(DivergesAfterTheVerdict(), "mass-lower")}
    path = tmp_path / "diverging.h5"
    result = Cosimulation(cfg, eps, results=ResultsWriter(path), scenario={"name": "osc"},
                          progress=False, alarm=InstabilityAlarm(AlarmCriteria(window=2.0)),
                          ).run()
    assert result.status == first.status and result.record.n_done == n_stop
    res = read_results(path)
    assert res.status == first.status and res.time.size == n_stop + 1
    assert {ep.runtime.state.value for ep in eps.values()} == {"FINALIZED"}


def test_keep_going_runs_to_the_end(tmp_path):
    result, path, _ = _oscillator(tmp_path, keep_going=True)
    assert not result.verdict.stable and not result.stopped_early
    assert result.status == "completed"
    res = read_results(path)
    assert res.status == "completed" and res.time.size == 501
    assert res.unstable  # the verdict is kept in the summary all the same


def _short_ci(t_end: str = "0.03"):
    text = CI.read_text()
    assert text.count("t_end = 0.24") == 1
    return parse_scenario(text.replace("t_end = 0.24", f"t_end = {t_end}"), source=str(CI),
                          name="ci")


def test_receivers_are_every_sample_concatenated(tmp_path):
    sc = _short_ci().with_overrides(soil="hard")  # hard: several soil microsteps per step
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    path = tmp_path / "short.h5"
    result = execute_run(sc, path, progress=False, endpoints=eps, keep_record=True)
    steps = result.record.steps
    v = np.concatenate([s.outputs["lower"]["receiver_velocity"] for s in steps])
    t = np.concatenate([s.outputs["lower"]["receiver_times"] for s in steps])
    counts = [s.outputs["lower"]["receiver_times"].shape[0] for s in steps]
    assert max(counts) > 1
    res = read_results(path)
    rec = res.receivers
    np.testing.assert_array_equal(rec.velocity, v)
    np.testing.assert_array_equal(rec.time, t)
    with h5py.File(path) as f:
        np.testing.assert_array_equal(f["receivers/samples_per_step"][:], [0, *counts])
        assert f["receivers/velocity"].attrs["units"] == "m/s"
        assert f["receivers/positions"].attrs["units"] == "m"
        assert "receiver_velocity" not in f["outputs/lower"]  # not on the macro grid
    assert np.all(np.diff(rec.time) > 0) and rec.time[-1] <= 0.03 + 1e-12
    assert rec.names[-1] == "mid_sleeper"
    np.testing.assert_allclose(rec.distances, sc.outputs.receiver_distances, atol=1e-9)
    # The solver's own configure info is where the names came from.
    assert list(rec.names) == res.solvers["lower"]["configure"]["info"]["receiver_names"]
    assert res.coupling == "x-t" and res.scheme == "gauss-seidel" and res.soil == "hard"
    assert res.units["outputs/upper/contact_force"] == "N"


def test_statistics_are_added_with_units(tmp_path):
    path = write_reference(tmp_path / "ref.h5", kind="test", config={"H": 0.1}, scenario={},
                           time=np.arange(3) * 0.1,
                           outputs={"lower": {"ground_motion": np.zeros((3, 5, 2))}})
    add_statistics(path, {"ppv_z": np.array([1.0, 0.5]), "peak": 2.0}, {"ppv_z": "m/s",
                                                                      "peak": "N"})
    add_statistics(path, {"peak": 3.0}, {"peak": "N"})  # replaced, not duplicated
    res = read_results(path)
    assert res.kind == "test" and res.status == "completed"
    np.testing.assert_array_equal(res.statistics["ppv_z"], [1.0, 0.5])
    assert float(res.statistics["peak"]) == 3.0
    assert res.units["statistics/peak"] == "N"
    assert res.units["outputs/lower/ground_motion"] == "m, m/s"
    assert res.mid_index == 2 and res.receivers is None


def test_reader_refuses_what_is_not_a_results_file(tmp_path):
    bad = tmp_path / "other.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(InvalidArgument, match=r"other\.h5.*not a railcosim-results file"):
        read_results(bad)
    (tmp_path / "text.h5").write_text("no hdf5 here")
    with pytest.raises(InvalidArgument, match="cannot open results file"):
        read_results(tmp_path / "text.h5")


def _synthetic(tmp_path, name: str, distances, scale: float = 1.0):
    """A results file with receivers on a line at ``distances`` and the mid point."""
    n_rec = len(distances) + 1
    t = np.arange(1, 201) * 1e-3
    v = np.zeros((t.size, n_rec, 3))
    v[:, :, 2] = scale * np.sin(2 * np.pi * 20 * t)[:, None] / (1.0 + np.arange(n_rec))
    pos = np.array([[0.0, d, 0.0] for d in distances] + [[0.0, 0.0, 0.0]])
    grid = np.arange(201) * 1e-3
    gm = np.zeros((201, 5, 2))
    gm[:, 2, 1] = scale * np.sin(2 * np.pi * 20 * grid)
    return write_reference(
        tmp_path / f"{name}.h5", kind="monolithic", config={"H": 1e-3}, scenario={},
        time=grid, outputs={"lower": {"ground_motion": gm},
                            "upper": {"wheel_displacement": gm[:, 2, 1:].copy()}},
        receiver_time=t, receiver_velocity=v,
        receiver_names=[f"y={d:g}" for d in distances] + ["mid_sleeper"],
        receiver_positions=pos)


def test_errors_against_a_reference(tmp_path):
    from railcosim.railway.compare import run_errors

    a = read_results(_synthetic(tmp_path, "a", [0.0, 1.2, 2.4]))
    b = read_results(_synthetic(tmp_path, "b", [0.0, 1.2, 2.4], scale=1.1))
    e = run_errors(b, a)
    # Every measure scales with the amplitude: 10 % everywhere (rounding only).
    np.testing.assert_allclose(e.ppv, 0.1, rtol=1e-9)
    assert e.mid_velocity == pytest.approx(0.1, rel=1e-9)
    assert e.vehicle_displacement == pytest.approx(0.1, rel=1e-9)
    assert e.reference == "monolithic"
    other = read_results(_synthetic(tmp_path, "c", [0.0, 1.2, 3.6]))
    with pytest.raises(InvalidArgument, match=r"receiver distances .* differ"):
        run_errors(b, other)


def test_ppv_and_plot_refuse_a_file_that_is_not_results(tmp_path):
    from click.testing import CliRunner
    from railcosim.railway.cli import main

    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    for cmd in (["ppv", str(bad)], ["plot", str(bad), "-d", str(tmp_path)]):
        r = CliRunner().invoke(main, cmd)
        assert r.exit_code == 1 and "cannot open results file" in r.output, r.output
