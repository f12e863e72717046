"""Master fault handling over real sockets: killed server, hung server, error reply.

::

    mass1 (healthy oscillator)  <-->  master  <-->  mass2 (variant: fault at step 3)

Each fault gives the typed error naming the server ("mass2"), its endpoint,
op "step" and macro step 3, and the results file is closed with status
"failed: ..." and holds the three completed steps (t0 + 3 rows).
"""

from __future__ import annotations

import contextlib
import time

import h5py
import pytest
from master_servers import OSCILLATOR_ARGV, VARIANT_ARGV
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.results import ResultsWriter
from railcosim.master.schemes import SCHEMES
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.protocol.client import SolverClient, Timeouts
from railcosim.protocol.errors import (
    DeadlineExceeded,
    ErrorCode,
    RemoteRunError,
    RunError,
    ServerLost,
)
from railcosim.protocol.testing import spawn_server

AT_STEP = 3
STEP_DEADLINE = 1.0  # s, for the faulty server
EXPECTED = {"kill": ServerLost, "hang": DeadlineExceeded, "error": RemoteRunError}


@pytest.fixture(scope="module")
def healthy_upper():
    with spawn_server(OSCILLATOR_ARGV, timeout=60.0) as (address, _):
        # Jacobi gathers both replies under one deadline, the larger of the two
        # servers' step deadlines (railcosim.protocol.client.gather): give both the same.
        client = SolverClient(address, "mass1", timeouts=Timeouts(step=STEP_DEADLINE))
        yield client
        client.close()


@contextlib.contextmanager
def faulty_lower(fault):
    argv = [*VARIANT_ARGV, "--fault", fault, "--at-step", str(AT_STEP)]
    with spawn_server(argv, timeout=60.0) as (address, proc):
        client = SolverClient(address, "mass2", timeouts=Timeouts(step=STEP_DEADLINE))
        try:
            yield client, proc
        finally:
            client.close()


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
@pytest.mark.parametrize("fault", sorted(EXPECTED))
def test_fault_is_typed_named_and_results_keep_completed_steps(
    healthy_upper, tmp_path, fault, scheme
):
    p = OscillatorParams().to_mapping()
    cfg = CosimConfig(t_end=0.01, H=1e-3, scheme=scheme, order=1, models={"upper": p, "lower": p})
    path = tmp_path / "run.h5"
    with faulty_lower(fault) as (lower, proc):
        sim = Cosimulation(
            cfg,
            {"upper": healthy_upper, "lower": lower},
            results=ResultsWriter(path),
            progress=False,
        )
        t0 = time.monotonic()
        with pytest.raises(RunError) as ei:
            sim.run()
        elapsed = time.monotonic() - t0
        if fault == "kill":
            proc.wait(timeout=10)
    err = ei.value
    assert isinstance(err, EXPECTED[fault]), repr(err)
    assert (err.server, err.endpoint, err.op, err.macro_step) == (
        "mass2",
        lower.address,
        "step",
        AT_STEP,
    )
    assert "mass2" in str(err) and f"macro step {AT_STEP}" in str(err)
    if fault == "error":
        assert err.code == ErrorCode.SOLVER_FAILURE
        assert "matrix is singular" in str(err)
    if fault == "kill":
        # the socket monitor reports a dead peer at once, not after the deadline
        assert elapsed < STEP_DEADLINE + 4.0
    if fault == "hang":
        assert elapsed >= STEP_DEADLINE
    with h5py.File(path, "r") as f:
        status = str(f.attrs["status"])
        assert status.startswith("failed: ") and "mass2" in status, status
        assert f["time"].shape == (AT_STEP + 1,)
        assert f["outputs/upper/sleeper_motion"].shape[0] == AT_STEP + 1
        assert f["outputs/lower/ground_motion"].shape[0] == AT_STEP + 1
        assert f["stats/lower/wall_end"].shape == (AT_STEP,)
    # the master finalized the surviving server's session: ready for the next run
    assert healthy_upper.ping().result["state"] == "FINALIZED"
