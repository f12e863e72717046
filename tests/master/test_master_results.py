"""The HDF5 results file: layout, units, versions, status, incremental writing."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
from master_fakes import DirectEndpoint, ScriptedSolver
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.results import ResultsWriter
from railcosim.protocol.errors import RemoteRunError, SolverFailure


class FailingSolver(ScriptedSolver):
    def __init__(self, fail_at: int, **kw):
        super().__init__(**kw)
        self.fail_at = fail_at

    def _step_impl(self, t, H, inputs):
        if len(self.received) == self.fail_at:
            raise SolverFailure("Newton did not converge", t=t)
        return super()._step_impl(t, H, inputs)


def run(tmp_path, lower=None, flush_interval=1.0, **cfg):
    eps = {
        "upper": DirectEndpoint("vehicle", ScriptedSolver()),
        "lower": DirectEndpoint("soil", lower or ScriptedSolver()),
    }
    path = tmp_path / "run.h5"
    config = CosimConfig(**{"t_end": 0.5, "H": 0.1, "coupling": "x-x", "order": 1, **cfg})
    sim = Cosimulation(
        config,
        eps,
        results=ResultsWriter(path, flush_interval=flush_interval),
        scenario={"name": "unit"},
        progress=False,
    )
    return sim, path


def all_datasets(f):
    out = []
    f.visititems(
        lambda name, obj: out.append((name, obj)) if isinstance(obj, h5py.Dataset) else None
    )
    return out


def test_layout_units_versions(tmp_path):
    sim, path = run(tmp_path)
    res = sim.run()
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"
        assert f.attrs["format"] == "railcosim-results"
        assert f.attrs["protocol_version"] == "1.3"
        assert json.loads(f.attrs["config"])["coupling"] == "x-x"
        assert json.loads(f.attrs["scenario"]) == {"name": "unit"}
        assert json.loads(f.attrs["versions"])["railcosim"]
        for role in ("upper", "lower"):
            hello = json.loads(f[f"solvers/{role}"].attrs["hello"])
            assert hello["capabilities"]["name"] == "scripted"
            assert "summary" in f[f"solvers/{role}"].attrs
        for name, ds in all_datasets(f):
            assert "units" in ds.attrs, name
        np.testing.assert_allclose(f["time"][:], np.arange(6) * 0.1)
        assert f["outputs/lower/ground_motion"].attrs["units"] == "m, m/s"
        assert f["outputs/upper/ballast_force"].attrs["units"] == "N"
        np.testing.assert_array_equal(
            f["outputs/lower/ground_motion"][:], res.record.output("lower", "ground_motion")
        )
        np.testing.assert_array_equal(
            f["inputs/lower/sleeper_motion"][:], res.record.input("lower", "sleeper_motion")
        )
        assert f["inputs/lower/sleeper_motion"].shape == (5, 2, 3, 2)
        assert f["stats/upper/wall_end"].shape == (5,)
        assert f["monitor/residual"].attrs["units"] == "J"
        np.testing.assert_allclose(f["monitor/residual"][:], res.record.monitor("residual"))


def test_failure_marks_file_and_keeps_completed_steps(tmp_path):
    sim, path = run(tmp_path, lower=FailingSolver(fail_at=3))
    with pytest.raises(RemoteRunError) as ei:
        sim.run()
    err = ei.value
    assert err.server == "soil" and err.macro_step == 3 and err.op == "step"
    assert "Newton did not converge" in str(err)
    with h5py.File(path, "r") as f:
        assert f.attrs["status"].startswith("failed: ")
        assert "macro step 3" in f.attrs["status"]
        assert f["time"].shape == (4,)  # t0 + 3 completed steps
        assert f["outputs/upper/ballast_force"].shape[0] == 4
        assert f["steps/t_start"].shape == (3,)


def test_file_is_readable_by_another_process_while_running(tmp_path):
    # flush_interval=0: every completed step is on disk at once. At step 3 a
    # separate process opens the file the master still holds open for writing.
    reader = (
        "import sys, h5py\n"
        "with h5py.File(sys.argv[1], 'r', locking=False) as f:\n"
        "    print(f.attrs['status'], f['time'].shape[0])\n"
    )
    seen = []

    class Peek(ScriptedSolver):
        def _step_impl(self, t, H, inputs):
            if len(self.received) == 3:
                out = subprocess.run(
                    [sys.executable, "-c", reader, str(path)],
                    check=True,
                    capture_output=True,
                    text=True,
                    timeout=60,
                )
                seen.append(out.stdout.split())
            return super()._step_impl(t, H, inputs)

    path = tmp_path / "run.h5"
    eps = {
        "upper": DirectEndpoint("vehicle", ScriptedSolver()),
        "lower": DirectEndpoint("soil", Peek()),
    }
    cfg = CosimConfig(t_end=0.5, H=0.1)
    Cosimulation(cfg, eps, results=ResultsWriter(path, flush_interval=0.0), progress=False).run()
    # Gauss-Seidel, upper first: when the lower starts step 3, steps 0-2 are written
    assert seen == [["running", "4"]]
