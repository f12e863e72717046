"""Sessions belong to their owner (protocol 1.3), in-process: tokens, the owner's reply
cache, the idle clock, shutdown, interrupts, and what reaches the log.

The same rules over real sockets, against server processes, are in
tests/deploy/test_session_security.py; here every rule is checked on the runtime alone,
fast, with an injected clock.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from proto_decay import CONFORMANCE_COUPLING, CONFORMANCE_MODEL, DecaySolver
from railcosim.protocol.codec import (
    MAX_SESSION_LEN,
    SESSION_MINOR,
    BadHeaderError,
    Limits,
    decode_reply,
    decode_request,
    encode_request,
)
from railcosim.protocol.errors import ErrorCode, Interrupted, RemoteRunError, remote_error
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.logsafe import LOG_TEXT_LIMIT, peer_label, printable
from railcosim.protocol.runtime import SolverRuntime, State

N = CONFORMANCE_MODEL["n_points"]
H = 0.01
V13 = (1, SESSION_MINOR)
STEP = {"t": 0.0, "H": H, "order": 2}


def _u():
    return {"ballast_force": np.ones((3, N))}


class Peer:
    """Hand-made requests to a runtime from one routing id; keeps its configure's token."""

    def __init__(self, runtime, routing_id, version=V13):
        self.runtime, self.routing_id, self.version = runtime, routing_id, version
        self.next_id = 1
        self.session = None

    def frames(self, op, args=None, arrays=None, *, rid=None, session="own"):
        if rid is None:
            rid, self.next_id = self.next_id, self.next_id + 1
        token = self.session if session == "own" else session
        return [bytes(memoryview(f)) for f in encode_request(
            rid, op, args, arrays, version=self.version, session=token)]

    def send(self, frames):
        out = self.runtime.handle(frames, self.routing_id)
        rep = decode_reply([bytes(memoryview(f)) for f in out.frames])
        if rep.ok and rep.op == "configure":
            self.session = rep.session
        return rep

    def __call__(self, op, args=None, arrays=None, **kw):
        return self.send(self.frames(op, args, arrays, **kw))

    def session_up(self):
        assert self("hello", {"protocol": list(self.version)}).ok
        rep = self("configure", {"model": CONFORMANCE_MODEL,
                                 "coupling": CONFORMANCE_COUPLING.to_wire()})
        assert rep.ok, rep.error
        assert self("initialize", {"t0": 0.0}).ok
        return rep


def _runtime(**kw):
    now = [0.0]
    rt = SolverRuntime(DecaySolver(), idle_timeout=10.0, clock=lambda: now[0], **kw)
    return rt, now


def test_a_1_3_configure_issues_a_fresh_unguessable_token_in_the_reply_header():
    rt, _ = _runtime()
    a = Peer(rt, b"A")
    rep = a.session_up()
    token = rep.session
    assert isinstance(token, str) and len(token) == 32 and int(token, 16) >= 0  # 128 bits
    assert "session" not in rep.result  # never in the result a master keeps
    assert a("finalize").ok
    again = a("configure", {"model": CONFORMANCE_MODEL,
                            "coupling": CONFORMANCE_COUPLING.to_wire()})
    assert again.session != token  # each session its own


@pytest.mark.parametrize("op", ["step", "save", "restore", "outputs", "finalize", "shutdown"])
def test_every_session_op_needs_the_token_even_from_the_owners_routing_id(op):
    rt, _ = _runtime()
    a = Peer(rt, b"A")
    a.session_up()
    args, arrays = {"step": (STEP, _u()), "save": ({"tag": "x"}, None),
                    "restore": ({"tag": "x"}, None)}.get(op, ({}, None))
    steps = rt.solver.counters["steps"]
    for session, why in ((None, "missing"), ("0" * 32, "wrong")):
        rep = a(op, args, arrays, session=session)
        assert rep.error["code"] == ErrorCode.BUSY, (op, why, rep.error)
        assert rep.error["details"]["token"] == why
        assert a.session not in str(rep.error)  # the error never shows the token
    # An old client's v does not shed the requirement: it was decided at configure.
    old = Peer(rt, b"A", version=(1, 2))
    old.next_id = 100
    assert old(op, args, arrays).error["code"] == ErrorCode.BUSY
    assert rt.state is State.RUNNING and rt.solver.counters["steps"] == steps
    assert a("ping").result["state"] == "RUNNING"
    rep = a(op, args, arrays)  # with it: served (restore of a tag never saved: UNKNOWN_TAG)
    assert rep.ok or rep.error["code"] == ErrorCode.UNKNOWN_TAG, rep.error


def test_the_token_is_the_owner_on_any_connection_and_moves_the_session_there():
    rt, _ = _runtime()
    a = Peer(rt, b"A")
    a.session_up()
    b = Peer(rt, b"B")
    b.session = a.session  # a master that reconnected with a new socket
    rep = b("step", STEP, _u())
    assert rep.ok, rep.error
    assert rt.owner == b"B"
    assert a("outputs").ok and rt.owner == b"A"  # and back, with the token


def test_a_1_2_client_gets_a_session_of_its_routing_id_as_before():
    rt, _ = _runtime()
    a = Peer(rt, b"A", version=(1, 2))
    rep = a.session_up()
    assert rep.session is None
    assert a("step", STEP, _u()).ok  # no token needed
    b = Peer(rt, b"B", version=(1, 2))
    assert b("step", STEP, _u()).error["code"] == ErrorCode.BUSY
    assert "token" not in b("finalize").error["details"]


def test_a_token_without_a_session_is_ignored_and_a_bad_one_is_a_bad_header():
    rt, _ = _runtime()
    a = Peer(rt, b"A")
    a.session = "f" * 32  # stale: no session is owned
    assert a("hello", {"protocol": [1, 3]}).ok
    assert a("configure", {"model": CONFORMANCE_MODEL,
                           "coupling": CONFORMANCE_COUPLING.to_wire()}).ok
    for bad in ("", "x" * (MAX_SESSION_LEN + 1)):
        with pytest.raises(BadHeaderError, match=r"header\.session"):
            decode_request(encode_request(9, "ping", session=bad), Limits())
    frames = encode_request(9, "ping")
    import msgpack

    header = msgpack.unpackb(frames[1])
    header["session"] = 7
    rep = a.send([b"", msgpack.packb(header)])
    assert rep.error["code"] == ErrorCode.BAD_HEADER and "int" in rep.error["message"]


def test_looking_never_refreshes_the_idle_clock_and_session_ops_do_until_they_end():
    rt, now = _runtime()
    a, b = Peer(rt, b"A"), Peer(rt, b"B")
    a.session_up()
    for t in range(1, 30, 3):  # a squatter that only looks
        now[0] = float(t)
        assert a("ping").ok and a("hello", {"protocol": [1, 3]}).ok
        assert b("validate", {"model": CONFORMANCE_MODEL}).ok
    assert rt.idle_time() == 28.0
    rep = b("configure", {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire()})
    assert rep.ok and rt.owner == b"B"  # taken over: the pings held nothing
    # A session op refreshes from its end: a long step is activity, not idleness.
    assert b("initialize", {"t0": 0.0}).ok
    step = rt.solver.step

    def step_of_100_s(*args, **kw):
        now[0] += 100.0
        return step(*args, **kw)

    rt.solver.step = step_of_100_s
    assert b("step", STEP, _u()).ok
    assert rt.idle_time() == 0.0
    assert a("configure", {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire()}
             ).error["code"] == ErrorCode.BUSY


def test_other_peers_cannot_push_the_owners_reply_out_of_the_cache():
    rt, _ = _runtime()
    a = Peer(rt, b"A")
    a.session_up()
    step = a.frames("step", STEP, _u())
    first = a.send(step)
    for i in range(5 * rt.max_peers):
        assert Peer(rt, b"crowd-%d" % i)("ping").ok
    assert len(rt._peers) <= rt.max_peers
    again = a.send(step)
    assert again.ok and again.result == first.result  # replayed: wall_start is the same
    assert rt.solver.counters["steps"] == 1
    assert a("ping", rid=1).error["code"] == ErrorCode.STALE_ID


def test_shutdown_is_the_owners_or_needs_the_servers_consent():
    rt, _ = _runtime()
    a, b = Peer(rt, b"A"), Peer(rt, b"B")
    assert b("hello", {"protocol": [1, 3]}).ok
    rep = b("shutdown")
    assert rep.error["code"] == ErrorCode.UNSUPPORTED and rep.error["details"]["field"] == \
        "shutdown" and "--allow-remote-shutdown" in rep.error["message"]
    a.session_up()
    assert b("shutdown").error["code"] == ErrorCode.BUSY
    out = rt.handle(a.frames("shutdown"), b"A")
    assert out.ok and out.shutdown  # the owner may
    rt, _ = _runtime(allow_remote_shutdown=True)
    assert rt.handle(Peer(rt, b"B").frames("shutdown"), b"B").shutdown
    a = Peer(rt, b"A")
    a.session_up()
    assert Peer(rt, b"B")("shutdown").error["code"] == ErrorCode.BUSY  # a session: still its
    ep = LocalEndpoint(DecaySolver())  # in-process: the caller owns the solver
    ep.hello()
    ep.shutdown()


def test_an_interrupted_step_is_answered_interrupted():
    rt, _ = _runtime()
    a = Peer(rt, b"A")
    a.session_up()
    rt.interrupt()
    rep = a("step", STEP, _u())
    assert rep.error["code"] == ErrorCode.INTERRUPTED and rep.error["name"] == "INTERRUPTED"
    assert rt.solver.interrupted
    with pytest.raises(Interrupted):
        rt.solver.check_interrupted()
    err = remote_error(rep.error, server="s", endpoint="e", op="step", macro_step=3)
    assert isinstance(err, RemoteRunError) and err.code == ErrorCode.INTERRUPTED


def test_a_local_endpoint_carries_the_token_like_a_client():
    ep = LocalEndpoint(DecaySolver())
    ep.hello()
    ep.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    assert ep.session_token is not None and ep.runtime._session.token == ep.session_token
    ep.initialize(0.0)
    assert ep.step(0.0, H, _u()).result["t"] == pytest.approx(H)
    ep.finalize()
    # A request sent before the configure's reply is received carries the token too.
    rid = ep.send("configure", {"model": CONFORMANCE_MODEL,
                                "coupling": CONFORMANCE_COUPLING.to_wire()}, {})
    assert ep.receive(ep.send("initialize", {"t0": 0.0}, {})).result["t"] == 0.0
    ep.receive(rid)
    ep.finalize()


@pytest.mark.parametrize(
    ("text", "shown"),
    [
        ("railcosim-master", "railcosim-master"),
        ("a\nb", "a\\x0ab"),
        ("tab\there\r", "tab\\x09here\\x0d"),
        ("\x1b[2J", "\\x1b[2J"),
        ("line\u2028sep", "line\\u2028sep"),
        ("zero\u200bwidth", "zero\\u200bwidth"),
        ({"a": 1}, "<dict>"),
        (None, "<NoneType>"),
    ],
)
def test_printable_escapes_what_would_break_a_log_line(text, shown):
    assert printable(text) == shown


def test_printable_truncates_and_says_how_long_the_text_was():
    huge = "x" * 2**20
    out = printable(huge)
    assert out == "x" * LOG_TEXT_LIMIT + f"...[{2**20} chars]"
    out = printable("\n" * 1000)
    assert len(out) <= LOG_TEXT_LIMIT + 20 and "\n" not in out and out.endswith("[1000 chars]")
    assert printable("é" * 10) == "é" * 10  # printable non-ASCII is kept


def test_peer_labels_are_stable_and_are_not_the_routing_id():
    rid = b"rc" + bytes(range(14))
    assert peer_label(rid) == peer_label(rid) != peer_label(b"other")
    assert rid.hex() not in peer_label(rid) and len(peer_label(rid)) == 8


def test_the_runtime_logs_neither_routing_ids_nor_tokens_nor_raw_peer_text(caplog):
    rt, now = _runtime()
    rid = b"rc-secret-routing-id"
    a = Peer(rt, rid)
    with caplog.at_level(logging.DEBUG, logger="railcosim.protocol"):
        a("hello", {"protocol": [1, 3], "client": "evil\n2099-01-01 INFO forged"})
        a.session_up()
        a("teleport\nforged")
        a("save", {"tag": "t" * 100_000})
        now[0] = math.inf
        Peer(rt, b"B")("configure", {"model": CONFORMANCE_MODEL,
                                     "coupling": CONFORMANCE_COUPLING.to_wire()})
    text = caplog.text
    assert rid.hex() not in text and repr(rid) not in text and "secret-routing" not in text
    assert a.session not in text
    assert "\n2099-01-01" not in text and "teleport\nforged" not in text
    assert "evil\\x0a2099" in text
    assert max(len(r.getMessage()) for r in caplog.records) < 1000
