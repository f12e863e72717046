"""Checkpoints and resume of the engine (railcosim.master.checkpoint), on the two-mass
oscillator: a run stopped after a checkpoint and resumed from it writes the results file
of the uninterrupted run, bit for bit (wall-clock datasets excepted).

The reference is the uninterrupted run itself, with the same solvers: any state the
checkpoint misses (a solver's, the history the extrapolation reads, the energy monitor's
works, the alarm's window, the iteration's scales and kept columns) changes some later
value and fails the byte comparison. The stop is a failing endpoint after the checkpoint
(the file then holds rows past it, which the resume must cut and recompute); the SIGKILL
of a real master is tests/deploy/test_resume_after_kill.py.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import msgpack
import numpy as np
import pytest
from master_servers import OSCILLATOR_ARGV, server_pair
from railcosim.master.checkpoint import (
    Checkpoint,
    CheckpointError,
    checkpoint_path,
    read_checkpoint,
    write_checkpoint,
)
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.results import ResultsResumeError, ResultsWriter, attr_json
from railcosim.master.stability import STATE_CLASSES, AlarmCriteria, InstabilityAlarm
from railcosim.master.state import StateCaptureError, capture, restore
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.errors import CapabilityMismatch, RunError, SetupError
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.state_tree import decode, encode

MODEL = OscillatorParams().to_mapping()
TIMING = ("wall_time", "wall_start", "wall_end", "master_wall_time")
N_STEPS, EVERY, STOP = 120, 25, 88  # checkpoints at 25, 50, 75; stopped in step 88


def _config(scheme: str, order: int, iteration: str | None) -> CosimConfig:
    it = None
    if iteration is not None:  # reuse: the iteration's state then spans macro steps
        it = {"acceleration": iteration, "reuse": 3 if iteration == "iqn-ils" else 0,
              "tolerance": 1e-10}
    return CosimConfig(t_end=N_STEPS * 2e-3, H=2e-3, scheme=scheme, order=order,
                       iteration=it, models={"upper": MODEL, "lower": MODEL})


def _alarm() -> InstabilityAlarm:
    return InstabilityAlarm(AlarmCriteria(window_steps=40, blocks=4))


class _StopsAt(LocalEndpoint):
    """Fails the first step from macro step ``at`` on: the run stops there."""

    def __init__(self, solver, name, at: int, H: float):
        super().__init__(solver, name)
        self.t_stop = (at - 0.5) * H

    def send(self, op, args, arrays):
        if op == "step" and args["t"] > self.t_stop:
            raise RunError("the master is gone", op="step")
        return super().send(op, args, arrays)


def _local(stop: int | None = None, H: float = 2e-3) -> dict:
    eps = {r: LocalEndpoint(OscillatorSolver(), r) for r in ("upper", "lower")}
    if stop is not None:
        eps["lower"] = _StopsAt(OscillatorSolver(), "lower", stop, H)
    return eps


def datasets(path: Path) -> dict[str, tuple]:
    out: dict[str, tuple] = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, (o.shape, o[()].tobytes()))
                     if isinstance(o, h5py.Dataset) and not n.endswith(TIMING) else None)
    return out


def _stop_and_resume(cfg, path: Path, eps_stopped, eps_resumed, **kw) -> Cosimulation:
    with pytest.raises(RunError, match="the master is gone"):
        Cosimulation(cfg, eps_stopped, results=ResultsWriter(path, flush_interval=0.0),
                     progress=False, checkpoint_every=EVERY, alarm=_alarm(), **kw).run()
    ck = read_checkpoint(checkpoint_path(path))
    assert ck.steps == STOP // EVERY * EVERY
    with h5py.File(path, "r") as f:  # rows past the checkpoint: to be cut and recomputed
        assert f["time"].shape[0] > ck.steps + 1
    sim = Cosimulation(cfg, eps_resumed, results=ResultsWriter(path), progress=False,
                       checkpoint_every=EVERY, alarm=_alarm(), resume_from=ck, **kw)
    result = sim.run()
    assert result.status == "completed" and result.record.n_done == N_STEPS
    return sim


CASES = [("jacobi", 0, None), ("gauss-seidel", 0, None), ("jacobi", 2, None),
         ("gauss-seidel", 2, None), ("jacobi", 1, "iqn-ils"), ("gauss-seidel", 2, "aitken"),
         ("gauss-seidel", 1, "iqn-ils")]


@pytest.mark.parametrize(("scheme", "order", "iteration"), CASES,
                         ids=[f"{s}-k{k}-{i or 'explicit'}" for s, k, i in CASES])
def test_resumed_equals_uninterrupted_bit_for_bit(tmp_path, scheme, order, iteration):
    cfg = _config(scheme, order, iteration)
    ref = tmp_path / "ref.h5"
    Cosimulation(cfg, _local(), results=ResultsWriter(ref), progress=False,
                 alarm=_alarm()).run()
    path = tmp_path / "run.h5"
    _stop_and_resume(cfg, path, _local(STOP), _local())
    want, got = datasets(ref), datasets(path)
    assert sorted(got) == sorted(want)
    assert [n for n in want if got[n] != want[n]] == []
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed" and f.attrs["resumed_at_steps"] == "[75]"
        assert f.attrs["steps_written"] == N_STEPS
    assert not checkpoint_path(path).exists()  # the run ended: its checkpoint is gone


def test_resumed_over_real_servers_equals_uninterrupted(tmp_path):
    cfg = _config("jacobi", 2, None)
    ref = tmp_path / "ref.h5"
    with server_pair(OSCILLATOR_ARGV, OSCILLATOR_ARGV) as (eps, _):
        Cosimulation(cfg, eps, results=ResultsWriter(ref), progress=False,
                     alarm=_alarm()).run()
    path = tmp_path / "run.h5"
    with server_pair(OSCILLATOR_ARGV, OSCILLATOR_ARGV) as (first, _):
        stopped = dict(first)
        real = first["lower"]

        class Stop:  # the lower client, failing from step STOP on
            def __getattr__(self, name):
                return getattr(real, name)

            def send(self, op, args, arrays):
                if op == "step" and args["t"] > (STOP - 0.5) * cfg.H:
                    raise RunError("the master is gone", op="step")
                return real.send(op, args, arrays)

        stopped["lower"] = Stop()
        with server_pair(OSCILLATOR_ARGV, OSCILLATOR_ARGV) as (fresh, _):
            _stop_and_resume(cfg, path, stopped, fresh)
    want, got = datasets(ref), datasets(path)
    assert [n for n in want if got.get(n) != want[n]] == []


# ---- refusals --------------------------------------------------------------------------


def test_checkpoints_need_a_results_file_and_solvers_that_declare_them(tmp_path):
    cfg = _config("jacobi", 0, None)
    with pytest.raises(SetupError, match="need a results file"):
        Cosimulation(cfg, _local(), checkpoint_every=5)
    with pytest.raises(ValueError, match="integer >= 1"):
        Cosimulation(cfg, _local(), results=ResultsWriter(tmp_path / "x.h5"),
                     checkpoint_every=0)

    class NoCheckpoint(OscillatorSolver):
        CAPABILITIES = dataclasses.replace(OscillatorSolver.CAPABILITIES, checkpoint=False)

    eps = {"upper": LocalEndpoint(OscillatorSolver(), "mass1"),
           "lower": LocalEndpoint(NoCheckpoint(), "mass2")}
    with pytest.raises(CapabilityMismatch) as info:
        Cosimulation(cfg, eps, results=ResultsWriter(tmp_path / "y.h5"), progress=False,
                     checkpoint_every=5).run()
    assert "mass2" in str(info.value) and "checkpoint" in str(info.value)
    assert "mass1" not in str(info.value)


def _stopped(tmp_path: Path) -> tuple[CosimConfig, Path, Checkpoint]:
    cfg = _config("gauss-seidel", 1, None)
    path = tmp_path / "run.h5"
    with pytest.raises(RunError):
        Cosimulation(cfg, _local(STOP), results=ResultsWriter(path), progress=False,
                     checkpoint_every=EVERY).run()
    return cfg, path, read_checkpoint(checkpoint_path(path))


def test_a_checkpoint_of_another_configuration_or_file_is_refused_changing_nothing(tmp_path):
    cfg, path, ck = _stopped(tmp_path)
    before = datasets(path)
    other = dataclasses.replace(cfg, order=2)
    with pytest.raises(CheckpointError) as info:
        Cosimulation(other, _local(), results=ResultsWriter(path), progress=False,
                     resume_from=ck).run()
    assert info.value.reason == "mismatch" and "configured otherwise" in info.value.message
    wrong = dataclasses.replace(ck, results_created="2000-01-01T00:00:00")
    with pytest.raises(ResultsResumeError) as info:
        Cosimulation(cfg, _local(), results=ResultsWriter(path), progress=False,
                     resume_from=wrong).run()
    assert info.value.reason == "mismatch" and "created at" in info.value.message
    assert datasets(path) == before  # both refused before the file changed
    # a solver configured with another model refuses the state, naming it
    other_model = dataclasses.replace(cfg, models={"upper": MODEL,
                                                   "lower": {**MODEL, "k2": 999.0}})
    ck2 = dataclasses.replace(ck, config=attr_json(other_model.to_mapping()))
    with h5py.File(path, "r+") as f:
        f.attrs["config"] = ck2.config
    with pytest.raises(CheckpointError) as info:
        Cosimulation(other_model, _local(), results=ResultsWriter(path), progress=False,
                     resume_from=ck2).run()
    assert info.value.reason == "mismatch" and "args.state.fingerprint" in info.value.message


def test_missing_unreadable_and_foreign_checkpoint_files_are_named(tmp_path):
    with pytest.raises(CheckpointError) as info:
        read_checkpoint(tmp_path / "none.h5")
    assert info.value.reason == "missing" and str(tmp_path / "none.h5") in info.value.message
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(CheckpointError) as info:
        read_checkpoint(junk)
    assert info.value.reason == "unreadable"
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.attrs["format"] = "railcosim-results"
    with pytest.raises(CheckpointError) as info:
        read_checkpoint(foreign)
    assert info.value.reason == "format"
    # a master state naming a class it may not build (what a pickle would run)
    _, _, ck = _stopped(tmp_path)
    target = write_checkpoint(tmp_path / "evil.h5", ck)
    with h5py.File(target, "r+") as f:
        del f["engine/meta"]
        evil = {"t": "object", "class": "Popen", "v": {"args": "rm -rf ~"}}
        f["engine/meta"] = np.frombuffer(msgpack.packb(evil), np.uint8)
    with pytest.raises(CheckpointError) as info:
        read_checkpoint(target)
    assert info.value.reason == "format" and "Popen" in info.value.message


def test_an_unreadable_results_file_is_refused_and_left_as_it_is(tmp_path):
    cfg, path, ck = _stopped(tmp_path)
    path.write_bytes(b"\0" * 2048)
    with pytest.raises(ResultsResumeError) as info:
        Cosimulation(cfg, _local(), results=ResultsWriter(path), progress=False,
                     resume_from=ck).run()
    assert info.value.reason == "unreadable" and str(path) in info.value.message
    assert path.read_bytes() == b"\0" * 2048


def test_a_state_the_server_could_not_import_is_refused_at_the_checkpoint(tmp_path):
    from railcosim.protocol.codec import Limits

    cfg = _config("jacobi", 0, None)
    eps = _local()
    eps["lower"] = LocalEndpoint(OscillatorSolver(), "lower", limits=Limits(max_arrays=2))
    with pytest.raises(CheckpointError) as info:
        Cosimulation(cfg, eps, results=ResultsWriter(tmp_path / "r.h5"), progress=False,
                     checkpoint_every=EVERY).run()
    assert info.value.reason == "capability" and "max_arrays = 2" in info.value.message


# ---- generic state capture ---------------------------------------------------------------


def test_the_alarm_state_is_captured_generically_and_continues_exactly():
    rng = np.random.default_rng(1)
    series = [{"x": np.exp(0.3 * n) * (1 + 0.1 * rng.random(3))} for n in range(120)]
    a, b = _alarm(), _alarm()
    for n in range(60):
        a.update(n * 1e-2, series[n], 0.0, 0.0)
    meta, arrays = encode(a.state_dict(), classes=STATE_CLASSES)  # as a checkpoint stores it
    b.load_state_dict(decode(msgpack.unpackb(msgpack.packb(meta)), arrays,
                             classes=STATE_CLASSES))
    assert b._series.keys() == a._series.keys() and b._n == a._n == 60
    for n in range(60, 120):
        va, vb = a.update(n * 1e-2, series[n], 0.0, 0.0), b.update(n * 1e-2, series[n], 0.0, 0.0)
        assert va == vb
    assert not a.verdict.stable and a.rates == b.rates


def test_a_component_that_grows_a_non_plain_attribute_fails_naming_it():
    class Monitor:
        def __init__(self):
            self.work = {"upper": 1.0}
            self.window = [np.zeros(2)]

    m = Monitor()
    state = capture(m)
    assert set(state) == {"work", "window"}
    m.cache = object()
    with pytest.raises(StateCaptureError, match=r"Monitor\.cache: a object"):
        capture(m)
    with pytest.raises(StateCaptureError, match=r"lacks \['cache'\]"):
        restore(m, state)
