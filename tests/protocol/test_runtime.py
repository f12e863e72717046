"""Runtime (state machine, ids, sessions, errors) through LocalEndpoint and raw frames.

No sockets here: the same SolverRuntime serves both the ZeroMQ server and
LocalEndpoint, so every rule is checked once, fast, in-process.
"""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from proto_broken import NoValidateSolver, OneOneRuntime
from proto_decay import CONFORMANCE_COUPLING, CONFORMANCE_MODEL, DecaySolver, exact_decay
from railcosim.protocol.codec import PROTOCOL_VERSION, Limits, decode_reply, encode_request
from railcosim.protocol.errors import (
    ErrorCode,
    NonFinite,
    RemoteRunError,
    RemoteSetupError,
    SetupError,
)
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.runtime import SolverRuntime, State
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import COUPLING_KEYS, CouplingSpec, Interface
from scipy.integrate import solve_ivp

N = CONFORMANCE_MODEL["n_points"]
H = 0.01


def _inputs(order=2, scale=1.0):
    return {"ballast_force": scale * (1.0 + np.arange((order + 1) * N).reshape(order + 1, N))}


class Raw:
    """Drive a runtime with hand-made requests from a given peer identity."""

    def __init__(self, runtime, peer=b"A"):
        self.runtime = runtime
        self.peer = peer
        self.next_id = 1

    def frames(self, op, args=None, arrays=None, rid=None, version=(1, 0)):
        if rid is None:
            rid = self.next_id
            self.next_id += 1
        return [
            bytes(memoryview(f)) for f in encode_request(rid, op, args, arrays, version=version)
        ]

    def send_frames(self, frames):
        out = self.runtime.handle(frames, self.peer)
        return decode_reply([bytes(memoryview(f)) for f in out.frames]), out

    def __call__(self, op, args=None, arrays=None, **kw):
        return self.send_frames(self.frames(op, args, arrays, **kw))[0]


def _configure_args():
    return {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire()}


def _to_state(raw, state):
    """Walk a fresh runtime to ``state`` along the normal sequence."""
    seq = {
        State.NEW: [],
        State.GREETED: ["hello"],
        State.CONFIGURED: ["hello", "configure"],
        State.RUNNING: ["hello", "configure", "initialize"],
        State.FINALIZED: ["hello", "configure", "initialize", "finalize"],
    }[state]
    args = {
        "hello": {"protocol": [1, 0]},
        "configure": _configure_args(),
        "initialize": {"t0": 0.0},
        "finalize": {},
    }
    for op in seq:
        assert raw(op, args[op]).ok, op
    assert raw.runtime.state is state


# Written out by hand (not read from railcosim.protocol.runtime.ALLOWED) so a wrong table
# fails here.
EXPECTED_ALLOWED = {
    "hello": "NEW GREETED CONFIGURED RUNNING FINALIZED",
    "ping": "NEW GREETED CONFIGURED RUNNING FINALIZED",
    "configure": "GREETED CONFIGURED FINALIZED",
    "validate": "GREETED CONFIGURED RUNNING FINALIZED",
    "initialize": "CONFIGURED",
    "step": "RUNNING",
    "save": "RUNNING",
    "restore": "RUNNING",
    "outputs": "RUNNING",
    "finalize": "CONFIGURED RUNNING",
}
OP_ARGS = {
    "hello": ({"protocol": [1, 0]}, None),
    "ping": ({}, None),
    "configure": (_configure_args(), None),
    "validate": (_configure_args(), None),
    "initialize": ({"t0": 0.0}, None),
    "step": ({"t": 0.0, "H": H, "order": 2}, _inputs()),
    "save": ({"tag": "a"}, None),
    "restore": ({"tag": "a"}, None),
    "outputs": ({}, None),
    "finalize": ({}, None),
}


@pytest.mark.parametrize("state", list(State), ids=lambda s: s.value)
@pytest.mark.parametrize("op", sorted(EXPECTED_ALLOWED))
def test_state_machine_every_op_in_every_state(state, op):
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, state)
    steps_before = raw.runtime.solver.counters["steps"]
    args, arrays = OP_ARGS[op]
    rep = raw(op, args, arrays, version=(1, 2))
    if state.value in EXPECTED_ALLOWED[op].split():
        # restore "a" in RUNNING has no saved tag: the only allowed op with a non-state error.
        if op == "restore":
            assert rep.error["code"] == ErrorCode.UNKNOWN_TAG
        else:
            assert rep.ok, rep.error
    else:
        assert not rep.ok
        assert rep.error["code"] == ErrorCode.WRONG_STATE
        assert rep.error["details"]["state"] == state.value
        assert state.value in rep.error["message"] and op in rep.error["message"]
        assert raw.runtime.state is state  # a refused op changes nothing
        assert raw.runtime.solver.counters["steps"] == steps_before


def test_transitions_of_the_normal_sequence():
    raw = Raw(SolverRuntime(DecaySolver()))
    assert raw("ping").result == {"state": "NEW", "t": None}
    seq = [
        ("hello", {"protocol": [1, 0]}, None, "GREETED"),
        ("configure", _configure_args(), None, "CONFIGURED"),
        ("initialize", {"t0": 0.25}, None, "RUNNING"),
        ("step", {"t": 0.25, "H": H, "order": 2}, _inputs(), "RUNNING"),
        ("finalize", {}, None, "FINALIZED"),
        ("configure", _configure_args(), None, "CONFIGURED"),  # a new session
        ("hello", {"protocol": [1, 0]}, None, "CONFIGURED"),
    ]  # hello never goes back
    for op, args, arrays, state in seq:
        rep = raw(op, args, arrays)
        assert rep.ok, (op, rep.error)
        assert raw("ping").result["state"] == state


def test_decay_solver_matches_closed_form_and_ode_reference():
    """The test solver itself: exact for constant input, and against solve_ivp for order 2.

    Tolerances: the closed form is evaluated in floating point (1e-14 relative);
    solve_ivp runs with rtol = atol = 1e-12, so 1e-10 leaves a margin.
    """
    ep = LocalEndpoint(DecaySolver())
    ep.hello()
    a, x0 = CONFORMANCE_MODEL["rate"], CONFORMANCE_MODEL["x0"]
    ep.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    ep.initialize(0.0)
    u = 3.0
    samples = np.full((3, N), u)
    rep = ep.step(0.0, H, {"ballast_force": samples})
    x_exact = u / a + (x0 - u / a) * math.exp(-a * H)
    np.testing.assert_allclose(rep.arrays["ground_motion"][:, 0], x_exact, rtol=1e-14)
    np.testing.assert_allclose(rep.arrays["ground_motion"][:, 1], -a * x_exact + u, rtol=1e-12)
    # Quadratic input on the second step, against an independent ODE integration.
    samples = np.array([[1.0, -2.0, 0.5], [4.0, 0.0, 1.5], [2.0, 3.0, -1.0]])
    sig = InputSignal(H, H, samples)
    x_start = rep.arrays["ground_motion"][:, 0].copy()
    rep = ep.step(H, H, {"ballast_force": samples})
    ref = solve_ivp(
        lambda t, x: -a * x + sig.evaluate(t), (H, 2 * H), x_start, rtol=1e-12, atol=1e-12
    ).y[:, -1]
    np.testing.assert_allclose(rep.arrays["ground_motion"][:, 0], ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        exact_decay(x_start, a, sig.coefficients(), H), ref, rtol=1e-10, atol=1e-12
    )
    assert rep.result["t"] == pytest.approx(2 * H)


def test_repeated_id_returns_cached_reply_without_stepping_twice():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.RUNNING)
    frames = raw.frames("step", {"t": 0.0, "H": H, "order": 2}, _inputs())
    first, out1 = raw.send_frames(frames)
    second, out2 = raw.send_frames(frames)
    assert first.ok and second.ok and out2.replayed and not out1.replayed
    assert first.result == second.result  # wall_start/wall_end identical: not re-run
    np.testing.assert_array_equal(first.arrays["ground_motion"], second.arrays["ground_motion"])
    assert raw.runtime.solver.counters["steps"] == 1
    assert raw("ping").result["t"] == pytest.approx(H)
    # An older id is stale and changes nothing.
    stale = raw("ping", rid=1)
    assert stale.error["code"] == ErrorCode.STALE_ID and stale.id == 1
    # A repeated error reply is replayed too (id of the failed request is recorded).
    bad = raw.frames("step", {"t": 5.0, "H": H, "order": 2}, _inputs())
    e1, _ = raw.send_frames(bad)
    e2, o2 = raw.send_frames(bad)
    assert not e1.ok and e1.error == e2.error and o2.replayed
    assert e1.error["details"]["field"] == "t"


def test_ids_are_per_peer():
    rt = SolverRuntime(DecaySolver())
    a, b = Raw(rt, b"A"), Raw(rt, b"B")
    for _ in range(5):
        assert a("ping").ok
    assert b("ping").ok  # id 1 from another peer is not stale


def test_session_owner_busy_and_idle_drop(caplog):
    now = [0.0]
    rt = SolverRuntime(DecaySolver(), idle_timeout=10.0, clock=lambda: now[0])
    a, b = Raw(rt, b"A"), Raw(rt, b"B")
    _to_state(a, State.RUNNING)
    assert rt.owner == b"A"
    now[0] = 5.0
    assert b("hello", {"protocol": [1, 0]}).result["state"] == "RUNNING"  # read-only: allowed
    assert b("ping").ok
    for op in ("configure", "step", "finalize", "shutdown"):
        args, arrays = OP_ARGS.get(op, ({}, None))
        rep = b(op, args, arrays)
        assert rep.error["code"] == ErrorCode.BUSY, op
        assert rep.error["details"]["idle_timeout"] == 10.0
    now[0] = 14.0
    assert a("outputs").ok  # the owner's session op resets its idle clock ...
    now[0] = 23.0
    assert b("configure", *OP_ARGS["configure"]).error["code"] == ErrorCode.BUSY
    now[0] = 30.0
    assert a("ping").ok and a("hello", {"protocol": [1, 0]}).ok  # ... looking does not
    now[0] = 40.0  # owner idle 26 s: looking (hello, ping) still takes nothing over
    assert b("ping").result["state"] == "RUNNING" and rt.owner == b"A"
    assert b("hello", {"protocol": [1, 0]}).ok and rt.owner == b"A"
    # A real request from B: A's session is finalized and dropped, B's configure proceeds.
    with caplog.at_level("WARNING", logger="railcosim.protocol.runtime"):
        rep = b("configure", *OP_ARGS["configure"])
    assert rep.ok, rep.error
    assert rt.state is State.CONFIGURED
    assert "idle for 26.0 s" in caplog.text and "dropped" in caplog.text
    assert rt.owner == b"B"
    assert a("step", *OP_ARGS["step"]).error["code"] == ErrorCode.BUSY
    # finalize frees the session for anyone.
    assert b("finalize").ok and rt.owner is None
    assert a("configure", *OP_ARGS["configure"]).ok


def test_version_rules():
    raw = Raw(SolverRuntime(DecaySolver()))
    rep = raw("hello", {"protocol": [2, 0]})
    assert rep.error["code"] == ErrorCode.VERSION and rep.error["details"]["server"] == [1, 4]
    rep = raw("ping", version=(2, 0))
    assert rep.error["code"] == ErrorCode.VERSION
    assert raw.runtime.state is State.NEW
    rep = raw("hello", {"protocol": [1, 7]}, version=(1, 7))  # newer minor: negotiated down
    assert rep.ok and rep.result["protocol"] == [1, 4]
    rep = raw("hello", {"protocol": [1, 0]}, version=(1, 0))  # an older minor: it is theirs
    assert rep.ok and rep.result["protocol"] == [1, 0]
    caps = rep.result["capabilities"]
    assert caps["name"] == "decay" and caps["rollback"] is True
    assert rep.result["limits"]["max_message_bytes"] == Limits().max_message_bytes


def test_typed_errors_for_bad_requests_and_server_keeps_answering():
    raw = Raw(SolverRuntime(DecaySolver(), limits=Limits(max_message_bytes=4096)))
    _to_state(raw, State.RUNNING)
    step = {"t": 0.0, "H": H, "order": 2}
    cases = [
        (lambda: raw.frames("jump"), ErrorCode.UNKNOWN_OP),
        (lambda: [b"", b"\xc1"], ErrorCode.MALFORMED),
        (lambda: [b"", msgpack.packb([1])], ErrorCode.BAD_HEADER),
        (lambda: raw.frames("step", step, {"ballast_force": np.zeros(600)}), ErrorCode.TOO_LARGE),
        (
            lambda: raw.frames("step", step, {"ballast_force": np.full((3, N), np.nan)}),
            ErrorCode.NON_FINITE,
        ),
        (
            lambda: raw.frames("step", step, {"ballast_force": np.ones((3, N), np.float32)}),
            ErrorCode.INVALID_ARGUMENT,
        ),
        (lambda: raw.frames("step", step, {"ballast_force": np.ones((2, N))}), ErrorCode.BAD_SHAPE),
        (
            lambda: raw.frames("step", step, {"ballast_force": np.ones((3, N + 1))}),
            ErrorCode.BAD_SHAPE,
        ),
        (
            lambda: raw.frames("step", step, {"sleeper_motion": np.ones((3, N, 2))}),
            ErrorCode.INVALID_ARGUMENT,
        ),
        (lambda: raw.frames("step", {**step, "order": 3}, _inputs()), ErrorCode.UNSUPPORTED),
        (lambda: raw.frames("step", {**step, "H": -1.0}, _inputs()), ErrorCode.INVALID_ARGUMENT),
        (lambda: raw.frames("step", {**step, "t": 1.0}, _inputs()), ErrorCode.INVALID_ARGUMENT),
        (lambda: raw.frames("step", {**step, "t": "zero"}, _inputs()), ErrorCode.INVALID_ARGUMENT),
        (lambda: raw.frames("save", {"tag": ""}), ErrorCode.INVALID_ARGUMENT),
        (lambda: raw.frames("restore", {"tag": "nope"}), ErrorCode.UNKNOWN_TAG),
    ]
    for make, code in cases:  # frames built lazily: each takes a fresh, increasing id
        rep, _ = raw.send_frames(make())
        assert not rep.ok and rep.error["code"] == code, (code, rep.error)
        assert isinstance(rep.error["message"], str) and rep.error["message"]
        assert raw("ping").result == {"state": "RUNNING", "t": 0.0}
    assert raw.runtime.solver.counters["steps"] == 0
    assert raw("step", step, _inputs()).ok


def test_error_messages_name_the_field():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    rep = raw("configure", {"model": {"n_points": 0}, "coupling": CONFORMANCE_COUPLING.to_wire()})
    assert rep.error["code"] == ErrorCode.INVALID_ARGUMENT
    assert rep.error["details"]["field"] == "model.n_points"
    rep = raw("configure", {"model": {}, "coupling": {"type": "x-t"}})
    assert rep.error["details"]["field"] == "coupling.role"  # the first key missing
    rep = raw(
        "configure", {"model": {}, "coupling": {**CONFORMANCE_COUPLING.to_wire(), "type": "y-y"}}
    )
    assert rep.error["code"] == ErrorCode.UNSUPPORTED and "y-y" in rep.error["message"]
    rep = raw("configure", {"model": [], "coupling": {}})
    assert rep.error["details"]["field"] == "args.model"


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"outputs": []}, "coupling.outputs"),
        ({"inputs": []}, "coupling.inputs"),
        ({"inputs": "ballast_force"}, "coupling.inputs"),  # not taken letter by letter
        ({"outputs": ["ground_motion", 3]}, "coupling.outputs"),
        ({"outputs": ["ground_motion", "ground_motion"]}, "coupling.outputs"),
        ({"type": 1}, "coupling.type"),
        ({"role": None}, "coupling.role"),
    ],
)
def test_malformed_coupling_description_is_refused_naming_the_field(over, field):
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    rep = raw("configure", {"model": dict(CONFORMANCE_MODEL),
                            "coupling": {**CONFORMANCE_COUPLING.to_wire(), **over}})
    assert rep.error["code"] == ErrorCode.INVALID_ARGUMENT, rep.error
    assert rep.error["details"]["field"] == field
    assert raw("ping").result["state"] == State.GREETED.value


def test_the_time_accumulates_and_a_master_s_t0_plus_n_h_is_accepted():
    # PROTOCOL.md §5.4: the solver steps from its own time, so rounding accumulates; a master
    # that sends t0 + n H (off by rounding only) is within the tolerance.
    s = DecaySolver()
    s.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    s.initialize(0.0)
    for n in range(1000):
        t = n * 0.01
        s.step(t, 0.01, {"ballast_force": InputSignal(t, 0.01, np.zeros((3, N)))})
    assert s.time == 9.999999999999831


@pytest.mark.parametrize("key", COUPLING_KEYS)
def test_every_coupling_key_is_required_naming_it(key):
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    coupling = CONFORMANCE_COUPLING.to_wire()
    del coupling[key]
    for op in ("validate", "configure"):
        rep = raw(op, {"model": dict(CONFORMANCE_MODEL), "coupling": coupling}, version=V12)
        assert rep.error["code"] == ErrorCode.INVALID_ARGUMENT, rep.error
        assert rep.error["details"]["field"] == f"coupling.{key}"
        assert "required" in rep.error["message"]
    assert raw("ping").result["state"] == State.GREETED.value


def test_n_points_nil_lets_the_solver_decide_and_a_count_below_one_is_refused():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    coupling = {**CONFORMANCE_COUPLING.to_wire(), "n_points": None}
    rep = raw("configure", {"model": dict(CONFORMANCE_MODEL), "coupling": coupling})
    assert rep.ok and rep.result["n_points"] == CONFORMANCE_MODEL["n_points"]
    rep = raw("configure", {"model": dict(CONFORMANCE_MODEL),
                            "coupling": {**coupling, "n_points": 0}})
    assert rep.error["code"] == ErrorCode.INVALID_ARGUMENT
    assert rep.error["details"]["field"] == "coupling.n_points"


@pytest.mark.parametrize(
    ("over", "code", "field"),
    [
        ({"inputs": ["ballast_force", "no_such_variable"]}, ErrorCode.INVALID_ARGUMENT,
         "coupling.inputs[1]"),
        ({"outputs": ["no_such_variable"]}, ErrorCode.INVALID_ARGUMENT, "coupling.outputs[0]"),
        ({"input_order": 3}, ErrorCode.UNSUPPORTED, "coupling.input_order"),
    ],
)
def test_a_coupling_the_catalogue_or_the_capabilities_do_not_allow(over, code, field):
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.CONFIGURED)
    rep = raw("configure", {"model": dict(CONFORMANCE_MODEL),
                            "coupling": {**CONFORMANCE_COUPLING.to_wire(), **over}})
    assert rep.error["code"] == code and rep.error["details"]["field"] == field, rep.error
    assert raw("ping").result["state"] == State.GREETED.value  # the old session is gone
    assert raw("initialize", {"t0": 0.0}).error["code"] == ErrorCode.WRONG_STATE


def test_step_arguments_and_arrays_are_refused_naming_them():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.RUNNING)
    step = {"t": 0.0, "H": H, "order": 2}
    extra = {**_inputs(), "ground_motion": np.zeros((3, N, 2))}
    cases = [
        ({**step, "H": 0.0}, _inputs(), ErrorCode.INVALID_ARGUMENT, "H"),
        ({**step, "H": -H}, _inputs(), ErrorCode.INVALID_ARGUMENT, "H"),
        ({**step, "H": float("inf")}, _inputs(), ErrorCode.NON_FINITE, "args.H"),
        ({**step, "t": H}, _inputs(), ErrorCode.INVALID_ARGUMENT, "t"),
        (step, extra, ErrorCode.INVALID_ARGUMENT, "inputs.ground_motion"),
        (step, {}, ErrorCode.INVALID_ARGUMENT, "inputs.ballast_force"),
    ]
    for args, arrays, code, field in cases:
        rep = raw("step", args, arrays)
        assert rep.error["code"] == code and rep.error["details"]["field"] == field, rep.error
        assert raw("ping").result == {"state": "RUNNING", "t": 0.0}
    rep = raw("step", {**step, "t": 1e-12}, _inputs())  # off by rounding: accepted
    assert rep.ok and rep.result["t"] == H  # stepped from the solver's own time


def test_failed_configure_needs_a_new_configure():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.CONFIGURED)
    assert not raw(
        "configure", {"model": {"rate": -1.0}, "coupling": CONFORMANCE_COUPLING.to_wire()}
    ).ok
    assert raw.runtime.state is State.GREETED
    assert raw("initialize", {"t0": 0.0}).error["code"] == ErrorCode.WRONG_STATE


class _Buggy(DecaySolver):
    def _step_impl(self, t, H, inputs):
        raise ZeroDivisionError("oops")


def test_solver_failure_and_internal_error_become_replies():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    model = {**CONFORMANCE_MODEL, "fail_at_step": 1}
    assert raw("configure", {"model": model, "coupling": CONFORMANCE_COUPLING.to_wire()}).ok
    assert raw("initialize", {"t0": 0.0}).ok
    assert raw("step", {"t": 0.0, "H": H, "order": 2}, _inputs()).ok
    rep = raw("step", {"t": H, "H": H, "order": 2}, _inputs())
    assert rep.error["code"] == ErrorCode.SOLVER_FAILURE
    assert rep.error["details"]["t"] == pytest.approx(H)
    assert raw("ping").result == {"state": "RUNNING", "t": pytest.approx(H)}

    raw = Raw(SolverRuntime(_Buggy()))
    _to_state(raw, State.RUNNING)
    rep = raw("step", {"t": 0.0, "H": H, "order": 2}, _inputs())
    assert rep.error["code"] == ErrorCode.INTERNAL
    assert "ZeroDivisionError" in rep.error["message"]
    assert "Traceback" in rep.error["details"]["traceback"]
    assert raw("ping").ok


def test_save_restore_is_bit_identical_and_tags_are_bounded():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.RUNNING)
    assert raw("step", {"t": 0.0, "H": H, "order": 2}, _inputs()).ok
    rep = raw("save", {"tag": "n1"})
    assert rep.result == {"tag": "n1", "t": pytest.approx(H)}
    runs = []
    for k in range(3):
        rep = raw("step", {"t": H, "H": H, "order": 2}, _inputs(scale=0.3))
        runs.append(rep.arrays["ground_motion"].tobytes())
        assert raw("restore", {"tag": "n1"}).result["t"] == pytest.approx(H), k
    assert runs[0] == runs[1] == runs[2]
    assert raw.runtime.solver.counters["steps"] == 1  # counters restored too
    for i in range(SolverRuntime.max_saved_states - 1):
        assert raw("save", {"tag": f"t{i}"}).ok
    rep = raw("save", {"tag": "one-too-many"})
    assert rep.error["code"] == ErrorCode.INVALID_ARGUMENT and "at most" in rep.error["message"]
    assert raw("save", {"tag": "n1"}).ok  # overwriting is fine


def test_saving_a_tag_again_hands_its_old_state_to_the_solver_and_a_failed_save_keeps_none():
    """The runtime passes the state a tag held to Solver.save(reuse=...) (rule 7: buffers
    reused, not reallocated); a save that fails leaves no state under the tag (PROTOCOL.md
    5.5), since a reused one may be half overwritten: restore then says UNKNOWN_TAG."""
    from railcosim.protocol.errors import SolverFailure

    class Recording(DecaySolver):
        def __init__(self):
            super().__init__()
            self.previous = []
            self.fail = False

        def _save_into(self, previous):
            self.previous.append(previous)
            if self.fail:
                raise SolverFailure("save failed: disk full (test)")
            return super()._save_into(previous)

    raw = Raw(SolverRuntime(Recording()))
    solver = raw.runtime.solver
    _to_state(raw, State.RUNNING)
    assert raw("save", {"tag": "a"}).ok and solver.previous == []  # new tag: nothing to reuse
    first = raw.runtime._session.saved["a"]
    assert raw("save", {"tag": "b"}).ok and solver.previous == []
    assert raw("save", {"tag": "a"}).ok and solver.previous == [first[3]]
    solver.fail = True
    rep = raw("save", {"tag": "a"})
    assert rep.error["code"] == ErrorCode.SOLVER_FAILURE
    rep = raw("restore", {"tag": "a"})
    assert rep.error["code"] == ErrorCode.UNKNOWN_TAG
    assert raw("restore", {"tag": "b"}).ok  # other tags untouched


def test_local_endpoint_raises_the_two_families_with_context():
    ep = LocalEndpoint(DecaySolver(), "decay-1")
    ep.hello()
    assert ep.server_hello["capabilities"]["name"] == "decay"
    with pytest.raises(RemoteSetupError) as info:
        ep.initialize(0.0)
    e = info.value
    assert e.code == ErrorCode.WRONG_STATE and e.server == "decay-1" and e.op == "initialize"
    assert "decay-1" in str(e) and "local:DecaySolver" in str(e) and "WRONG_STATE" in str(e)
    ep.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    ep.initialize(0.0)
    ep.macro_step = 4
    with pytest.raises(RemoteRunError) as info:
        ep.step(1.0, H, _inputs())
    assert info.value.macro_step == 4 and "macro step 4" in str(info.value)
    # send/receive split, replies kept per id.
    i1 = ep.send_step(0.0, H, _inputs())
    i2 = ep.send("ping", {}, {})
    assert ep.receive(i2).result["t"] == pytest.approx(H)
    assert ep.receive(i1).result["t"] == pytest.approx(H)
    ep.shutdown()
    with pytest.raises(SetupError):
        ep.hello()


def test_local_endpoint_does_not_alias_caller_arrays():
    ep = LocalEndpoint(DecaySolver())
    ep.hello()
    ep.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    ep.initialize(0.0)
    inputs = _inputs()
    rep = ep.step(0.0, H, inputs)
    inputs["ballast_force"][:] = 1e9  # the caller may reuse its buffer after the reply
    assert ep.outputs().arrays["input_echo"].tobytes() == rep.arrays["input_echo"].tobytes()


def test_inputs_are_checked_for_non_finite_values_once_by_the_runtime_and_by_hand():
    """The runtime rejects a NaN step input on admission and hands the solver signals marked
    finite (Solver.step does not test them again); a signal built by hand is not marked and
    Solver.step still rejects a NaN in it, naming the input."""
    seen = []

    class Spy(DecaySolver):
        def _step_impl(self, t, H, inputs):
            seen.append({k: s.finite for k, s in inputs.items()})
            return super()._step_impl(t, H, inputs)

    raw = Raw(SolverRuntime(Spy()))
    _to_state(raw, State.RUNNING)
    bad = _inputs()
    bad["ballast_force"][1, 2] = np.nan
    rep = raw("step", {"t": 0.0, "H": H, "order": 2}, bad)
    assert not rep.ok and rep.error["code"] == ErrorCode.NON_FINITE
    assert "ballast_force" in rep.error["message"] and seen == []
    assert raw("step", {"t": 0.0, "H": H, "order": 2}, _inputs()).ok
    assert seen == [{"ballast_force": True}]

    solver = raw.runtime.solver
    hand = InputSignal(H, H, bad["ballast_force"])
    assert hand.finite is False
    with pytest.raises(NonFinite, match=r"inputs\.ballast_force"):
        solver.step(H, H, {"ballast_force": hand})
    assert solver.time == pytest.approx(H) and len(seen) == 1  # nothing stepped


# ---- validate (protocol 1.2) ------------------------------------------------------------

V12 = (1, 2)
COUPLING = CONFORMANCE_COUPLING.to_wire()


def _validate(raw, model=None, coupling=COUPLING, **kw):
    args = {"model": dict(CONFORMANCE_MODEL if model is None else model)}
    if coupling is not None:
        args["coupling"] = coupling
    return raw("validate", args, version=V12, **kw)


def _same_answer(a, b):
    assert a.result == b.result
    assert a.arrays.keys() == b.arrays.keys()
    for name, arr in a.arrays.items():
        assert arr.tobytes() == b.arrays[name].tobytes(), name


def test_validate_answers_what_configure_answers_and_changes_nothing():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    checked = _validate(raw)
    assert checked.ok, checked.error
    assert checked.result["n_points"] == N and "ground_motion" in checked.result["outputs"]
    assert raw.runtime.state is State.GREETED and raw.runtime.owner is None
    assert raw.runtime.solver.config is None  # the solver was not configured
    configured = raw("configure", _configure_args())
    _same_answer(checked, configured)
    # Without a coupling the model alone is checked: the same points here.
    alone = _validate(raw, coupling=None)
    assert alone.ok and alone.result["n_points"] == N


def test_validate_in_a_running_session_leaves_it_bit_for_bit_as_it_was():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.RUNNING)
    assert raw("step", {"t": 0.0, "H": H, "order": 2}, _inputs()).ok
    assert raw("save", {"tag": "s"}).ok
    reference = raw("step", {"t": H, "H": H, "order": 2}, _inputs(scale=0.3))
    assert raw("restore", {"tag": "s"}).ok
    counters = dict(raw.runtime.solver.counters)
    for model in ({**CONFORMANCE_MODEL, "x0": 7.0, "n_points": 5}, {"rate": -1.0}):
        _validate(raw, model)  # another model, valid or not: the session is untouched
    assert raw.runtime.solver.counters == counters
    assert raw("ping").result == {"state": "RUNNING", "t": pytest.approx(H)}
    assert sorted(raw.runtime._session.saved) == ["s"]
    again = raw("step", {"t": H, "H": H, "order": 2}, _inputs(scale=0.3))
    assert again.arrays["ground_motion"].tobytes() == reference.arrays["ground_motion"].tobytes()


def test_validate_is_answered_to_any_peer_and_never_takes_a_session_over():
    now = [0.0]
    rt = SolverRuntime(DecaySolver(), idle_timeout=10.0, clock=lambda: now[0])
    a, b = Raw(rt, b"A"), Raw(rt, b"B")
    _to_state(a, State.RUNNING)
    assert b("configure", *OP_ARGS["configure"]).error["code"] == ErrorCode.BUSY
    rep = _validate(b)
    assert rep.ok, rep.error
    now[0] = 100.0  # the owner idle past idle_timeout: validating still takes nothing over
    assert _validate(b).ok and rt.owner == b"A" and rt.state is State.RUNNING
    assert a("step", *OP_ARGS["step"]).ok


@pytest.mark.parametrize(
    ("model", "coupling", "code", "field"),
    [
        ({"rate": 0.0}, {}, ErrorCode.INVALID_ARGUMENT, "model.rate"),
        ({"no_such_key": 1.0}, {}, ErrorCode.INVALID_ARGUMENT, "model.no_such_key"),
        ({"n_points": True}, {}, ErrorCode.INVALID_ARGUMENT, "model.n_points"),
        ({}, {"type": "y-y"}, ErrorCode.UNSUPPORTED, "coupling.type"),
        ({}, {"role": "upper"}, ErrorCode.UNSUPPORTED, "coupling.role"),
        ({}, {"n_points": 4}, ErrorCode.INVALID_ARGUMENT, "coupling.n_points"),
        ({}, {"outputs": []}, ErrorCode.INVALID_ARGUMENT, "coupling.outputs"),
        ({}, {"interface": {"coordinates": [[0.0, 0.0, 0.0]] * 2}},
         ErrorCode.INVALID_ARGUMENT, "coupling.interface.coordinates"),
        ({}, {"interface": {"coordinates": [[0.0, 0.0, 0.0]] * 3, "spacing": -1.0}},
         ErrorCode.INVALID_ARGUMENT, "coupling.interface.spacing"),
    ],
)
def test_validate_refuses_as_configure_does_and_a_refusal_changes_nothing(
        model, coupling, code, field):
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.CONFIGURED)
    args = ({**CONFORMANCE_MODEL, **model}, {**CONFORMANCE_COUPLING.to_wire(), **coupling})
    rep = _validate(raw, *args)
    assert rep.error["code"] == code and rep.error["details"]["field"] == field, rep.error
    assert raw.runtime.state is State.CONFIGURED  # a failed configure would leave GREETED
    configure = raw("configure", {"model": args[0], "coupling": args[1]})
    assert configure.error["code"] == code and configure.error["details"]["field"] == field


def test_validate_arguments_and_a_solver_without_validation():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    rep = raw("validate", {"coupling": CONFORMANCE_COUPLING.to_wire()}, version=V12)
    assert rep.error["details"]["field"] == "args.model"
    rep = raw("validate", {"model": {}, "coupling": "x-t"}, version=V12)
    assert rep.error["details"]["field"] == "args.coupling"
    raw = Raw(SolverRuntime(NoValidateSolver()))
    _to_state(raw, State.GREETED)
    rep = _validate(raw)
    assert rep.error["code"] == ErrorCode.UNSUPPORTED
    assert rep.error["details"]["field"] == "validate"
    assert raw("configure", _configure_args()).ok  # configure still checks the model


def test_validate_is_an_op_of_protocol_1_2_and_recorded_like_every_op():
    raw = Raw(SolverRuntime(DecaySolver()))
    _to_state(raw, State.GREETED)
    for version in ((1, 0), (1, 1)):  # as a server of that version would answer
        rep = raw("validate", _configure_args(), version=version, rid=50)
        assert rep.error["code"] == ErrorCode.UNKNOWN_OP and "1.2" in rep.error["message"]
    frames = raw.frames("validate", _configure_args(), rid=50, version=V12)  # id 50 unused
    first, out1 = raw.send_frames(frames)
    second, out2 = raw.send_frames(frames)
    assert first.ok and second.ok and out2.replayed and not out1.replayed
    assert raw("ping", rid=49).error["code"] == ErrorCode.STALE_ID


def test_endpoint_validate_negotiates_and_raises_the_setup_family():
    assert PROTOCOL_VERSION == (1, 4)
    ep = LocalEndpoint(DecaySolver(), "decay-1")
    with pytest.raises(SetupError, match="before hello") as info:
        ep.validate(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    assert info.value.code == ErrorCode.UNKNOWN_OP and not isinstance(info.value, RemoteSetupError)
    ep.hello()
    assert ep.validates
    rep = ep.validate(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    assert rep.op == "validate" and rep.result["n_points"] == N
    assert ep.validate(CONFORMANCE_MODEL).result["n_points"] == N
    with pytest.raises(RemoteSetupError) as info:
        ep.validate({"rate": -1.0}, CONFORMANCE_COUPLING)
    e = info.value
    assert e.op == "validate" and e.server == "decay-1" and e.details["field"] == "model.rate"
    assert ep.runtime.state is State.GREETED


def test_endpoint_validate_is_not_sent_to_a_1_1_server():
    ep = LocalEndpoint(DecaySolver())
    ep.runtime = OneOneRuntime(DecaySolver(), idle_timeout=math.inf)
    assert ep.hello().result["protocol"] == [1, 1]
    assert ep.pack_arrays and not ep.validates
    answered = ep.runtime._peers[b"local"].last_id
    with pytest.raises(SetupError, match=r"negotiated \[1, 1\]") as info:
        ep.validate(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    assert info.value.code == ErrorCode.UNKNOWN_OP  # what that server answers, below
    assert ep.runtime._peers[b"local"].last_id == answered  # nothing was sent
    rep = Raw(ep.runtime, b"raw")("validate", _configure_args(), version=V12)
    assert rep.error["code"] == ErrorCode.UNKNOWN_OP


def test_configure_and_validate_replies_carry_the_declared_interface():
    declared = Interface(np.array([[-0.6, 0.0, 0.2], [0.0, 0.0, 0.2], [0.6, 0.0, 0.2]]),
                         "sleeper", 0.6, {"stiffness": 1e8, "damping": 1e5})

    class Declares(DecaySolver):
        def _result(self, m, coupling):
            return dataclasses.replace(super()._result(m, coupling), interface=declared)

    raw = Raw(SolverRuntime(Declares()))
    _to_state(raw, State.GREETED)
    checked = _validate(raw)
    configured = raw("configure", _configure_args())
    assert checked.result["interface"] == configured.result["interface"] == declared.to_wire()
    assert configured.result["interface"]["spacing"] == 0.6
    # A lower solver gets it back as coupling.interface, unchanged.
    spec = CouplingSpec.from_wire(
        {**CONFORMANCE_COUPLING.to_wire(), "interface": configured.result["interface"]})
    assert np.array_equal(spec.interface.coordinates, declared.coordinates)
    assert spec.interface.element == declared.element and spec.interface.kind == "sleeper"
    plain = Raw(SolverRuntime(DecaySolver()))
    _to_state(plain, State.GREETED)
    assert "interface" not in plain("configure", _configure_args()).result
