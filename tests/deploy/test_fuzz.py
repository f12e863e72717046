"""Property-based fuzzing of a live oscillator server (hypothesis; cases in deploy_fuzz.py).

::

    hypothesis --cases--> Fuzzer (one raw DEALER) --frames--> oscillator server subprocess
                                 <-- one typed reply each (never INTERNAL), bounded wait --

About 10^3 cases in CI (``N_CASES``); ``python bench/fuzz_server.py`` runs
10^5. After the fuzzing the server process is alive, answers ping, and runs
a normal session whose outputs are bit-identical to the same session on an
in-process solver (LocalEndpoint): nothing the fuzzer sent left a trace.
A frame over the hard limit (2 x max_message_bytes, ZMQ_MAXMSGSIZE) gets no
reply, by design: ZeroMQ drops the connection, and the client reconnects.
"""

from __future__ import annotations

import time

import pytest
import zmq
from deploy_fuzz import MAX_BYTES, REPLY_WAIT, Fuzzer, cases, normal_session
from deploy_support import OSC_ARGV
from hypothesis import HealthCheck, given, settings
from railcosim.oscillator_server.solver import OscillatorSolver, example_configure
from railcosim.protocol.client import SolverClient
from railcosim.protocol.codec import encode_request
from railcosim.protocol.errors import ErrorCode, RemoteSetupError
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.testing import spawn_server
from railcosim.protocol.transport import Heartbeat, make_dealer

N_CASES = 1000


@pytest.fixture(scope="module")
def server():
    argv = [*OSC_ARGV[:-2], "--log-level", "ERROR", "--max-message-bytes", str(MAX_BYTES)]
    with spawn_server(argv, timeout=60) as (ep, proc):
        yield ep, proc


def test_fuzzed_requests_get_typed_replies_and_the_server_survives(server):
    ep, proc = server
    fuzzer = Fuzzer(ep, MAX_BYTES)
    kinds: dict[str, int] = {}

    @settings(
        max_examples=N_CASES,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(cases)
    def one_case(case):
        kinds[case.kind] = kinds.get(case.kind, 0) + 1
        fuzzer.run(case)
        assert proc.poll() is None, "server process died"

    try:
        one_case()
        fuzzer.ping()  # still answering
        if fuzzer.state in ("CONFIGURED", "RUNNING"):  # release the fuzzer's session
            rid = fuzzer._take_id()
            assert fuzzer.exchange(encode_request(rid, "finalize", session=fuzzer.session)).ok
        assert not fuzzer.sock.poll(200), "a request got more than one reply"
    finally:
        fuzzer.close()
    print(
        f"fuzz: {fuzzer.sent} messages in {N_CASES} cases; kinds {kinds}; reply codes "
        f"{dict(fuzzer.codes)}; states {dict(fuzzer.states)}; ok ops {dict(fuzzer.ok_ops)}"
    )
    assert fuzzer.sent >= N_CASES
    assert set(kinds) == {"raw", "truncated", "oversize", "msgpack", "header", "op", "configure"}
    # The fuzzing reached the state machine, not only the decoder: every state was
    # visited, real steps were taken, and wrong-state requests were refused as such.
    assert {"GREETED", "CONFIGURED", "RUNNING", "FINALIZED"} <= set(fuzzer.states)
    assert fuzzer.ok_ops["configure"] > 0 and fuzzer.ok_ops["step"] > 0
    for code in (100, 101, 102, 103, 105, 300, 400):
        assert fuzzer.codes[code] > 0, (code, fuzzer.codes)
    # A normal session afterwards gives exactly what a pristine solver gives.
    assert proc.poll() is None
    with SolverClient(ep, "after-fuzz") as c:
        served = normal_session(c)
    local = normal_session(LocalEndpoint(OscillatorSolver(), "pristine"))
    assert served.tobytes() == local.tobytes()


def test_frame_over_the_hard_limit_is_dropped_and_the_server_answers_again(server):
    ep, proc = server
    sock = make_dealer(zmq.Context.instance(), ep, heartbeat=Heartbeat())
    try:
        sock.send_multipart([*encode_request(1, "ping"), b"\0" * (2 * MAX_BYTES + 1)])
        assert not sock.poll(1000), "a frame over 2 x max_message_bytes must not be answered"
        # ZeroMQ dropped the connection; the DEALER reconnects by itself (same routing id).
        deadline, rid, answered = time.monotonic() + REPLY_WAIT, 2, False
        while not answered and time.monotonic() < deadline:
            sock.send_multipart(encode_request(rid, "ping"))
            answered = bool(sock.poll(300))
            rid += 1
        assert answered and proc.poll() is None
    finally:
        sock.close(0)


@pytest.mark.parametrize("bad", [float("inf"), float("nan"), 2.5, True, "1", [1]])
@pytest.mark.parametrize("key", ["input_order", "n_points"])
def test_found_by_the_fuzzer_non_integer_counts_in_coupling_are_invalid_argument(key, bad):
    # Was: input_order = inf -> INTERNAL (OverflowError in CouplingSpec.from_wire); 2.5 was
    # silently truncated to 2 and True taken for 1. Now INVALID_ARGUMENT naming the field.
    payload = example_configure("x-t", "lower", 1)
    payload["coupling"][key] = bad
    local = LocalEndpoint(OscillatorSolver(), "local")
    local.hello()
    rid = local.send("configure", payload, {})
    with pytest.raises(RemoteSetupError) as info:
        local.receive(rid)
    assert info.value.code == ErrorCode.INVALID_ARGUMENT
    assert info.value.details["field"] == f"coupling.{key}"
    assert "must be an integer" in str(info.value)
