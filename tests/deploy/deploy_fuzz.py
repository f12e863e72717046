"""Hostile requests for a live solver server, as hypothesis strategies, and their runner.

Used by tests/deploy/test_fuzz.py (about 10^3 cases in CI) and by
bench/fuzz_server.py (10^5 by hand). Every case is a :class:`Case`, built
into frames against the runner's live context (the next request id, the
server's state and time from a ping), sent on one raw DEALER, and its reply
checked:

==============  ====================================================  ===========
kind            what is sent                                          expected
==============  ====================================================  ===========
raw             1-5 random frames (no/with delimiter, random bytes)   1xx
truncated       a valid request with its header or an array frame     100 / 102
                cut short
oversize        a valid step request with frames summing over         103, id and
                max_message_bytes (each frame under the hard limit)   op echoed
msgpack         headers msgpack accepts but the protocol does not:    100 / 101
                non-str keys, ext types, nesting over max_depth
header          a header map with each of v, id, op, args, arrays,    any typed
                packed valid or of a wrong type/range, plus unknown   code but 900
                keys
op              a valid header, op from the catalogue (not shutdown)  300 when the
                with valid or fuzzed args/arrays, or the op a correct op is not
                master sends next (moves the server through states);  allowed
                arrays one frame each or packed (protocol 1.1): the
                same verdict either way
configure       a valid configure with one model or coupling field    any typed
                replaced by a hostile value                           code but 900
==============  ====================================================  ===========

In every case: exactly one reply within ``REPLY_WAIT`` seconds, decodable,
echoing the request id when it was readable, and never INTERNAL (900: the
server met something it did not expect, a bug). ``shutdown`` is never sent.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import zmq
from hypothesis import strategies as st
from railcosim.oscillator_server.solver import example_configure
from railcosim.protocol.codec import DTYPES, decode_reply, encode_request
from railcosim.protocol.errors import ErrorCode
from railcosim.protocol.runtime import ALLOWED, OPS
from railcosim.protocol.solver import CouplingSpec
from railcosim.protocol.transport import Heartbeat, make_dealer
from railcosim.protocol.variables import VARIABLES, variable_shape

REPLY_WAIT = 5.0  # s: a reply later than this is a hung server
MAX_BYTES = 65536  # the fuzzed server's max_message_bytes: small, so oversize cases are cheap
FUZZ_OPS = tuple(op for op in OPS if op != "shutdown")
KNOWN_CODES = {int(c) for c in ErrorCode}


class FuzzFailure(AssertionError):  # noqa: N818 (an assertion, as pytest reports it)
    """The server broke a promise: no reply, an undecodable reply, INTERNAL, wrong code."""


@dataclass(frozen=True)
class Case:
    """One hostile request; ``params`` are what hypothesis drew (shown on failure)."""

    kind: str
    params: dict[str, Any] = field(default_factory=dict)


# ---- strategies ---------------------------------------------------------------------

_scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.binary(max_size=12)
)
values = st.recursive(
    _scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=8,
)
ARG_NAMES = ("t", "H", "order", "t0", "tag", "model", "coupling", "protocol", "client")

raw_cases = st.builds(
    lambda frames: Case("raw", {"frames": frames}),
    st.lists(st.binary(max_size=64), min_size=1, max_size=5),
)

truncated_cases = st.builds(
    lambda op, where, cut: Case("truncated", {"op": op, "where": where, "cut": cut}),
    st.sampled_from(FUZZ_OPS),
    st.sampled_from(["header", "array"]),
    st.floats(min_value=0.0, max_value=0.999),
)

oversize_cases = st.builds(
    lambda over, nframes: Case("oversize", {"over": over, "nframes": nframes}),
    st.integers(min_value=1, max_value=4096),
    st.integers(min_value=1, max_value=3),
)

msgpack_cases = st.one_of(
    st.builds(lambda k: Case("msgpack", {"int_key": k}), st.integers(-5, 5)),
    st.builds(lambda c: Case("msgpack", {"ext": c}), st.integers(0, 127)),
    st.builds(lambda d: Case("msgpack", {"depth": d}), st.integers(33, 200)),
)

_field_values = {
    "v": st.one_of(st.just([1, 0]), st.just([2, 0]), st.just([1, 7]), values),
    "id": st.one_of(st.just("next"), st.just("stale"), st.just("repeat"), values),
    "op": st.one_of(st.sampled_from(FUZZ_OPS), st.text(max_size=70), values),
    "args": st.one_of(st.dictionaries(st.sampled_from(ARG_NAMES), values, max_size=4), values),
    "arrays": st.one_of(
        st.just([]),
        st.lists(
            st.fixed_dictionaries(
                {
                    "name": values | st.sampled_from(sorted(VARIABLES)),
                    "dtype": values,
                    "shape": values,
                }
            ),
            max_size=3,
        ),
        values,
    ),
    # protocol 1.1 (PROTOCOL.md §4.1): with the 0-2 random frames below, packed layouts
    # of every wrong length, and a key of every wrong type
    "packed": st.one_of(st.just(False), st.just(True), values),
}
header_cases = st.builds(
    lambda fields, extra, omit, nframes: Case(
        "header", {"fields": fields, "extra": extra, "omit": omit, "nframes": nframes}
    ),
    st.fixed_dictionaries(_field_values),
    st.dictionaries(st.text(min_size=1, max_size=6), values, max_size=2),
    st.sets(st.sampled_from(sorted(_field_values)), max_size=2),
    st.integers(0, 2),
)

_array_specs = st.lists(
    st.tuples(
        st.sampled_from(sorted(VARIABLES)),
        st.sampled_from(sorted(DTYPES)),
        st.lists(st.integers(0, 3), max_size=3),
        st.sampled_from(["zeros", "random", "nan", "inf"]),
    ),
    max_size=2,
    unique_by=lambda a: a[0],
)
op_cases = st.builds(
    lambda op, valid, args, arrays, id_mode, pack: Case(
        "op",
        {"op": op, "valid": valid, "args": args, "arrays": arrays, "id": id_mode, "pack": pack},
    ),
    st.sampled_from(FUZZ_OPS),
    st.booleans(),
    st.dictionaries(st.sampled_from(ARG_NAMES), values, max_size=3),
    _array_specs,
    st.sampled_from(["next", "next", "next", "repeat", "stale"]),
    st.booleans(),
)

_MODEL_FIELDS = sorted(example_configure("x-t", "upper", 1)["model"])
_COUPLING_FIELDS = ["type", "role", "inputs", "outputs", "input_order", "n_points"]
#: A valid configure with one model or coupling field replaced: the solver's validation.
configure_cases = st.builds(
    lambda where, name, value, role: Case(
        "configure", {"where": where, "name": name, "value": value, "role": role}
    ),
    st.sampled_from(["model", "coupling"]),
    st.sampled_from(_MODEL_FIELDS + _COUPLING_FIELDS),
    values | st.sampled_from([0, -1, 1e308, -0.0, [0.0], [1.0, 2.0, 3.0], "x-t", "lower"]),
    st.sampled_from(["upper", "lower"]),
)

#: The op a correct master sends next in each state (RUNNING: one of several).
ADVANCE = {
    "NEW": ("hello",),
    "GREETED": ("configure",),
    "CONFIGURED": ("initialize",),
    "RUNNING": ("step", "step", "step", "save", "restore", "outputs", "finalize"),
    "FINALIZED": ("configure",),
}
advance_cases = st.builds(
    lambda pick: Case(
        "op", {"op": "advance", "valid": True, "args": {}, "arrays": [], "id": "next", "pick": pick}
    ),
    st.integers(0, 6),
)

#: Every kind, in these proportions: the op cases more often, since they drive the
#: state machine, and valid session steps so that RUNNING is reached and stepped in.
WEIGHTS = {
    "raw": (raw_cases, 2),
    "truncated": (truncated_cases, 1),
    "oversize": (oversize_cases, 1),
    "msgpack": (msgpack_cases, 1),
    "header": (header_cases, 3),
    "op": (op_cases, 3),
    "advance": (advance_cases, 5),
    "configure": (configure_cases, 2),
}
cases = st.sampled_from([k for k, (_, w) in WEIGHTS.items() for _ in range(w)]).flatmap(
    lambda kind: WEIGHTS[kind][0]
)


# ---- the runner ---------------------------------------------------------------------


def _packable(obj: Any) -> bytes | None:
    try:
        return msgpack.packb(obj, use_bin_type=True)
    except (TypeError, ValueError, OverflowError):
        return None


class Fuzzer:
    """One raw DEALER to the server; builds, sends and checks :class:`Case` s."""

    def __init__(self, endpoint: str, max_message_bytes: int):
        self.endpoint = endpoint
        self.max_bytes = max_message_bytes
        self.sock = make_dealer(zmq.Context.instance(), endpoint, heartbeat=Heartbeat())
        self.next_id = 1
        self.last_id = 0
        self.session: str | None = None  # the token of the fuzzer's session, once it has one
        self.state = "NEW"
        self.t: float | None = None
        self.spec: CouplingSpec | None = None  # the coupling of the last good configure
        self.sent = 0
        self.codes: Counter[int] = Counter()  # reply code (0 = ok) -> count
        self.states: Counter[str] = Counter()  # server state seen by the pings
        self.ok_ops: Counter[str] = Counter()  # op cases that succeeded

    def close(self) -> None:
        self.sock.close(0)

    # -- plumbing --

    def _take_id(self) -> int:
        rid = self.next_id
        self.next_id += 1
        return rid

    def exchange(self, frames: list[Any]) -> Any:
        """Send ``frames``; the decoded reply, or FuzzFailure when none comes in time."""
        self.sock.send_multipart(frames)
        self.sent += 1
        if not self.sock.poll(int(REPLY_WAIT * 1000)):
            raise FuzzFailure(f"no reply within {REPLY_WAIT} s (server hung or dead)")
        raw = self.sock.recv_multipart()
        try:
            reply = decode_reply(raw)
        except Exception as exc:
            raise FuzzFailure(f"undecodable reply {raw[:2]!r}: {exc}") from exc
        code = 0 if reply.ok else int(reply.error["code"])
        if reply.ok and reply.op == "configure":  # the session's token (protocol 1.3)
            self.session = reply.session
        self.codes[code] += 1
        if code == ErrorCode.INTERNAL:
            raise FuzzFailure(f"INTERNAL error reply: {reply.error}")
        if code and code not in KNOWN_CODES:
            raise FuzzFailure(f"unknown error code {code}: {reply.error}")
        return reply

    def ping(self) -> None:
        """Refresh the known state and time (and check the server still answers)."""
        rid = self._take_id()
        reply = self.exchange(encode_request(rid, "ping", session=self.session))
        if not (reply.ok and reply.id == rid):
            raise FuzzFailure(f"ping #{rid} not answered: {reply}")
        self.last_id = rid
        self.state, self.t = reply.result["state"], reply.result["t"]
        self.states[self.state] += 1

    @staticmethod
    def _expect(reply: Any, rid: int | None, codes: set[int] | None, what: str) -> None:
        if rid is not None and reply.id != rid:
            raise FuzzFailure(f"{what}: reply id {reply.id}, request id {rid}")
        got = 0 if reply.ok else int(reply.error["code"])
        if codes is not None and got not in codes:
            raise FuzzFailure(f"{what}: expected code in {sorted(codes)}, got {got}: {reply}")

    # -- cases --

    def run(self, case: Case) -> None:
        getattr(self, f"_run_{case.kind}")(**case.params)

    def _run_raw(self, frames: list[bytes]) -> None:
        reply = self.exchange(list(frames))
        self._expect(reply, None, {100, 101, 102, 103}, "random frames")

    def _valid_request(self, op: str, rid: int) -> list[Any]:
        arrays = {"ballast_force": np.linspace(0.0, 1.0, 6).reshape(2, 3)}
        args: dict[str, Any] = {"t": 0.0, "H": 1e-3, "order": 1, "tag": "x"}
        return encode_request(rid, op, args, arrays, session=self.session)

    def _run_truncated(self, op: str, where: str, cut: float) -> None:
        rid = self._take_id()
        frames = [bytes(f) for f in self._valid_request(op, rid)]
        i = 1 if where == "header" else 2
        frames[i] = frames[i][: int(cut * len(frames[i]))]
        reply = self.exchange(frames)
        # A cut header cannot echo the id; a cut array can (the header is intact).
        if where == "header":
            self._expect(reply, None, {int(ErrorCode.MALFORMED)}, "truncated header")
        else:
            self._expect(reply, rid, {int(ErrorCode.BAD_ARRAYS)}, "truncated array")

    def _run_oversize(self, over: int, nframes: int) -> None:
        rid = self._take_id()
        head = encode_request(rid, "step", {"t": 0.0, "H": 1e-3, "order": 0},
                              session=self.session)
        room = self.max_bytes + over - sum(len(bytes(f)) for f in head)
        sizes = [room // nframes] * nframes
        sizes[0] += room - sum(sizes)
        reply = self.exchange([*head, *(b"\0" * s for s in sizes)])
        self._expect(reply, rid, {int(ErrorCode.TOO_LARGE)}, "oversize message")
        if reply.op != "step":
            raise FuzzFailure(f"TOO_LARGE reply does not echo the op: {reply}")

    def _run_msgpack(self, int_key: int | None = None, ext: int | None = None, depth: int = 0):
        rid = self._take_id()
        header: dict[Any, Any] = {"v": [1, 0], "id": rid, "op": "ping", "args": {}, "arrays": []}
        if int_key is not None:
            header["args"] = {int_key: 1}
            expected = {int(ErrorCode.MALFORMED)}
        elif ext is not None:
            header["args"] = {"x": msgpack.ExtType(ext, b"abc")}
            expected = {int(ErrorCode.MALFORMED)}
        else:
            nested: Any = 0
            for _ in range(depth):
                nested = [nested]
            header["args"] = {"x": nested}
            # Over max_depth (32): BAD_HEADER; msgpack may refuse very deep input first.
            expected = {int(ErrorCode.BAD_HEADER), int(ErrorCode.MALFORMED)}
        reply = self.exchange([b"", msgpack.packb(header, use_bin_type=True)])
        self._expect(reply, None, expected, f"msgpack {header['args']!r:.60}")

    def _id_for(self, mode: Any) -> Any:
        if mode == "next":
            return self._take_id()
        if mode == "repeat":
            return self.last_id if self.last_id > 0 else self._take_id()
        if mode == "stale":
            return max(1, self.last_id - 1) if self.last_id > 1 else self._take_id()
        return mode

    def _run_header(
        self, fields: dict[str, Any], extra: dict[str, Any], omit: set[str], nframes: int
    ) -> None:
        header = {**extra, **{k: v for k, v in fields.items() if k not in omit}}
        if "id" in header:
            header["id"] = self._id_for(header["id"])
            if type(header["id"]) is int and header["id"] >= 2**40:
                # A valid huge id would be recorded and make every later id stale: that is
                # the protocol working, but it would end the run, so keep ids in reach.
                header["id"] = self._take_id()
        if header.get("op") == "shutdown":
            header["op"] = "ping"
        packed = _packable(header)
        if packed is None:
            return  # hypothesis drew something msgpack cannot encode: nothing to send
        reply = self.exchange([b"", packed, *(b"\0" * 8 for _ in range(nframes))])
        rid = header.get("id")
        if type(rid) is int and 1 <= rid < 2**40:
            self.next_id = max(self.next_id, rid + 1)
            if reply.id == rid and reply.ok:
                self.last_id = max(self.last_id, rid)
        self._expect(reply, None, None, "fuzzed header")
        if reply.ok and reply.op == "configure":
            self.spec = None  # configured by who knows what: refresh via a real configure

    def _run_configure(self, where: str, name: str, value: Any, role: str) -> None:
        self.ping()
        payload = example_configure("x-t", role, 1)
        payload[where][name] = value
        if _packable(payload) is None:
            return
        rid = self._take_id()
        reply = self.exchange(encode_request(rid, "configure", payload, session=self.session))
        allowed = self.state in {s.value for s in ALLOWED["configure"]}
        codes = None if allowed else {int(ErrorCode.WRONG_STATE)}
        self._expect(reply, rid, codes, f"configure with {where}.{name} = {value!r:.40}")
        self.last_id = rid
        if reply.ok:
            self.ok_ops["configure"] += 1
            try:
                self.spec = CouplingSpec.from_wire(payload["coupling"])
            except Exception:
                self.spec = None

    def _arrays(self, specs: list[tuple[str, str, list[int], str]]) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(len(specs))
        out = {}
        for name, dtype, shape, fill in specs:
            a = np.zeros(shape, dtype=DTYPES[dtype])
            if fill == "random":
                a = rng.integers(0, 2, size=shape).astype(DTYPES[dtype])
            elif fill in ("nan", "inf") and a.dtype.kind == "f" and a.size:
                a.flat[0] = math.nan if fill == "nan" else math.inf
            out[name] = a
        return out

    def _valid_args(self, op: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Arguments a correct master would send in the server's current state."""
        if op == "hello":
            return {"protocol": [1, 0], "client": "fuzz"}, {}
        if op == "configure":
            role = "upper" if self.next_id % 2 else "lower"
            payload = example_configure("x-t" if self.next_id % 3 else "x-x", role, 1)
            return {"model": payload["model"], "coupling": payload["coupling"]}, {}
        if op == "initialize":
            return {"t0": 0.0}, {}
        if op == "step":
            t = self.t if self.t is not None else 0.0
            arrays = {}
            if self.spec is not None:
                for name in self.spec.inputs:
                    arrays[name] = np.full((2, *variable_shape(name, 1)), 1e-3)
            return {"t": t, "H": 1e-3, "order": 1}, arrays
        if op in ("save", "restore"):
            return {"tag": "fuzz"}, {}
        return {}, {}

    def _run_op(
        self, op: str, valid: bool, args: dict, arrays: list, id: str, pick: int = 0,
        pack: bool = False,
    ) -> None:
        self.ping()
        if op == "advance":
            choices = ADVANCE[self.state]
            op = choices[pick % len(choices)]
        if valid:
            wire_args, wire_arrays = self._valid_args(op)
        else:
            wire_args, wire_arrays = args, self._arrays(arrays)
        if _packable(wire_args) is None:
            return
        rid = self._id_for(id)
        # Packed or not (two or more arrays), the server must reach the same verdict.
        reply = self.exchange(encode_request(rid, op, wire_args, wire_arrays, pack=pack,
                                                    session=self.session))
        # The expected code follows the server's order of checks (PROTOCOL.md §9):
        # finiteness (4) before the request id (6) before the state (7).
        finite = all(a.dtype.kind != "f" or np.isfinite(a).all() for a in wire_arrays.values())
        codes: set[int] | None
        if not finite:
            codes = {int(ErrorCode.NON_FINITE)}
        elif rid < self.last_id:
            codes = {int(ErrorCode.STALE_ID)}
        elif rid == self.last_id:
            codes = None  # the repeated id: the ping's reply, replayed
        elif self.state not in {s.value for s in ALLOWED[op]}:
            codes = {int(ErrorCode.WRONG_STATE)}
        else:
            codes = None
        self._expect(reply, rid, codes, f"{op} #{rid} ({id} id) in state {self.state}")
        if rid <= self.last_id:
            return
        self.last_id = rid
        if reply.ok:
            self.ok_ops[op] += 1
        if reply.ok and op == "configure":
            self.spec = CouplingSpec.from_wire(wire_args["coupling"]) if valid else None


def normal_session(ep_or_local, n_steps=5):
    """hello, configure (x-t lower), initialize, n steps, finalize: the outputs per step."""
    payload = example_configure("x-t", "lower", 1)
    c = ep_or_local
    c.hello()
    c.configure(payload["model"], CouplingSpec.from_wire(payload["coupling"]))
    outs = [c.initialize(0.0).arrays["ground_motion"].copy()]
    H = 1e-3
    for n in range(n_steps):
        u = np.array([[100.0 * n], [100.0 * (n + 1)]])
        outs.append(c.step(n * H, H, {"ballast_force": u}).arrays["ground_motion"].copy())
    c.finalize()
    return np.array(outs)
