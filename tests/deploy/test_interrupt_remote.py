"""An interrupted master frees the remote servers it drove: the next master runs at once.

::

    railcosim oscillator --upper EP1 --lower EP2   (master subprocess)
        |                     |
    mass1, mass2: oscillator servers the test started (idle timeout 300 s, the default)
        <- SIGINT (Ctrl-C) or SIGTERM (docker stop, timeout) to the master, mid-run

Without the interrupt's clean-up the servers keep the dead master's session for their
idle timeout: RUNNING to a probe, BUSY to any other master for five minutes, while the
master said "servers stopped". Here, each case checks what an operator sees:

* the master exits 130 (SIGINT) resp. 143 (SIGTERM) within seconds, and says what it
  did: the results file closed as interrupted, both sessions finalized;
* the results file: status "interrupted", whole steps on the macro grid;
* a fresh client's ping finds both servers FINALIZED (not BUSY, not RUNNING), and a new
  master's run on the same servers completes at once;
* no process is left behind.
"""

from __future__ import annotations

import contextlib
import signal
import time

import h5py
import numpy as np
import pytest
from deploy_support import (
    OSC_ARGV,
    H,
    Master,
    new_tag,
    spawn_all,
    tagged_env,
    wait_no_tagged_processes,
    wait_running,
)
from railcosim.protocol.client import SolverClient, Timeouts
from railcosim.protocol.testing import spawn_server


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_master_finalizes_remote_sessions_and_the_servers_take_the_next(
        tmp_path, sig, status):
    tag = new_tag()
    env = tagged_env(tag)
    with contextlib.ExitStack() as stack:
        (upper, upper_proc), (lower, lower_proc) = spawn_all(stack, [
            spawn_server(OSC_ARGV, timeout=60, env=env, log_file=tmp_path / "upper.log"),
            spawn_server(OSC_ARGV, timeout=60, env=env, log_file=tmp_path / "lower.log"),
        ])
        first = tmp_path / "first"
        first.mkdir()
        master = Master(first, tag, upper, lower, "--step-timeout", "30")
        stack.callback(master.kill)
        wait_running(lower, min_t=0.05)
        master.proc.send_signal(sig)
        t_signal = time.monotonic()
        rc, _ = master.wait(timeout=20)
        took = time.monotonic() - t_signal
        assert rc == status, master.stderr
        assert took < 5.0, took  # the finalize deadline is 2 s; nothing waits longer
        err = master.stderr
        assert f"interrupted by {signal.Signals(sig).name} after " in err, err
        assert f"mass1 ({upper}) finalized" in err and f"mass2 ({lower}) finalized" in err, err
        assert "spawned" not in err.split("interrupted by")[-1]  # nothing of ours to stop
        for ep in (upper, lower):
            with SolverClient(ep, "probe", timeouts=Timeouts(default=2.0)) as probe:
                state = probe.ping().result["state"]
            assert state in ("FINALIZED", "GREETED"), (ep, state)
        assert upper_proc.poll() is None and lower_proc.poll() is None  # not ours to stop

        second = tmp_path / "second"
        second.mkdir()
        again = Master(second, tag, upper, lower, "--step-timeout", "30", t_end=0.2)
        stack.callback(again.kill)
        rc, _ = again.wait(timeout=30)
        assert rc == 0, again.stderr
        assert "BUSY" not in again.stderr

    with h5py.File(master.results, "r") as f:
        assert f.attrs["status"] == "interrupted"
        t = f["time"][()]
        assert t.size >= 2 and np.allclose(t, H * np.arange(t.size), rtol=0, atol=1e-12)
        assert f["inputs/lower/ballast_force"].shape[0] == t.size - 1
    with h5py.File(again.results, "r") as f:
        assert f.attrs["status"] == "completed" and f["time"].shape == (201,)
    assert wait_no_tagged_processes(tag) == []
