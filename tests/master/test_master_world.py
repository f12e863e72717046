"""``railcosim.World``: a co-simulation built in code from in-process, spawned or remote
solvers (master/world.py).

::

    World(t_end, H, coupling, scheme)
      .add("upper", OscillatorSolver())                       in-process (LocalEndpoint)
      .add("lower", spawn=[python, -m, railcosim.oscillator_server])   a server process
      .run(results=...)

Checked against the two-mass oscillator's exact solution (matrix exponential): the
zeroth-order-hold coupling converges at first order in H, so halving H halves the error
(the log2 ratio within 0.15 of 1); an in-process and a spawned solver give bit-identical
records; and every misuse is a SetupError naming what is wrong, before any solver runs.
"""

from __future__ import annotations

import itertools
import math
import sys

import h5py
import numpy as np
import pytest
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.reference import exact_solution
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.errors import SetupError

import railcosim

SERVER = [sys.executable, "-m", "railcosim.oscillator_server", "--log-level", "WARNING"]
MODEL = OscillatorParams().to_mapping()


def _error(result) -> float:
    rec = result.record
    z = exact_solution(OscillatorParams(), rec.times)
    x1 = rec.output("upper", "sleeper_motion")[:, 0, 0]
    x2 = rec.output("lower", "ground_motion")[:, 0, 0]
    return float(max(np.max(np.abs(x1 - z[:, 0])), np.max(np.abs(x2 - z[:, 2]))))


def _world(H: float, **kw) -> railcosim.World:
    return railcosim.World(t_end=1.0, macro_step=H, coupling="x-t", scheme="gauss-seidel", **kw)


def test_in_process_world_converges_to_the_exact_solution_at_first_order():
    errors = []
    for H in (2e-3, 1e-3, 5e-4):
        world = _world(H).add("upper", OscillatorSolver(), model=MODEL)
        world.add("lower", OscillatorSolver(), model=MODEL)
        result = world.run()
        assert result.record.n_done == round(1.0 / H)
        errors.append(_error(result))
    slopes = [math.log2(a / b) for a, b in itertools.pairwise(errors)]
    assert all(abs(s - 1.0) < 0.15 for s in slopes), (errors, slopes)


def test_spawned_and_in_process_solvers_give_the_same_run(tmp_path):
    local = _world(1e-3, order=1).add("upper", OscillatorSolver(), model=MODEL)
    local.add("lower", OscillatorSolver(), model=MODEL)
    a = local.run()
    mixed = _world(1e-3, order=1).add("upper", OscillatorSolver(), model=MODEL)
    mixed.add("lower", spawn=SERVER, model=MODEL)
    path = tmp_path / "mixed.h5"
    b = mixed.run(results=path, metadata={"what": "test"})
    for role, var in (("upper", "sleeper_motion"), ("lower", "ground_motion"),
                      ("upper", "ballast_force")):
        assert np.array_equal(a.record.output(role, var), b.record.output(role, var))
    with h5py.File(path, "r") as f:  # the file holds the same run
        assert f.attrs["status"] == "completed"
        assert np.array_equal(f["outputs/lower/ground_motion"][()],
                              a.record.output("lower", "ground_motion"))


def test_a_running_server_is_driven_and_left_running(tmp_path):
    from railcosim.protocol.client import SolverClient
    from railcosim.protocol.testing import spawn_server

    with spawn_server(SERVER, 60) as (address, proc):
        world = _world(1e-2).add("upper", OscillatorSolver(), model=MODEL)
        world.add("lower", address, model=MODEL)
        result = world.run()
        assert result.record.n_done == 100
        assert proc.poll() is None  # not ours to stop
        probe = SolverClient(address, "probe")
        try:
            assert probe.ping().result["state"] in ("NEW", "FINALIZED")
        finally:
            probe.close()


@pytest.mark.parametrize(("make", "message"), [
    (lambda: _world(1e-3).add("middle", OscillatorSolver()), "role 'middle'"),
    (lambda: _world(1e-3).add("upper", OscillatorSolver()).add("upper", OscillatorSolver()),
     "already has a solver"),
    (lambda: _world(1e-3).add("upper"), "exactly one"),
    (lambda: _world(1e-3).add("upper", OscillatorSolver(), spawn=SERVER), "exactly one"),
    (lambda: _world(1e-3).add("upper", 42), "got int"),
    (lambda: _world(1e-3).add("upper", spawn=[]), "needs a command"),
    (lambda: _world(1e-3).add("upper", OscillatorSolver()).run(), "no solver for role(s)"),
    (lambda: railcosim.World(t_end=1.0, macro_step=0.3), "integer multiple"),
    (lambda: railcosim.World(t_end=1.0, macro_step=1e-3, coupling="x-y"), "coupling"),
])
def test_misuse_is_a_setup_error_naming_it(make, message):
    with pytest.raises(SetupError, match=None) as info:
        make()
    assert message in str(info.value), str(info.value)


def test_a_solver_refusing_its_model_fails_the_run_at_set_up():
    world = _world(1e-3).add("upper", OscillatorSolver(), model={**MODEL, "m1": -1.0})
    world.add("lower", OscillatorSolver(), model=MODEL)
    with pytest.raises(SetupError, match="m1"):
        world.run()


def test_an_existing_results_file_is_refused_before_any_server_starts(tmp_path):
    from railcosim.master.results import ResultsFileError

    path = tmp_path / "run.h5"
    path.write_bytes(b"an earlier run's results, or anything else")
    marker = tmp_path / "server-started"
    world = _world(1e-2).add("upper", OscillatorSolver(), model=MODEL)
    world.add("lower", spawn=[sys.executable, "-c", f"open({str(marker)!r}, 'w')"], model=MODEL)
    with pytest.raises(ResultsFileError, match="already exists") as info:
        world.run(results=path)
    assert info.value.path == path and isinstance(info.value, SetupError)
    assert not marker.exists(), "a server was spawned for a run whose file is refused"
    assert path.read_bytes() == b"an earlier run's results, or anything else"
    local = _world(1e-2).add("upper", OscillatorSolver(), model=MODEL)
    local.add("lower", OscillatorSolver(), model=MODEL)
    assert local.run(results=path, overwrite=True).record.n_done == 100
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"
