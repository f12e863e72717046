"""Nobody takes what is not theirs: sessions, caches, shutdown, logs and signals over real
sockets, against server processes (PROTOCOL.md §2, §5.9, §9; docs/security.md).

::

    master ──configure──> server: token T (header), session owned by the holder of T
    thief  ──same routing id──X   held unread while the master is connected; BUSY after
    crowd  ──100 × ping─────────> the master's cached reply and last id stay
    squatter ──ping, ping, ...──> holds nothing: only session ops count as activity
    anyone ──shutdown───────────X UNSUPPORTED with no session, BUSY with one (the owner may)
    peer text ──\\n, 1 MiB───────> one escaped, truncated log line
    SIGTERM during a long step ──> INTERRUPTED reply, exit 0 (a second signal: exit now)

Every server binds an ephemeral loopback port; all traffic stays on this host.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
import zmq
from click.testing import CliRunner
from deploy_support import OSC_ARGV, PY, ROOT, wait_for_log
from railcosim.oscillator_server.cli import serve_command
from railcosim.protocol.client import SolverClient, Timeouts
from railcosim.protocol.codec import decode_reply, encode_request
from railcosim.protocol.errors import ErrorCode, RemoteRunError, ServerLost
from railcosim.protocol.server import SolverServer
from railcosim.protocol.solver import CouplingSpec
from railcosim.protocol.testing import spawn_server
from railcosim.protocol.transport import Heartbeat, make_dealer
from railcosim.railway import cli

PROTO = ROOT / "tests" / "protocol"
DECAY = [PY, str(PROTO / "proto_decay.py")]
MODEL = {"n_points": 3, "rate": 2.0, "x0": 0.5}  # proto_decay.CONFORMANCE_MODEL
COUPLING = CouplingSpec(type="x-t", role="lower", inputs=("ballast_force",),
                        outputs=("ground_motion",), input_order=2)
CONFIGURE = {"model": MODEL, "coupling": COUPLING.to_wire()}
H = 0.01
STEP = {"t": 0.0, "H": H, "order": 2}
FAST_HEARTBEAT = Heartbeat(ivl=0.1, timeout=0.4, ttl=0.4)


def _u():
    return {"ballast_force": np.ones((3, MODEL["n_points"]))}


class RawPeer:
    """A DEALER with hand-made frames; a chosen routing id; the token of its configure."""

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

    def session_up(self):
        assert self("hello", {"protocol": [1, 3]}).ok
        assert self("configure", CONFIGURE).ok
        assert self("initialize", {"t0": 0.0}).ok

    def close(self):
        self.sock.close(0)


def _master(ep, **model):
    c = SolverClient(ep, "decay", timeouts=Timeouts(connect=5, step=10, default=5))
    c.hello()
    c.configure({**MODEL, **model}, COUPLING)
    c.initialize(0.0)
    return c


# ---- the session is the token holder's ----------------------------------------------------


def test_a_peer_with_the_masters_routing_id_takes_neither_connection_nor_session(tmp_path):
    log = tmp_path / "server.log"
    with spawn_server([*DECAY, "--log-level", "DEBUG"], log_file=log) as (ep, _proc):
        master = _master(ep)
        master.step(0.0, H, _u())
        routing_id = master._socket.getsockopt(zmq.ROUTING_ID)
        token = master.session_token
        # While the master is connected, a second connection with its routing id is held:
        # its finalize is not read, the master's connection is not taken over.
        thief = RawPeer(ep, routing_id=routing_id)
        try:
            thief.sock.send_multipart(thief.frames("finalize"))
            assert not thief.sock.poll(1000), "the thief's request was served"
            assert master.step(H, H, _u()).result["t"] == pytest.approx(2 * H)
            assert master.lost is None
        finally:
            thief.close()
        # Any other connection without the token, or with a wrong one: BUSY.
        other = RawPeer(ep)
        try:
            for session, why in ((None, "missing"), ("0" * 32, "wrong")):
                other.session = session
                rep = other("finalize")
                assert rep.error["code"] == ErrorCode.BUSY and rep.error["details"]["token"] == why
        finally:
            other.close()
        # The master's process dies: its routing id is free, and still worth nothing. (Once
        # the server has seen the connection go: a connection that comes while the old one
        # is being torn down waits unread, as above, until it sends again.)
        master.close()
        wait_for_log(log, "connection of the session owner", timeout=5.0)
        thief = RawPeer(ep, routing_id=routing_id)
        try:
            thief.next_id = 1000
            rep = thief("finalize")
            assert rep.error["code"] == ErrorCode.BUSY
            assert rep.error["details"]["token"] == "missing"
        finally:
            thief.close()
        # The token is the session: a master that reconnects with it carries on.
        back = RawPeer(ep)
        try:
            back.session = token
            assert back("outputs").result["t"] == pytest.approx(2 * H)
            assert back("finalize").ok
        finally:
            back.close()
        text = wait_for_log(log, "finalize", timeout=3.0)
    assert routing_id.hex() not in text and routing_id.hex()[4:20] not in text
    assert token not in text
    assert "hello from peer " in text  # peers have labels instead


def test_a_crowd_of_pinging_peers_does_not_evict_the_owners_cached_reply():
    with spawn_server(DECAY) as (ep, _proc):
        owner = RawPeer(ep)
        crowd = []
        try:
            owner.session_up()
            step = owner.frames("step", STEP, _u())
            first = owner.request(step)
            assert first.ok, first.error
            for _ in range(100):
                crowd.append(RawPeer(ep))
                assert crowd[-1]("ping").ok
            again = owner.request(step)  # a retried step: replayed, not stepped again
            assert again.ok and again.result == first.result
            assert owner("ping").result["t"] == pytest.approx(H)
            assert owner("ping", rid=1).error["code"] == ErrorCode.STALE_ID
        finally:
            for p in (owner, *crowd):
                p.close()


def test_a_peer_that_only_pings_holds_no_server():
    with spawn_server([*DECAY, "--idle-timeout", "1"]) as (ep, _proc):
        squatter, newcomer = RawPeer(ep), RawPeer(ep)
        try:
            squatter.session_up()
            end = time.monotonic() + 1.75
            while time.monotonic() < end:
                assert squatter("ping").result["state"] == "RUNNING"
                time.sleep(0.25)
            assert newcomer("hello", {"protocol": [1, 3]}).ok
            rep = newcomer("configure", CONFIGURE)
            assert rep.ok, rep.error  # idle: no session op for 1.75 s, pings or not
            assert squatter("step", STEP, _u()).error["code"] == ErrorCode.BUSY
        finally:
            squatter.close()
            newcomer.close()


def test_shutdown_is_the_owners_unless_the_server_is_started_to_allow_it():
    with spawn_server(DECAY) as (ep, proc):
        anyone = RawPeer(ep)
        try:
            rep = anyone("shutdown")
            assert rep.error["code"] == ErrorCode.UNSUPPORTED
            assert rep.error["details"]["field"] == "shutdown"
            master = _master(ep)
            assert anyone("shutdown").error["code"] == ErrorCode.BUSY
            assert proc.poll() is None and anyone("ping").ok
            master.shutdown()  # the owner may: it sends its token
            assert proc.wait(timeout=5) == 0
        finally:
            anyone.close()
    with spawn_server([*DECAY, "--allow-remote-shutdown"]) as (ep, proc):
        master = _master(ep)
        other = RawPeer(ep)
        try:
            assert other("shutdown").error["code"] == ErrorCode.BUSY  # a session: its owner's
            master.finalize()
            master.close()
            assert other("shutdown").ok
            assert proc.wait(timeout=5) == 0
        finally:
            other.close()


# ---- what a peer sends, in the log ---------------------------------------------------------


def test_peer_text_reaches_the_log_escaped_and_truncated(tmp_path):
    log = tmp_path / "server.log"
    forged = "2099-01-01 00:00:00,000 WARNING railcosim.protocol.runtime[1]: forged"
    with spawn_server([*DECAY, "--log-level", "DEBUG"], log_file=log) as (ep, _proc):
        p = RawPeer(ep)
        try:
            assert p("hello", {"protocol": [1, 3], "client": f"evil\n{forged}"}).ok
            assert p("hello", {"protocol": [1, 3], "client": "y" * (2**20 - 1000)}).ok
            rep = p(f"op\n{forged}"[:64])
            assert rep.error["code"] == ErrorCode.UNKNOWN_OP
            p.session_up()
            rep = p("save", {"tag": "\x1b[2J\r" + "t" * 5000})
            assert rep.error["code"] == ErrorCode.INVALID_ARGUMENT
            assert p("finalize").ok
        finally:
            p.close()
        text = wait_for_log(log, "finalize", timeout=3.0)
    lines = text.splitlines()
    assert not [line for line in lines if line.startswith(("2099", "op", "y"))]
    assert max(map(len, lines)) < 1500, max(map(len, lines))
    assert "evil\\x0a2099" in text and f"...[{2**20 - 1000} chars]" in text
    assert "\x1b" not in text and "\r" not in text


# ---- signals ----------------------------------------------------------------------------------


def test_sigterm_interrupts_a_long_step_and_the_server_exits_cleanly():
    with spawn_server(DECAY) as (ep, proc):
        master = _master(ep, step_sleep=60.0)
        try:
            rid = master.send_step(0.0, H, _u())
            time.sleep(0.3)  # inside the step
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            with pytest.raises(RemoteRunError) as info:
                master.receive(rid)
            assert info.value.code == ErrorCode.INTERRUPTED and "stop" in info.value.message
            assert proc.wait(timeout=5) == 0
            assert time.monotonic() - t0 < 3.0
        finally:
            master.close()


def test_a_second_signal_ends_a_solver_that_never_checks():
    argv = [PY, str(PROTO / "proto_broken.py"), "UninterruptibleSolver"]
    with spawn_server(argv) as (ep, proc):
        master = _master(ep, step_sleep=60.0)
        try:
            rid = master.send_step(0.0, H, _u())
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            time.sleep(0.5)
            assert proc.poll() is None  # its step goes on: it never looks
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=3) == -signal.SIGTERM
            with pytest.raises(ServerLost):
                master.receive(rid)
        finally:
            master.close()


# ---- faults are named for what they are ------------------------------------------------------


def test_a_frozen_server_is_never_reported_as_an_authentication_failure():
    # The monitor used to be attached after connect: a handshake done before it existed
    # went unseen, and the heartbeat timeout of a frozen server then read as a failed
    # handshake ("authentication failed") about every other time.
    with spawn_server(DECAY) as (ep, proc):
        for attempt in range(6):
            c = SolverClient(ep, "decay", heartbeat=FAST_HEARTBEAT, timeouts=Timeouts(default=30))
            try:
                c.hello()
                os.kill(proc.pid, signal.SIGSTOP)
                try:
                    with pytest.raises(ServerLost) as info:
                        c.ping()
                finally:
                    os.kill(proc.pid, signal.SIGCONT)
                msg = str(info.value)
                assert "authentication" not in msg and "closed" in msg, (attempt, msg)
            finally:
                c.close()


# ---- where a server listens --------------------------------------------------------------------


def test_serve_binds_loopback_and_an_exposed_bind_needs_curve_or_insecure(tmp_path):
    assert next(p for p in serve_command.params if p.name == "bind").default == \
        "tcp://127.0.0.1:5601"
    import inspect

    assert inspect.signature(SolverServer).parameters["bind"].default == "tcp://127.0.0.1:5601"
    for bind in ("tcp://*:0", "tcp://0.0.0.0:0", "tcp://[::]:0", "tcp://eth0:0",
                 "tcp://192.0.2.1:0"):
        r = CliRunner().invoke(cli.main, ["serve", "oscillator", "--bind", bind])
        assert r.exit_code == 2, (bind, r.output)
        assert "without CURVE" in r.output and "--insecure" in r.output, r.output
    # --insecure takes the risk, and the log says so. (An interface name counts as exposed:
    # "lo" is one, which keeps this test's traffic on loopback.)
    log = tmp_path / "server.log"
    with spawn_server([*OSC_ARGV, "--insecure"], bind="tcp://lo:*", log_file=log) as (ep, _):
        assert ep.startswith("tcp://127.0.0.1:")
        with SolverClient(ep, "osc") as c:
            assert c.hello().result["capabilities"]["name"] == "oscillator"
        text = wait_for_log(log, "--insecure: serving", timeout=3.0)
    assert "WARNING" in text
