"""The protocol over real sockets: loopback, ephemeral ports, servers in subprocesses."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
from proto_decay import CONFORMANCE_COUPLING, CONFORMANCE_MODEL
from railcosim.protocol.client import SolverClient, Timeouts, gather
from railcosim.protocol.codec import decode_reply, encode_request
from railcosim.protocol.errors import (
    DeadlineExceeded,
    ErrorCode,
    RemoteRunError,
    RemoteSetupError,
    RunError,
    ServerLost,
    ServerUnreachable,
    SetupError,
)
from railcosim.protocol.testing import ServerStartError, spawn_server
from railcosim.protocol.transport import Heartbeat, make_dealer

SERVER = [sys.executable, str(Path(__file__).with_name("proto_decay.py"))]
N = CONFORMANCE_MODEL["n_points"]
H = 0.01
MAX_BYTES = 65536


def _u(scale=1.0):
    return {"ballast_force": scale * np.ones((3, N))}


@pytest.fixture(scope="module")
def shared():
    """One server for the tests that leave it FINALIZED (or never configure)."""
    with spawn_server([*SERVER, "--max-message-bytes", str(MAX_BYTES)]) as (ep, _proc):
        yield ep


@pytest.fixture
def client(shared):
    c = SolverClient(shared, "decay", timeouts=Timeouts(connect=5, step=5, default=5))
    yield c
    # Free the session for the next test whatever happened.
    if not c._closed and c._lost is None:
        try:
            if c.ping().result["state"] in ("CONFIGURED", "RUNNING"):
                c.finalize()
        except Exception:
            pass
    c.close()


class RawPeer:
    """A DEALER that sends hand-made frames (the conformance kit does the same), and the
    session token of its last configure with every request, as a master does."""

    def __init__(self, endpoint, routing_id=None):
        self.sock = make_dealer(zmq.Context.instance(), endpoint, heartbeat=Heartbeat(),
                                routing_id=routing_id)
        self.next_id = 1
        self.session = None

    def frames(self, op, args=None, arrays=None, rid=None):
        if rid is None:
            rid, self.next_id = self.next_id, self.next_id + 1
        return encode_request(rid, op, args, arrays, session=self.session)

    def request(self, frames, timeout=5.0):
        self.sock.send_multipart(frames)
        if not self.sock.poll(int(timeout * 1000)):
            raise AssertionError("no reply")
        rep = decode_reply(self.sock.recv_multipart())
        if rep.ok and rep.op == "configure":
            self.session = rep.session
        return rep

    def __call__(self, op, args=None, arrays=None, **kw):
        return self.request(self.frames(op, args, arrays, **kw))

    def close(self):
        self.sock.close(0)


def _session(c, **model):
    c.hello()
    c.configure({**CONFORMANCE_MODEL, **model}, CONFORMANCE_COUPLING)
    return c.initialize(0.0)


def test_normal_sequence_over_sockets(client):
    hello = client.hello().result
    assert hello["protocol"] == [1, 4] and hello["limits"]["max_message_bytes"] == MAX_BYTES
    assert hello["limits"]["heartbeat_ivl"] > 0
    rep = client.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    assert rep.result["n_points"] == N
    np.testing.assert_array_equal(rep.arrays["point_positions"], 0.6 * np.arange(N))
    client.initialize(0.0)
    t = 0.0
    for _ in range(3):
        rep = client.step(t, H, _u())
        t += H
        assert rep.result["t"] == pytest.approx(t)
        s = rep.stats
        assert s.microsteps == 1 and s.wall_start <= s.wall_end and s.wall_time >= 0
    out = client.outputs()
    assert out.arrays["ground_motion"].tobytes() == rep.arrays["ground_motion"].tobytes()
    assert client.finalize().result["summary"]["steps"] == 3


def test_wrong_state_for_every_op_over_sockets(client):
    client.hello()  # GREETED: everything but hello/ping/configure/shutdown is refused
    calls = {
        "initialize": lambda: client.initialize(0.0),
        "step": lambda: client.step(0.0, H, _u()),
        "save": lambda: client.save("a"),
        "restore": lambda: client.restore("a"),
        "outputs": lambda: client.outputs(),
        "finalize": lambda: client.finalize(),
    }
    for op, call in calls.items():
        with pytest.raises((RemoteSetupError, RemoteRunError)) as info:
            call()
        e = info.value
        assert e.code == ErrorCode.WRONG_STATE and e.op == op and e.server == "decay"
        assert isinstance(e, RemoteSetupError) == (op == "initialize")
    _session(client)
    for op, call in [
        ("configure", lambda: client.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)),
        ("initialize", lambda: client.initialize(0.0)),
    ]:
        with pytest.raises(RemoteSetupError) as info:
            call()
        assert info.value.code == ErrorCode.WRONG_STATE, op


def test_bad_requests_get_typed_errors_and_server_keeps_answering(client, shared):
    _session(client)
    raw = RawPeer(shared)
    try:
        step = {"t": 0.0, "H": H, "order": 2}
        cases = [
            (lambda: [b"", b"\xc1"], ErrorCode.MALFORMED),
            (lambda: [b"\xc1"], ErrorCode.MALFORMED),  # no delimiter frame
            (lambda: [b"", msgpack.packb("header")], ErrorCode.BAD_HEADER),
            (lambda: raw.frames("teleport"), ErrorCode.UNKNOWN_OP),
            (lambda: raw.frames("hello", {"protocol": [9, 0]}), ErrorCode.VERSION),
            (
                lambda: [
                    b"",
                    msgpack.packb(
                        {
                            "v": [1, 0],
                            "id": 99,
                            "op": "step",
                            "args": step,
                            "arrays": [
                                {"name": "ballast_force", "dtype": "float64", "shape": [3, N]}
                            ],
                        }
                    ),
                    b"\0" * 7,
                ],
                ErrorCode.BAD_ARRAYS,
            ),
            (
                lambda: raw.frames("step", step, {"x": np.zeros(MAX_BYTES // 8)}),
                ErrorCode.TOO_LARGE,
            ),
        ]
        for make, code in cases:
            rep = raw.request(make())
            assert not rep.ok and rep.error["code"] == code, (code, rep.error)
            assert raw("ping").ok
        # Non-finite input from the session owner: refused, nothing advanced.
        bad = {"ballast_force": np.full((3, N), np.inf)}
        with pytest.raises(RemoteRunError) as info:
            client.step(0.0, H, bad)
        assert info.value.code == ErrorCode.NON_FINITE
        assert "ballast_force" in str(info.value)
        assert client.ping().result == {"state": "RUNNING", "t": 0.0}
        # Another peer holds no session: BUSY, naming the idle timeout.
        rep = raw(
            "configure", {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire()}
        )
        assert rep.error["code"] == ErrorCode.BUSY and "idle_timeout" in rep.error["message"]
    finally:
        raw.close()


def test_repeated_request_id_is_answered_from_cache(shared):
    raw = RawPeer(shared)
    try:
        assert raw("hello", {"protocol": [1, 0]}).ok
        assert raw(
            "configure", {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire()}
        ).ok
        assert raw("initialize", {"t0": 0.0}).ok
        frames = raw.frames("step", {"t": 0.0, "H": H, "order": 2}, _u())
        r1 = raw.request(frames)
        r2 = raw.request(frames)
        assert r1.ok and r1.result == r2.result  # same wall_start: the step was not re-run
        assert r1.arrays["ground_motion"].tobytes() == r2.arrays["ground_motion"].tobytes()
        assert raw("ping").result["t"] == pytest.approx(H)  # advanced once
        assert raw("ping", rid=2).error["code"] == ErrorCode.STALE_ID
        assert raw("finalize").result["summary"]["steps"] == 1
    finally:
        raw.close()


def test_server_killed_is_reported_within_a_second():
    with (
        spawn_server(SERVER) as (ep, proc),
        SolverClient(ep, "decay", timeouts=Timeouts(step=30)) as c,
    ):
        _session(c, step_sleep=20.0)
        rid = c.send_step(0.0, H, _u())
        time.sleep(0.2)  # the server is inside its step
        os.kill(proc.pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(ServerLost) as info:
            c.receive(rid)
        elapsed = time.monotonic() - t0
        assert elapsed < 1.0, elapsed
        assert info.value.server == "decay" and info.value.op == "step"
        with pytest.raises(ServerLost):  # and stays lost
            c.ping()


def test_server_killed_between_calls_is_reported_at_the_next_call():
    with (
        spawn_server(SERVER) as (ep, proc),
        SolverClient(ep, "decay", timeouts=Timeouts(default=30)) as c,
    ):
        _session(c)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        t0 = time.monotonic()
        with pytest.raises(ServerLost):
            c.ping()
        assert time.monotonic() - t0 < 1.0


FAST_HEARTBEAT = Heartbeat(ivl=0.1, timeout=0.4, ttl=0.4)


def test_heartbeats_keep_a_slow_step_alive_and_detect_a_frozen_server():
    with (
        spawn_server(SERVER) as (ep, proc),
        SolverClient(ep, "decay", heartbeat=FAST_HEARTBEAT, timeouts=Timeouts(default=30)) as c,
    ):
        # A step 3x longer than the heartbeat timeout: ZeroMQ's I/O thread keeps answering.
        _session(c, step_sleep=1.2)
        assert c.step(0.0, H, _u()).result["t"] == pytest.approx(H)
        # A frozen process (SIGSTOP: as if its host vanished) answers no heartbeat.
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            with pytest.raises(ServerLost):
                c.ping()
            # Heartbeat timeout 0.4 s; 2.5 s leaves room for a loaded CI machine and is
            # still far below the 30 s deadline, so it was the heartbeat that fired.
            assert time.monotonic() - t0 < 2.5
        finally:
            os.kill(proc.pid, signal.SIGCONT)


def test_hang_in_step_hits_the_deadline_and_late_reply_is_dropped():
    with (
        spawn_server(SERVER) as (ep, _proc),
        SolverClient(ep, "decay", timeouts=Timeouts(step=0.4, default=5)) as c,
    ):
        _session(c, step_sleep=1.0)
        c.macro_step = 0
        t0 = time.monotonic()
        with pytest.raises(DeadlineExceeded) as info:
            c.step(0.0, H, _u())
        elapsed = time.monotonic() - t0
        # Deadline 0.4 s; poll granularity is 1 ms, so 0.35 s is a safe lower bound and
        # 0.9 s (< the 1.0 s step) proves it did not wait for the reply.
        assert 0.35 < elapsed < 0.9, elapsed
        assert info.value.macro_step == 0 and "0.4 s deadline" in str(info.value)
        # The late step reply arrives during this ping and is dropped (id mismatch).
        assert c.ping().result == {"state": "RUNNING", "t": pytest.approx(H)}


def test_gather_runs_two_servers_at_the_same_time():
    with (
        spawn_server(SERVER) as (ep1, _),
        spawn_server(SERVER) as (ep2, _),
        SolverClient(ep1, "a") as a,
        SolverClient(ep2, "b") as b,
    ):
        for c in (a, b):
            _session(c, step_sleep=0.3)
        ids = [(a, a.send_step(0.0, H, _u())), (b, b.send_step(0.0, H, _u()))]
        ra, rb = gather(ids, timeout=10)
        sa, sb = ra.stats, rb.stats
        # Each solver spent 0.3 s in its step; the two intervals overlap.
        assert max(sa.wall_start, sb.wall_start) < min(sa.wall_end, sb.wall_end)
        # One deadline for all: a gather that cannot finish raises DeadlineExceeded.
        ids = [(a, a.send_step(H, H, _u())), (b, b.send_step(H, H, _u()))]
        with pytest.raises(DeadlineExceeded):
            gather(ids, timeout=0.1)


def test_unreachable_server_and_startup_failure():
    # A port nobody listens on: a plain socket, bound and closed synchronously (a ZeroMQ
    # socket's close is asynchronous: its listener may still accept the client, which
    # then sees a handshake and a disconnect instead of silence: measured 11/20 runs).
    probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    c = SolverClient(f"tcp://127.0.0.1:{port}", "ghost", timeouts=Timeouts(connect=0.3))
    with c, pytest.raises(ServerUnreachable, match="unreachable or authentication failed"):
        c.hello()
    with (
        pytest.raises(ServerStartError, match=r"(?i)no such option"),
        spawn_server([*SERVER, "--no-such-option"]),
    ):
        pass


def test_serve_cli_exit_after_session_shutdown_and_sigterm():
    with spawn_server([*SERVER, "--exit-after-session"]) as (ep, proc):
        with SolverClient(ep, "decay") as c:
            _session(c)
            c.finalize()
        assert proc.wait(timeout=5) == 0
    with spawn_server([*SERVER, "--allow-remote-shutdown"]) as (ep, proc):
        SolverClient(ep, "decay").shutdown()
        assert proc.wait(timeout=5) == 0
    with spawn_server(SERVER) as (ep, proc):
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0


def test_a_requested_shutdown_is_not_reported_as_a_lost_server(caplog):
    # The server closes its connection right after answering shutdown; the client sees
    # the disconnect next to the reply, and that is expected, not a WARNING. Repeated,
    # because which of the two events the client handles first is a race.
    for _ in range(3):
        with spawn_server([*SERVER, "--allow-remote-shutdown"]) as (ep, proc):
            c = SolverClient(ep, "decay")
            c.hello()
            with caplog.at_level("DEBUG", logger="railcosim.protocol.client"):
                c.shutdown()
            assert proc.wait(timeout=5) == 0
    assert not [r for r in caplog.records if r.levelname == "WARNING"], caplog.text


def test_a_longer_heartbeat_timeout_rides_out_a_freeze_the_default_would_not():
    # A host starved of CPU can stall a server process for longer than the default 2 s;
    # --heartbeat-timeout on the server and the same on the client keep the link.
    assert Heartbeat.for_timeout(0.4) == Heartbeat(ivl=0.1, timeout=0.4, ttl=0.4)
    for bad in (0.0, 0.05, float("inf"), float("nan"), 1e6):
        with pytest.raises(ValueError, match=r"must be in 0\.1\.\.3600\.0 s"):
            Heartbeat.for_timeout(bad)
    with (
        spawn_server([*SERVER, "--heartbeat-timeout", "8"]) as (ep, proc),
        SolverClient(ep, "decay", heartbeat=Heartbeat.for_timeout(8.0)) as c,
    ):
        limits = c.hello().result["limits"]
        assert limits["heartbeat_timeout"] == 8.0 and limits["heartbeat_ivl"] == 0.5
        os.kill(proc.pid, signal.SIGSTOP)  # 3 s: past the default timeout, within 8 s
        try:
            time.sleep(3.0)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        assert c.ping().result["state"] == "GREETED"
        assert c.lost is None


def test_a_closed_client_refuses_requests_with_a_typed_error(shared):
    # It used to raise TypeError (the op passed twice) instead of the family error.
    c = SolverClient(shared, "decay", timeouts=Timeouts(connect=5))
    c.ping()
    c.close()
    with pytest.raises(SetupError, match="client is closed") as info:
        c.hello()
    assert info.value.server == "decay" and info.value.op == "hello"
    with pytest.raises(RunError, match="client is closed") as info:
        c.send("step", {"t": 0.0, "H": 1e-3, "order": 0}, {})
    assert info.value.server == "decay" and info.value.endpoint == shared


def test_a_server_whose_spawner_died_before_it_started_exits(tmp_path):
    # The spawner passes its pid: a server still importing its solver when its spawner
    # dies used to take its adoptive parent for its parent, and ran on for ever.
    log = tmp_path / "server.log"
    spawner = (
        "import os, subprocess, sys; p = subprocess.Popen([*sys.argv[2:], '--exit-with-parent',"
        " '--parent-pid', str(os.getpid()), '--bind', 'tcp://127.0.0.1:*'],"
        " stderr=open(sys.argv[1], 'wb')); print(p.pid)"
    )
    out = subprocess.run([sys.executable, "-c", spawner, str(log), *SERVER], capture_output=True,
                         text=True, timeout=30, check=True)
    pid = int(out.stdout)
    deadline = time.monotonic() + 20
    stat = Path(f"/proc/{pid}/stat")
    while stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z":
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            raise AssertionError("the orphaned server is still running")
        time.sleep(0.05)
    assert "is gone: exiting" in log.read_text(), log.read_text()
