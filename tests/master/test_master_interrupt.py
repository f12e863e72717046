"""Interrupts of ``railcosim oscillator`` and of the engine: Ctrl-C (SIGINT) and SIGTERM
(``docker stop``, ``timeout``) alike.

* the command over real sockets (both servers spawned): exit 130 resp. 143, never
  click's "Aborted!"; the results file closed "interrupted", readable, whole steps; both
  sessions finalized, as the message says; the servers stopped;
* in process (Cosimulation over fake endpoints): the interrupt's clean-up finalizes
  every session it started, under the short deadline even when a server never
  answers, and says so on the RunInterrupted; a signal that lands during a step's
  bookkeeping waits for its end.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from master_fakes import DirectEndpoint, ScriptedSolver
from railcosim.master import interrupts
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.interrupts import RunInterrupted, deferred, interrupt_signals
from railcosim.master.results import ResultsWriter


def children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(x) for x in (task / "children").read_text().split()}
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def rows(path: Path) -> int:
    """Macro grid rows on disk (0 while the file is claimed but not begun, or mid-write)."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            return f["time"].shape[0] if "time" in f else 0
    except OSError:
        return 0


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_servers_finalizes_sessions_and_marks_the_file(tmp_path, sig, status):
    path = tmp_path / "run.h5"
    proc = subprocess.Popen(
        [sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING",
         "oscillator", "--t-end", "1000", "-H", "1e-3", "-o", str(path), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 60
        kids: set[int] = set()
        while time.monotonic() < deadline:  # running: both servers up, steps in the file
            kids = children(proc.pid)
            if len(kids) >= 2 and rows(path) > 1:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        assert len(kids) >= 2 and rows(path) > 1, proc.stderr.read() if proc.poll() else kids
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == status, err
    assert "Aborted!" not in err
    assert f"interrupted by {signal.Signals(sig).name} after " in err, err
    assert "mass1 (tcp://" in err and "mass2 (tcp://" in err and err.count(") finalized") == 2
    assert "the servers this run spawned (mass1, mass2) stopped" in err
    for pid in kids:
        assert not alive(pid), f"server {pid} still running after {signal.Signals(sig).name}"
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "interrupted"
        n = f["time"].shape[0]
        assert n >= 2
        # Whole steps: every series of the step has its row, on the macro grid.
        assert f["outputs/lower/ground_motion"].shape[0] == n
        assert f["inputs/lower/ballast_force"].shape[0] == n - 1
        assert f["steps/t_start"].shape[0] == n - 1
        assert np.allclose(f["time"][()], 1e-3 * np.arange(n), rtol=0, atol=1e-12)


# ---- in process ------------------------------------------------------------------------------


class Interrupting(ScriptedSolver):
    """Raises what Ctrl-C raises at its ``at``-th step (the master's wait for it, in effect)."""

    def __init__(self, at: int, **kw):
        super().__init__(**kw)
        self.at = at

    def _step_impl(self, t, H, inputs):
        if len(self.received) == self.at:
            raise KeyboardInterrupt
        return super()._step_impl(t, H, inputs)


class Silent(DirectEndpoint):
    """A server that takes its finalize and never answers it (busy, or gone quiet)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.waited: list[float | None] = []

    def send(self, op, args, arrays):
        if op == "finalize":
            self._id += 1
            return self._id
        return super().send(op, args, arrays)

    def receive(self, request_id, timeout=None):
        if request_id not in self._pending:
            from railcosim.protocol.errors import DeadlineExceeded

            self.waited.append(timeout)
            raise DeadlineExceeded(f"no reply within the {timeout:.3g} s deadline",
                                   server=self.name, op="finalize")
        return super().receive(request_id, timeout)


def test_an_interrupt_closes_the_file_and_finalizes_every_session(tmp_path):
    lower = Interrupting(at=3)
    upper = ScriptedSolver()
    eps = {"upper": DirectEndpoint("vehicle", upper), "lower": Silent("soil", lower)}
    path = tmp_path / "run.h5"
    sim = Cosimulation(CosimConfig(t_end=1.0, H=0.1), eps, progress=False,
                       results=ResultsWriter(path), interrupt_timeout=0.5)
    with pytest.raises(RunInterrupted) as info:
        sim.run()
    exc = info.value
    assert exc.signum == signal.SIGINT and exc.exit_status == 130 and exc.steps_done == 3
    assert exc.sessions["vehicle (direct:ScriptedSolver)"] == "finalized"
    assert exc.sessions["soil (direct:Interrupting)"].startswith("not finalized: ")
    assert eps["lower"].waited and 0.0 < eps["lower"].waited[0] <= 0.5
    assert [c[0] for c in eps["upper"].calls].count("finalize") == 1
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "interrupted"
        assert f["time"].shape == (4,)  # t0 + the 3 steps before the interrupt


def test_a_signal_during_bookkeeping_waits_for_its_end():
    seen = []
    with interrupt_signals(), pytest.raises(RunInterrupted) as info:
        with deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # the handler runs here, and must not raise
            seen.append("bookkeeping done")
        seen.append("not reached")
    assert seen == ["bookkeeping done"]
    assert info.value.signum == signal.SIGTERM and info.value.exit_status == 143
    # Outside the block the handlers are what they were.
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    assert interrupts._active is None


def test_a_second_signal_does_not_cut_the_clean_up_short():
    done = []
    with interrupt_signals(), pytest.raises(RunInterrupted):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
        finally:  # the clean-up: a second Ctrl-C is logged and ignored
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            done.append("cleaned up")
    assert done == ["cleaned up"]


def _signal_after_first_frame(monkeypatch, signum):
    """send_frames through a backend that records each frame's flags and signals the
    process once the first frame is out, where a handler would run."""
    import zmq
    from railcosim.protocol import transport

    sent = []

    def backend(socket, frame, flags, copy):
        sent.append((bytes(frame), bool(flags & zmq.SNDMORE)))
        if len(sent) == 1:
            os.kill(os.getpid(), signum)
            time.sleep(0.05)  # the Python handler runs before the next frame's call

    monkeypatch.setattr(transport, "_backend_send", backend)
    return transport, sent


def test_a_signal_between_the_frames_of_a_message_waits_for_the_last(monkeypatch):
    transport, sent = _signal_after_first_frame(monkeypatch, signal.SIGTERM)
    frames = [b"header", b"array-1", b"array-2"]
    with interrupt_signals(), pytest.raises(RunInterrupted) as info:
        transport.send_frames(None, frames)
    # Whole: every frame sent, all but the last with SNDMORE, then the interrupt.
    assert sent == [(b"header", True), (b"array-1", True), (b"array-2", False)]
    assert info.value.signum == signal.SIGTERM
    assert transport._send_guard is None  # the guard is the block's only


def test_without_the_guard_a_signal_cuts_a_message_in_half(monkeypatch):
    # What the guard prevents: Python's own Ctrl-C, between two frames.
    transport, sent = _signal_after_first_frame(monkeypatch, signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        transport.send_frames(None, [b"header", b"array-1", b"array-2"])
    assert sent == [(b"header", True)]  # SNDMORE pending: the next send would append to it
