"""Faults seen from the deployed master CLI: servers killed, frozen, hung, restarted; master killed.

::

    railcosim oscillator --upper EP1 --lower EP2  (master subprocess, stderr logged)
        |                     |
    mass1: healthy        mass2: fault_server.py (5 ms per step, or a hang at step 5)
                          <- SIGKILL / SIGSTOP / restart at the same port, from the test

Complements tests/master/test_master_faults.py (in-process Cosimulation against
a server that kills itself, hangs or fails at step 3, both schemes) and
tests/protocol/test_sockets.py (client-level kill/stop/hang): here the master
is the real command line, the fault comes from outside at an arbitrary
macro step, and each test checks what an operator sees:

* the master exits non-zero with an error naming the server, its endpoint,
  the op and the macro step N at which it failed;
* the results file is readable: status "failed: ...", the N completed steps
  (N + 1 rows with t_0), every value finite, times on the macro grid;
* the detection time (from the master's own log timestamps): a killed server
  within 2 s, a frozen one by heartbeat within 2-3 s (timeout 2 s after a
  PING every 0.5 s), a hung step at the per-step deadline;
* no process is left behind (every process the test starts carries a tag in
  its environment; none is alive at the end).

A server restarted at the same address right after a kill is never taken
for the old one: the master fails on the lost connection, and a client that
reconnects to the fresh process without noticing gets WRONG_STATE from its
state machine (it is NEW), never a step.

A killed or frozen *master* is noticed by the servers (TCP close, resp. their
own heartbeat), logged, and after ``--idle-timeout`` the session is dropped:
the server exits (``--exit-after-session``) or accepts a new master. Servers a
local master spawned itself exit with it (``--exit-with-parent``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time

import h5py
import numpy as np
import pytest
import zmq
from deploy_support import (
    HERE,
    OSC_ARGV,
    PY,
    H,
    Master,
    check_failure,
    check_results,
    free_port,
    log_time,
    new_tag,
    spawn_all,
    tagged_env,
    tagged_processes,
    wait_for_log,
    wait_no_tagged_processes,
    wait_running,
)
from railcosim.oscillator_server.solver import example_configure
from railcosim.protocol.client import SolverClient, Timeouts
from railcosim.protocol.codec import decode_reply, encode_request
from railcosim.protocol.errors import CosimError, ErrorCode, RemoteRunError, ServerLost
from railcosim.protocol.solver import CouplingSpec
from railcosim.protocol.testing import spawn_server
from railcosim.protocol.transport import Heartbeat, make_dealer

FAULT_ARGV = [PY, str(HERE / "fault_server.py"), "--log-level", "INFO"]
SLOW = [*FAULT_ARGV, "--step-delay", "0.005"]
STEP_DEADLINE = 1.0  # s, --step-timeout of the hang test


@pytest.fixture(scope="module")
def healthy_upper(tmp_path_factory):
    """mass1, shared: a session a failed master leaves is dropped 0.5 s after it is gone."""
    tag = new_tag()
    log = tmp_path_factory.mktemp("upper") / "upper.log"
    argv = [*OSC_ARGV, "--idle-timeout", "0.5"]
    with spawn_server(argv, timeout=60, env=tagged_env(tag), log_file=log) as (ep, _):
        yield ep
    assert wait_no_tagged_processes(tag) == []


@contextlib.contextmanager
def lower_server(tmp_path, tag, argv=SLOW, bind="tcp://127.0.0.1:*", log="lower.log"):
    log = tmp_path / log
    with spawn_server(argv, timeout=60, env=tagged_env(tag), log_file=log, bind=bind) as (ep, p):
        yield ep, p, log


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGSTOP"])
def test_server_killed_or_frozen_mid_run_is_detected_named_and_results_kept(
    healthy_upper, tmp_path, sig
):
    tag = new_tag()
    bind = f"tcp://127.0.0.1:{free_port()}"  # fixed: a new server is started at the same address
    with contextlib.ExitStack() as stack:
        lower, proc, _ = stack.enter_context(lower_server(tmp_path, tag, bind=bind))
        master = Master(tmp_path, tag, healthy_upper, lower, "--step-timeout", "30")
        stack.callback(master.kill)
        wait_running(lower)
        os.kill(proc.pid, getattr(signal, sig))
        t_fault = time.time()
        if sig == "SIGKILL":
            # Restarted at once at the same address (a supervisor would): the master must
            # not carry on with this fresh, unconfigured solver as if it were the old one.
            restarted = lower_server(tmp_path, tag, bind=bind, log="restarted.log")
            again, _, _ = stack.enter_context(restarted)
            assert again == lower
        rc, _ = master.wait()
        if sig == "SIGKILL":
            with SolverClient(again, "probe") as probe:
                assert probe.ping().result == {"state": "NEW", "t": None}
    assert rc == 1, master.stderr
    n = check_failure(master, "mass2", lower)
    assert n >= 20  # it failed mid-run, after the steps wait_running saw
    detected = log_time(master.stderr, "WARNING railcosim.protocol.client: mass2 at") - t_fault
    if sig == "SIGKILL":
        # The TCP connection closes with the process: the socket monitor sees it at once.
        assert detected < 2.0, detected
    else:
        # A frozen process keeps its TCP connection open: only the heartbeat can tell
        # (PING every 0.5 s, dropped 2 s after the last traffic). The step deadline is
        # 30 s, so a detection in 1.5-3 s is the heartbeat's.
        assert 1.5 <= detected <= 3.0, detected
    check_results(master.results, n)
    assert wait_no_tagged_processes(tag) == []


def test_server_hung_in_step_is_detected_at_the_step_deadline(healthy_upper, tmp_path):
    tag = new_tag()
    argv = [*FAULT_ARGV, "--hang-at-step", "5"]
    with lower_server(tmp_path, tag, argv) as (lower, _, log):
        master = Master(tmp_path, tag, healthy_upper, lower, "--step-timeout", str(STEP_DEADLINE))
        try:
            rc, t_exit = master.wait()
        finally:
            master.kill()
        t_hang = log_time(log.read_text(), "hanging in step 5")
    assert rc == 1, master.stderr
    assert check_failure(master, "mass2", lower) == 5
    assert f"no reply within the {STEP_DEADLINE:g} s deadline" in master.stderr
    # Timestamps of two processes, 1 ms resolution: the deadline itself is the lower bound;
    # the upper one leaves 2 s for writing the results file and exiting on a loaded machine.
    assert STEP_DEADLINE - 0.01 <= t_exit - t_hang <= STEP_DEADLINE + 2.0, t_exit - t_hang
    check_results(master.results, 5)
    assert wait_no_tagged_processes(tag) == []


def _session(client, role="lower"):
    payload = example_configure("x-t", role, 1)
    client.hello()
    client.configure(payload["model"], CouplingSpec.from_wire(payload["coupling"]))
    client.initialize(0.0)
    return np.zeros((2, 1))


def test_a_client_reconnected_to_a_restarted_server_gets_an_error_not_a_step(tmp_path):
    # Below the CLI: a raw DEALER (a master without a socket monitor, e.g. written in
    # another language), then a SolverClient, each in a session when its server is
    # replaced by a fresh process at the same address. ZeroMQ reconnects both silently;
    # without a monitor the fresh server's state machine refuses the step (it is NEW),
    # with one the client reports the lost connection, or the same refusal.
    tag = new_tag()
    bind = f"tcp://127.0.0.1:{free_port()}"
    payload = example_configure("x-t", "lower", 1)
    u = np.zeros((2, 1))
    raw = make_dealer(zmq.Context.instance(), bind, heartbeat=Heartbeat())

    session: dict[str, str | None] = {}  # the session token (protocol 1.3), once issued

    def raw_call(rid, op, args=None, arrays=None):
        raw.send_multipart(encode_request(rid, op, args, arrays, session=session.get("token")))
        assert raw.poll(5000), f"no reply to {op}"
        reply = decode_reply(raw.recv_multipart())
        if reply.ok and op == "configure":
            session["token"] = reply.session
        return reply

    try:
        with lower_server(tmp_path, tag, FAULT_ARGV, bind=bind) as (_, proc, _):
            assert raw_call(1, "hello", {"protocol": [1, 0]}).ok
            assert raw_call(2, "configure", payload).ok
            assert raw_call(3, "initialize", {"t0": 0.0}).ok
            proc.kill()
            proc.wait()
        with lower_server(tmp_path, tag, FAULT_ARGV, bind=bind, log="2.log") as (ep, proc, _):
            time.sleep(0.5)  # the DEALER reconnects to the new process meanwhile
            step = {"t": 0.0, "H": H, "order": 1}
            reply = raw_call(4, "step", step, {"ballast_force": u})
            assert not reply.ok and reply.error["code"] == ErrorCode.WRONG_STATE
            assert reply.error["details"]["state"] == "NEW"
            raw.close(0)
            client = SolverClient(ep, "mass2", timeouts=Timeouts(default=5.0, step=5.0))
            _session(client)
            client.step(0.0, H, {"ballast_force": u})
            proc.kill()
            proc.wait()
        with lower_server(tmp_path, tag, FAULT_ARGV, bind=bind, log="3.log") as (again, _, _):
            time.sleep(0.5)
            with pytest.raises(CosimError) as info:
                client.step(H, H, {"ballast_force": u})
            err = info.value
            assert isinstance(err, ServerLost) or (
                isinstance(err, RemoteRunError) and err.code == ErrorCode.WRONG_STATE
            ), repr(err)
            assert (err.server, err.op) == ("mass2", "step")
            client.close()
            with SolverClient(again, "probe") as probe:
                assert probe.ping().result == {"state": "NEW", "t": None}
    finally:
        raw.close(0)
    assert wait_no_tagged_processes(tag) == []


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGSTOP"])
def test_master_killed_or_frozen_servers_notice_and_exit_or_accept_a_new_master(tmp_path, sig):
    tag = new_tag()
    upper_log, lower_log = tmp_path / "upper.log", tmp_path / "lower.log"
    once = [*OSC_ARGV, "--idle-timeout", "1", "--exit-after-session"]
    accepting = [*SLOW, "--idle-timeout", "1"]
    env = tagged_env(tag)
    with contextlib.ExitStack() as stack:
        (upper, upper_proc), (lower, lower_proc) = spawn_all(
            stack,
            [
                spawn_server(once, timeout=60, env=env, log_file=upper_log),
                spawn_server(accepting, timeout=60, env=env, log_file=lower_log),
            ],
        )
        master = Master(tmp_path, tag, upper, lower, "--step-timeout", "30")
        try:
            wait_running(lower)
            os.kill(master.proc.pid, getattr(signal, sig))
            t_fault = time.time()
            # The server started for one session exits cleanly once it drops it ...
            assert upper_proc.wait(timeout=15) == 0
            text = wait_for_log(upper_log, "exiting (on_session_end='exit')")
            assert "connection of the session owner" in text and "abandoned" in text
            # ... the other returns to accepting a new master.
            text = wait_for_log(lower_log, "ready for a new master")
            noticed = log_time(text, "connection of the session owner") - t_fault
            if sig == "SIGKILL":
                assert noticed < 1.0, noticed  # the TCP connection closed with the process
            else:
                assert 1.5 <= noticed <= 3.0, noticed  # the server's heartbeat timed out
            # Dropped once the connection is gone and the master silent for idle_timeout
            # (1 s; its last request came before the fault): max(noticed, 1 s) at the earliest.
            dropped = log_time(text, "ready for a new master") - t_fault
            assert max(noticed, 1.0 - 0.01) <= dropped <= max(noticed, 1.0) + 1.0, dropped
            assert lower_proc.poll() is None
            with SolverClient(lower, "new-master") as c:
                u = _session(c)
                assert c.step(0.0, H, {"ballast_force": u}).result["t"] == pytest.approx(H)
                c.finalize()
        finally:
            master.kill()
    # The dead master's results: readable, still marked running, consistent up to its last
    # flush (rows are flushed every second; a kill outside that flush loses only the buffer).
    with h5py.File(master.results, "r") as f:
        assert f.attrs["status"] == "running"
        rows = f["time"].shape[0]
        assert f["outputs/lower/ground_motion"].shape[0] == rows
        if rows > 1:  # the step datasets appear with the first flushed step
            assert f["inputs/lower/ballast_force"].shape[0] == rows - 1
    assert wait_no_tagged_processes(tag) == []


def test_servers_spawned_by_a_killed_local_master_do_not_outlive_it(tmp_path):
    tag = new_tag()
    master = Master(tmp_path, tag, None, None)
    try:
        deadline = time.monotonic() + 60
        while not (master.results.exists() and len(tagged_processes(tag)) >= 3):
            assert master.proc.poll() is None, master.stderr
            assert time.monotonic() < deadline, "the local master did not start its servers"
            time.sleep(0.05)
        time.sleep(0.5)  # mid-run
        master.proc.send_signal(signal.SIGKILL)
    finally:
        master.kill()
    # Both oscillator servers (--exit-with-parent) see their parent gone and exit.
    assert wait_no_tagged_processes(tag, timeout=5.0) == []
