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
from railcosim.protocol.codec import PROTOCOL_VERSION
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
        assert f.attrs["protocol_version"] == ".".join(map(str, PROTOCOL_VERSION))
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
        # One parseable unit per component of [value, rate].
        assert list(f["outputs/lower/ground_motion"].attrs["units"]) == ["m", "m/s"]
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


def test_netcdf_tools_see_named_dimensions_and_the_time_coordinate(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    sim, path = run(tmp_path)
    sim.run()
    dt = xr.open_datatree(path, engine="h5netcdf")
    for node in dt.subtree:  # every axis of every dataset has a name, none is phony
        dims = node.to_dataset(inherit=False).sizes
        assert not [d for d in dims if str(d).startswith("phony")], (node.path, dict(dims))
    gm = dt["outputs/lower"]["ground_motion"]
    assert gm.dims == ("time", "lower_point", "pair")
    np.testing.assert_allclose(gm.coords["time"].values, np.arange(6) * 0.1)
    sm = dt["inputs/lower"]["sleeper_motion"]
    assert sm.dims == ("step", "input_sample", "lower_point", "pair")
    np.testing.assert_allclose(sm.coords["step"].values, np.arange(5) * 0.1)  # step starts
    assert dt["monitor"]["residual"].dims == ("step",)
    assert dt["stats/upper"]["wall_end"].dims == ("step",)
    assert dt["outputs/upper"]["ballast_force"].attrs["units"] == "N"


def test_dimension_labels_are_idempotent_and_follow_a_file_that_grew(tmp_path):
    from railcosim.master.dimensions import label_dimensions

    sim, path = run(tmp_path)
    sim.run()
    with h5py.File(path, "a") as f:
        before = {n: [d.label or (d[0].name if len(d) else "") for d in ds.dims]
                  for n, ds in all_datasets(f)}
        label_dimensions(f)  # again: nothing new, nothing doubled
        assert {n: [d.label or (d[0].name if len(d) else "") for d in ds.dims]
                for n, ds in all_datasets(f)} == before
        assert all(len(ds.dims[k]) == 1 for n, ds in all_datasets(f) for k in range(ds.ndim)
                   if "/" in n)
        # A resumed run appends steps: the copied step scale follows its source.
        t = f["steps/t_start"]
        t.resize((7,))
        t[5:] = [0.5, 0.6]
        label_dimensions(f)
        np.testing.assert_allclose(f["step"][:], np.arange(7) * 0.1)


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


# ---- never overwritten unasked, one writer at a time -------------------------------------


def test_an_existing_file_is_refused_untouched_unless_overwrite(tmp_path):
    from railcosim.master.results import ResultsFileError

    path = tmp_path / "run.h5"
    path.write_text("my notes, not a results file\n")
    sim, _ = run(tmp_path)
    with pytest.raises(ResultsFileError) as info:
        sim.run()
    assert info.value.reason == "exists" and info.value.path == path
    assert str(path) in str(info.value) and "overwrite" in str(info.value)
    assert path.read_text() == "my notes, not a results file\n"
    assert not [c for c in sim.endpoints["upper"].calls]  # refused before any solver call
    eps = {"upper": DirectEndpoint("vehicle", ScriptedSolver()),
           "lower": DirectEndpoint("soil", ScriptedSolver())}
    Cosimulation(CosimConfig(t_end=0.5, H=0.1), eps, progress=False,
                 results=ResultsWriter(path, overwrite=True)).run()
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed" and f["time"].shape == (6,)


def test_a_file_being_written_is_refused_to_a_second_writer_even_with_overwrite(tmp_path):
    from railcosim.master.results import ResultsClaim, ResultsFileError

    path = tmp_path / "run.h5"
    holder = (
        "import sys, time\n"
        "from railcosim.master.results import ResultsWriter\n"
        "w = ResultsWriter(sys.argv[1]); w.start({}, {}); print('held', flush=True)\n"
        "sys.stdin.read(); w.close()\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", holder, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        for overwrite in (False, True):
            with pytest.raises(ResultsFileError) as info:
                ResultsClaim(path, overwrite=overwrite).acquire()
            assert info.value.reason == ("locked" if overwrite else "exists"), overwrite
        # A reader, with HDF5's own file locking as h5py's default, still opens it mid-run.
        with h5py.File(path, "r") as f:
            assert f.attrs["status"] == "running"
    finally:
        proc.communicate("", timeout=30)
    assert proc.returncode == 0
    with ResultsClaim(path, overwrite=True):  # the writer is done: free to take over
        pass
    assert path.exists()  # a claim does not remove a file it did not create


def test_a_claim_that_wrote_nothing_leaves_no_file(tmp_path):
    from railcosim.master.results import ResultsClaim

    path = tmp_path / "sub" / "run.h5"
    with ResultsClaim(path) as claim:
        assert claim.held and path.exists() and path.stat().st_size == 0
    assert not path.exists()  # the next run is not refused over an empty file
    writer = ResultsWriter(path)
    writer.reserve()
    writer.release()
    assert not path.exists()


# ---- the master's memory does not grow with the run --------------------------------------


def _oscillator_run(tmp_path, n: int, keep: bool):
    """n macro steps of the two-mass oscillator in process, with the peak of the memory
    Python allocated meanwhile (numpy's arrays included: it reports them to tracemalloc)."""
    import tracemalloc

    from railcosim.oscillator_server.params import OscillatorParams
    from railcosim.oscillator_server.solver import OscillatorSolver
    from railcosim.protocol.local import LocalEndpoint

    model = OscillatorParams().to_mapping()
    cfg = CosimConfig(t_end=n * 1e-3, H=1e-3, order=1, models={"upper": model, "lower": model})
    eps = {r: LocalEndpoint(OscillatorSolver(), r) for r in ("upper", "lower")}
    path = tmp_path / f"osc-{n}-{keep}.h5"
    tracemalloc.start()
    try:
        result = Cosimulation(cfg, eps, results=ResultsWriter(path, max_buffered=64),
                              progress=False, keep_record=keep).run()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return result, peak


def test_a_streamed_record_does_not_grow_and_reads_the_same_run_back(tmp_path):
    _, peak_short = _oscillator_run(tmp_path, 300, keep=False)
    long, peak_long = _oscillator_run(tmp_path, 1500, keep=False)
    kept, peak_kept = _oscillator_run(tmp_path, 1500, keep=True)
    # Kept: every step in memory (measured 4.1 kB a step); streamed: what 1200 more steps
    # add stays below a tenth of that (measured 85 kB in all: the writer's 64-step buffer
    # is full in both runs). HDF5's own buffers (C, not seen here) are bench_memory.py's.
    assert peak_kept - peak_short > 1200 * 2000, (peak_short, peak_kept)
    assert peak_long - peak_short < (peak_kept - peak_short) / 10, (peak_short, peak_long)
    assert long.record.steps == [] and long.record.n_done == kept.record.n_done == 1500
    rec, ref = long.record, kept.record
    assert np.array_equal(rec.times, ref.times)
    for role, var in (("upper", "sleeper_motion"), ("lower", "ground_motion"),
                      ("upper", "ballast_force")):
        assert np.array_equal(rec.output(role, var), ref.output(role, var)), (role, var)
    assert np.array_equal(rec.input("lower", "ballast_force"), ref.input("lower", "ballast_force"))
    assert np.array_equal(rec.stat("upper", "microsteps"), ref.stat("upper", "microsteps"))
    assert np.array_equal(rec.monitor("residual"), ref.monitor("residual"))
    assert np.array_equal(rec.passes, ref.passes)
    assert long.energy_residual == kept.energy_residual == ref.monitor("residual")[-1]
    assert (rec.passes_total, rec.passes_max) == (ref.passes_total, ref.passes_max)
