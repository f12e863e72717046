"""export / import (protocol 1.4): a saved state out of one session and into another.

The reference is the uninterrupted session itself: a state exported at t_a, imported into
a fresh session (even a fresh solver object) and restored, must step bit for bit as the
exporting session stepped from t_a. Every refusal is typed and names its field.
"""

from __future__ import annotations

import dataclasses
from collections import deque

import msgpack
import numpy as np
import pytest
from proto_broken import (
    ExportOmitsStateSolver,
    IgnoresImportSolver,
    OneTwoRuntime,
    threaded_server,
)
from proto_decay import CONFORMANCE_COUPLING, CONFORMANCE_MODEL, DecaySolver
from railcosim.oscillator_server.solver import OscillatorSolver, example_configure
from railcosim.protocol.codec import CHECKPOINT_MINOR, decode_reply, encode_request
from railcosim.protocol.conformance import RULES, run_checks
from railcosim.protocol.errors import ErrorCode, InvalidArgument, RemoteRunError, RunError
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.runtime import SolverRuntime, State
from railcosim.protocol.solver import Capabilities, CouplingSpec
from railcosim.protocol.state_tree import check_like, decode, encode

N = CONFORMANCE_MODEL["n_points"]
H = 0.01


def _inputs(k: int) -> dict[str, np.ndarray]:
    return {"ballast_force": (1.0 + k) * (1.0 + np.arange(3 * N).reshape(3, N))}


def _session(solver=None, model=None) -> LocalEndpoint:
    ep = LocalEndpoint(solver or DecaySolver(), "decay")
    ep.hello()
    ep.configure(model or CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    ep.initialize(0.0)
    return ep


def _bits(reply) -> dict[str, bytes]:
    return {k: a.tobytes() for k, a in reply.arrays.items()}


def _exported(steps: int = 3):
    """A session stepped ``steps`` times, its state saved and exported, and the next two
    steps' replies (the reference an imported state must reproduce)."""
    ep = _session()
    t = 0.0
    for k in range(steps):
        t = ep.step(t, H, _inputs(k)).result["t"]
    ep.save("c")
    exp = ep.export_state("c")
    ref = []
    for k in range(steps, steps + 2):
        rep = ep.step(t, H, _inputs(k))
        ref.append(_bits(rep))
        t = rep.result["t"]
    return exp, ref


def test_an_imported_state_steps_bit_for_bit_as_the_exporting_session():
    exp, ref = _exported()
    assert exp.result["t"] == exp.result["state"]["t"] == pytest.approx(3 * H, abs=0)
    state = msgpack.unpackb(msgpack.packb(exp.result["state"]))  # as it travels
    ep = _session()  # a new solver object, a new session
    rep = ep.import_state("back", state, exp.arrays)
    assert rep.result == {"tag": "back", "t": 0.0, "state_t": exp.result["t"]}
    assert ep.ping().result["t"] == 0.0  # import alone changes nothing
    assert ep.restore("back").result["t"] == exp.result["t"]
    t = exp.result["t"]
    for k, want in zip((3, 4), ref, strict=True):
        rep = ep.step(t, H, _inputs(k))
        assert _bits(rep) == want
        t = rep.result["t"]
    # the counters travel too: the new session's finalize counts the exporting one's steps
    assert ep.finalize().result["summary"]["steps"] == 5


def test_the_oscillator_round_trip_over_its_own_state():
    p = example_configure("x-x", "lower", 2)
    spec = CouplingSpec.from_wire(p["coupling"])
    u = {"sleeper_motion": np.array([[[1e-3, 0.1]], [[1.5e-3, 0.12]], [[2e-3, 0.2]]])}

    def session():
        ep = LocalEndpoint(OscillatorSolver(), "osc")
        ep.hello()
        ep.configure(p["model"], spec)
        ep.initialize(0.0)
        return ep

    a = session()
    first = _bits(a.step(0.0, 1e-3, u))
    a.save("c")
    exp = a.export_state("c")
    want = _bits(a.step(1e-3, 1e-3, u))
    b = session()
    b.import_state("c", exp.result["state"], exp.arrays)
    b.restore("c")
    assert _bits(b.outputs()) == first  # the outputs at t_a came back too
    assert _bits(b.step(1e-3, 1e-3, u)) == want


def _refused(ep, state, arrays, field, code=ErrorCode.INVALID_ARGUMENT):
    with pytest.raises(RemoteRunError) as info:
        ep.import_state("x", state, arrays)
    assert info.value.code == code, info.value
    assert info.value.details.get("field") == field, info.value
    return info.value


def test_a_foreign_or_malformed_state_is_refused_naming_its_field():
    exp, _ = _exported()
    state, arrays = exp.result["state"], dict(exp.arrays)
    ep = _session()
    for key, value in (("format", "pickle"), ("format_version", 2), ("solver", "soil"),
                       ("format_version", 1.0), ("t", "soon"), ("t", float("nan")),
                       ("counters", {"steps": 1})):
        _refused(ep, {**state, key: value}, arrays, f"args.state.{key}")
    # the same solver, configured with another model: another session's state
    other = _session(model={**CONFORMANCE_MODEL, "rate": 2.5})
    err = _refused(other, state, arrays, "args.state.fingerprint")
    assert "configured otherwise" in err.message
    # an array left out, one too many, one of another shape
    name = next(k for k in arrays if k.startswith("s."))
    short = {k: a for k, a in arrays.items() if k != name}
    err = _refused(ep, state, short, "args.state.inner[0].ref")
    assert name in err.message
    _refused(ep, state, {**arrays, "s.99": np.zeros(2)}, "arrays.s.99")
    wrong = {**arrays, name: np.zeros(N + 1)}
    err = _refused(ep, state, wrong, "args.state.inner[0]")
    assert f"float64[{N}]" in err.message
    # and nothing was stored: the tag restores nothing
    with pytest.raises(RemoteRunError) as info:
        ep.restore("x")
    assert info.value.code == ErrorCode.UNKNOWN_TAG


def test_export_of_an_unknown_tag_and_too_many_imports_are_refused():
    exp, _ = _exported()
    ep = _session()
    with pytest.raises(RemoteRunError) as info:
        ep.export_state("never-saved")
    assert info.value.code == ErrorCode.UNKNOWN_TAG
    ep.runtime.max_saved_states = 2
    ep.import_state("a", exp.result["state"], exp.arrays)
    ep.import_state("b", exp.result["state"], exp.arrays)
    ep.import_state("a", exp.result["state"], exp.arrays)  # a tag again: replaced
    with pytest.raises(RemoteRunError) as info:
        ep.import_state("c", exp.result["state"], exp.arrays)
    assert info.value.code == ErrorCode.INVALID_ARGUMENT
    assert info.value.details["field"] == "args.tag"


def _raw(runtime, op, args=None, arrays=None, version=(1, 4), rid=[0]):  # noqa: B006
    rid[0] += 1
    frames = [bytes(memoryview(f)) for f in encode_request(rid[0], op, args, arrays,
                                                            version=version)]
    return decode_reply([bytes(memoryview(f)) for f in runtime.handle(frames, b"A").frames])


@pytest.mark.parametrize("op", ["export", "import"])
def test_export_and_import_are_session_ops_of_running_only_and_of_protocol_1_4(op):
    args = {"tag": "t"} if op == "export" else {"tag": "t", "state": {}}
    steps = {
        State.NEW: [],
        State.GREETED: [("hello", {"protocol": [1, 4]})],
        State.CONFIGURED: [("hello", {"protocol": [1, 4]}),
                           ("configure", {"model": CONFORMANCE_MODEL,
                                          "coupling": CONFORMANCE_COUPLING.to_wire()})],
    }
    for state, seq in steps.items():
        rt = SolverRuntime(DecaySolver())
        for o, a in seq:  # a session of a 1.2 configure: owned by its routing id, no token
            assert _raw(rt, o, a, version=(1, 2)).ok
        rep = _raw(rt, op, args)
        assert rep.error["code"] == ErrorCode.WRONG_STATE and rt.state is state
        assert rep.error["details"]["allowed"] == ["RUNNING"]
    rt = SolverRuntime(DecaySolver())
    rep = _raw(rt, op, args, version=(1, 3))  # an op of a later minor than the request's
    assert rep.error["code"] == ErrorCode.UNKNOWN_OP and "1.4" in rep.error["message"]


def test_a_solver_that_does_not_declare_checkpoints_is_unsupported_both_ways():
    class NoCheckpoint(DecaySolver):
        CAPABILITIES = dataclasses.replace(DecaySolver.CAPABILITIES, checkpoint=False)

    ep = _session(NoCheckpoint())
    assert not ep.checkpoints
    with pytest.raises(RunError) as info:  # the client does not send it
        ep.export_state("c")
    assert info.value.code == ErrorCode.UNSUPPORTED and "checkpoint" in info.value.message
    ep.save("c")
    for op, args in (("export", {"tag": "c"}), ("import", {"tag": "c", "state": {}})):
        with pytest.raises(RemoteRunError) as info:
            ep.call(op, args)
        assert info.value.code == ErrorCode.UNSUPPORTED and info.value.details["field"] == op
    with pytest.raises(ValueError, match="needs rollback"):
        Capabilities("x", "1", {"x-t": ("lower",)}, rollback=False, checkpoint=True)


def test_a_1_3_server_is_driven_unchanged_and_never_sent_the_new_ops():
    with threaded_server(DecaySolver(), runtime=OneTwoRuntime) as address:
        from railcosim.protocol.client import SolverClient

        c = SolverClient(address, "decay")
        try:
            hello = c.hello().result
            assert hello["protocol"][1] < CHECKPOINT_MINOR and not c.checkpoints
            c.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
            c.initialize(0.0)
            c.save("c")
            with pytest.raises(RunError) as info:
                c.export_state("c")
            assert info.value.code == ErrorCode.UNSUPPORTED and "1.4" in info.value.message
            assert c.step(0.0, H, _inputs(0)).result["t"] == H  # the session goes on
            c.finalize()
        finally:
            c.close()


# ---- the kit's rule X1 -----------------------------------------------------------------


def _x1(solver, **kw):
    with threaded_server(solver, **kw) as ep:
        results = {r.rule_id: r for r in run_checks(ep, timeout=5)}
    assert list(results) == list(RULES)
    return results


def test_the_kit_checks_x1_on_a_correct_server():
    results = _x1(DecaySolver())
    x1 = results["X1"]
    assert x1.passed and not x1.skipped, x1.line()
    assert all(r.passed for r in results.values()), [r.line() for r in results.values()
                                                     if not r.passed]


@pytest.mark.parametrize(("solver", "because"), [
    (ExportOmitsStateSolver(), "differs bitwise"),
    (IgnoresImportSolver(), "t = 0.0"),
], ids=["export-omits-a-field", "ignores-the-import"])
def test_the_kit_fails_x1_on_a_broken_checkpoint(solver, because):
    results = _x1(solver)
    x1 = results["X1"]
    assert not x1.passed and because in x1.reason, x1.line()
    for rid in ("N3", "R1", "Q3", "F1"):  # only the checkpoint is broken
        assert results[rid].passed, results[rid].line()


def test_x1_passes_a_server_without_checkpoints_that_refuses_them_and_skips_older_ones():
    class NoCheckpoint(DecaySolver):
        CAPABILITIES = dataclasses.replace(DecaySolver.CAPABILITIES, checkpoint=False)

    x1 = _x1(NoCheckpoint())["X1"]
    assert x1.passed and not x1.skipped and "not declared" in x1.reason, x1.line()
    x1 = _x1(DecaySolver(), runtime=OneTwoRuntime)["X1"]
    assert x1.skipped and "1.2" in x1.reason


# ---- the state tree ---------------------------------------------------------------------


class _Thing:
    def __init__(self) -> None:
        self.a = np.arange(3.0)
        self.n = 2


def test_a_state_tree_round_trips_through_msgpack_exactly():
    tree = ([np.linspace(0, 1, 7).reshape(7, 1), np.arange(4, dtype=np.int32)], 5, 0.1,
            {"w": np.float64(2.5), ("src", "var"): True, 3: None},
            deque([1.0, 2.0], maxlen=4), [(0.25, "surface_000010.vtu")], np.bool_(True),
            np.zeros((0, 3)), _Thing())
    meta, arrays = encode(tree, classes=(_Thing,))
    meta = msgpack.unpackb(msgpack.packb(meta), strict_map_key=True)
    back = decode(meta, arrays, classes=(_Thing,))
    assert isinstance(back, tuple) and isinstance(back[0], list) and isinstance(back[4], deque)
    assert back[4].maxlen == 4 and back[3] == {"w": 2.5, ("src", "var"): True, 3: None}
    assert back[0][0].tobytes() == tree[0][0].tobytes() and back[0][1].dtype == np.int32
    assert back[0][0].flags.writeable and back[6] is True and back[7].shape == (0, 3)
    assert isinstance(back[8], _Thing) and back[8].n == 2
    check_like(back, tree)


@pytest.mark.parametrize(("meta", "arrays", "field"), [
    ({"t": "pickle", "v": []}, {}, "state.t"),
    ({"t": "array", "ref": "a9"}, {}, "state.ref"),
    ({"t": "list", "v": [{"t": "array", "ref": "a0"}, {"t": "array", "ref": "a0"}]},
     {"a0": np.zeros(1)}, "state[1].ref"),
    ({"t": "list", "v": []}, {"a0": np.zeros(1)}, "arrays.a0"),
    ({"t": "object", "class": "Popen", "v": {}}, {}, "state.class"),
    ({"t": "deque", "v": [1, 2], "maxlen": 1}, {}, "state.maxlen"),
    ({"t": "dict", "v": [[{"t": "list", "v": []}, 1]]}, {}, "state.v[0][0]"),
    ([1, 2], {}, "state"),
])
def test_a_state_tree_builds_only_its_own_types(meta, arrays, field):
    with pytest.raises(InvalidArgument) as info:
        decode(meta, arrays)
    assert info.value.field == field


def test_what_cannot_be_a_state_is_refused_naming_its_path():
    with pytest.raises(InvalidArgument) as info:
        encode({"ok": 1, "bad": [1, object()]})
    assert info.value.field == "state['bad'][1]" and "object" in info.value.message
    with pytest.raises(InvalidArgument, match="complex128"):
        encode((np.zeros(2, complex),))
    with pytest.raises(InvalidArgument) as info:
        check_like((np.zeros(3), [1.0]), (np.zeros(3), [1.0, 2.0], 0))
    assert info.value.field == "state" and "3 items" in info.value.message
