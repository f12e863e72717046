"""The Python API: ``railcosim.run``, ``railcosim.read_results`` and the scripted sweep of
examples/sweep_macro_step.py, on the CI scenario with the real servers spawned.

* ``railcosim.run`` writes the file ``railcosim run`` writes: its outputs bit-identical to
  the same run with the solvers in-process, and its /statistics in; the PPV there is
  max |v_z| of the receivers (paper Eq. 6b), recomputed here from the raw samples.
* A bad override or value is refused before any server starts.
* The example's sweep: the PPV at 6 m changes less and less as H halves (the
  zeroth-order-hold coupling converges at first order, so each change about halves:
  the ratio of successive changes is asserted within [1.5, 2.6]).
"""

from __future__ import annotations

import importlib.util
import itertools
import sys

import numpy as np
import pytest
from railcosim.master.results import ResultsFileError
from railcosim.protocol.errors import SetupError
from railcosim.railway.scenario import ScenarioError
from study_cases import CI, ROOT, ci_run

import railcosim


def test_run_returns_the_results_file_with_its_statistics(tmp_path):
    out = tmp_path / "api.h5"
    res = railcosim.run(CI, out=out)
    assert res.path == out and res.status == "completed"
    again = railcosim.read_results(out)
    assert np.array_equal(again.statistics["ppv_z"], res.statistics["ppv_z"])
    ref = ci_run("x-t", "gauss-seidel", 1e-3)  # the same run, solvers in-process
    for role, var in (("upper", "contact_force"), ("upper", "ballast_force"),
                      ("lower", "ground_motion")):
        assert np.array_equal(res.outputs[role][var], ref.outputs[role][var]), (role, var)
    rec = res.receivers
    v_z = rec.velocity[:, rec.line, 2]
    assert np.array_equal(res.statistics["ppv_z"], np.max(np.abs(v_z), axis=0))
    assert np.array_equal(res.statistics["receiver_distance"], rec.distances)


def test_run_accepts_a_parsed_scenario_and_overrides(tmp_path):
    sc = railcosim.load_scenario(CI)
    res = railcosim.run(sc, out=tmp_path / "x.h5", macro_step=2e-3, coupling="x-x")
    assert res.macro_step == 2e-3 and res.coupling == "x-x"
    assert res.time.size == round(0.24 / 2e-3) + 1
    # The file is there now: another run replaces it only when asked to.
    with pytest.raises(ResultsFileError, match="already exists"):
        railcosim.run(sc, out=tmp_path / "x.h5", macro_step=1e-3)
    assert railcosim.read_results(tmp_path / "x.h5").macro_step == 2e-3
    res = railcosim.run(sc, out=tmp_path / "x.h5", macro_step=1e-3, overwrite=True)
    assert res.macro_step == 1e-3 and res.time.size == round(0.24 / 1e-3) + 1


def test_an_existing_file_is_refused_before_any_server_starts(tmp_path, monkeypatch):
    import railcosim.master.servers

    def refuse(*a, **k):
        raise AssertionError("a server was started for a run whose file is refused")

    monkeypatch.setattr(railcosim.master.servers, "solver_endpoints", refuse)
    out = tmp_path / "earlier.h5"
    out.write_bytes(b"an earlier result")
    with pytest.raises(ResultsFileError) as info:
        railcosim.run(CI, out=out)
    assert info.value.path == out and info.value.reason == "exists"
    assert out.read_bytes() == b"an earlier result"


@pytest.mark.parametrize(("kwargs", "error", "text"), [
    ({"macro_step": -1e-3}, ScenarioError, "run.macro_step: must be > 0 s"),
    ({"soil": "clay"}, ScenarioError, "soil.material"),
    ({"step": 1e-3}, TypeError, "unknown override(s) ['step']"),
    ({"soil_solver": "abaqus"}, SetupError, "soil solver 'abaqus'"),
])
def test_bad_arguments_are_refused_before_any_server_starts(tmp_path, kwargs, error, text):
    out = tmp_path / "never.h5"
    with pytest.raises(error) as info:
        railcosim.run(CI, out=out, **kwargs)
    assert text in str(info.value)
    assert not out.exists()


def _example():
    path = ROOT / "examples" / "sweep_macro_step.py"
    spec = importlib.util.spec_from_file_location("sweep_macro_step", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_the_sweep_example_converges_in_the_macro_step(tmp_path):
    example = _example()
    points = example.sweep(CI, [1e-3, 2e-3, 5e-4], 6.0, tmp_path)
    assert [p.macro_step for p in points] == [2e-3, 1e-3, 5e-4]  # coarsest first
    assert all(p.status == "completed" and p.path.exists() for p in points)
    table = example.format_table(points, 6.0)
    assert "PPV at 6 m" in table and table.count("completed") == 3
    changes = [abs(b.ppv - a.ppv) for a, b in itertools.pairwise(points)]
    assert 1.5 <= changes[0] / changes[1] <= 2.6, changes


def test_the_sweep_example_runs_from_its_command_line(tmp_path, capsys):
    example = _example()
    # (At 4e-3 s the zeroth-order hold creates more than half the energy that crosses
    # the interface, and the alarm stops the run.)
    assert example.main([str(CI), "--out-dir", str(tmp_path), "-H", "2e-3"]) == 0
    out = capsys.readouterr().out
    assert "PPV at 6 m" in out and "0.002" in out and "completed" in out


def test_the_sweep_example_names_a_missing_receiver_before_running(tmp_path, capsys):
    example = _example()
    assert example.main([str(CI), "--out-dir", str(tmp_path), "--distance", "5"]) == 2
    assert "no receiver at 5 m" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
