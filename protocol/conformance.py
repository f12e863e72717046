"""The conformance kit: drive a live solver server through PROTOCOL.md, rule by rule.

:func:`run_checks` talks to any server (any language) over a plain DEALER
socket with hand-made frames, so it can send what a well-behaved client
never would, and returns one :class:`RuleResult` per rule (PROTOCOL.md §13).
``railcosim check ENDPOINT`` (:data:`check_command`) prints one line per rule
and exits non-zero on any failure.

The kit needs a valid ``configure`` payload for the server under test. It
takes ``model`` and ``coupling`` from its arguments or, failing that, from
the server's hello: a server MAY advertise a small example under
``capabilities.extra.conformance``::

    {"model": {...}, "coupling": CouplingSpec.to_wire(), "H": 0.001, "t0": 0.0,
     "input_scale": {"ground_motion": 1e-6}}

(``H``, ``t0`` and ``input_scale`` optional). Without one, the rules that
need a configured session are reported as skipped.

The kit expects a fresh server (state NEW) and leaves it FINALIZED. It
sends an oversize message of ``max_message_bytes`` bytes; for servers that
advertise more than 256 MiB that rule is skipped.

A rule that fails may leave the server elsewhere than the next rules expect (a step
it should have refused moved its time, a hello that should have changed nothing
dropped its session): after every failure the kit reads the server's state and time
again and, where it can, sets the session up again, so that one fault gives one
FAIL. A server that does not answer the first ping is reported once, as
:class:`~railcosim.protocol.errors.ServerUnreachable`, and no rule is run.

Protocol 1.2 servers are also held to their ``validate`` op and their
``capabilities.model_schema``: validate must answer what configure answers and
change nothing, for any peer; and every counterexample the schema implies
(:func:`railcosim.protocol.schema.counterexamples`, at most
:data:`MAX_COUNTEREXAMPLES`) must be refused naming exactly its dotted path, so
a schema that says more or less than the solver checks fails. Those rules are
skipped for older servers and for solvers without validate (UNSUPPORTED) or
without a schema.

Protocol 1.3 servers are held to their session tokens (rule O1): the kit keeps
the token its configure got and sends it with every request, as a master does,
and checks that session ops without it, or with a wrong one, are refused BUSY
(also from the owner's own connection), and that the token alone makes a
request the owner's, on a second connection too. Rule I3 holds every server
to the owner's reply cache, which no crowd of other peers may push out.
Everything the server says is shown escaped and truncated
(:func:`railcosim.protocol.logsafe.printable`): a report line is the kit's.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import click
import msgpack
import numpy as np
import zmq

from . import schema
from .codec import (
    CHECKPOINT_MINOR,
    PACKED_MINOR,
    PROTOCOL_VERSION,
    SESSION_MINOR,
    VALIDATE_MINOR,
    WireReply,
    decode_reply,
    encode_request,
)
from .errors import ErrorCode, InvalidArgument, ServerUnreachable
from .logsafe import printable
from .signals import MAX_ORDER
from .solver import COUPLING_ROLES, CouplingSpec, Interface
from .transport import Heartbeat, make_dealer
from .variables import VARIABLES, variable_shape

__all__ = [
    "MAX_COUNTEREXAMPLES",
    "RULES",
    "RuleResult",
    "check_command",
    "model_schema",
    "report",
    "run_checks",
]

InputsFactory = Callable[[CouplingSpec, int, int], Mapping[str, np.ndarray]]

#: Rule id -> title, in the order the kit runs them (PROTOCOL.md §13).
RULES: dict[str, str] = {
    "C1": "server answers ping in any state",
    "S1": "ops before hello are refused with WRONG_STATE",
    "V1": "a different major version is refused with VERSION; minor is negotiated",
    "H1": "hello returns protocol, capabilities, limits and state GREETED",
    "D1": "undecodable frames (bad msgpack, no delimiter) get MALFORMED",
    "D2": "a header that is not a valid map gets BAD_HEADER",
    "D3": "an unknown op gets UNKNOWN_OP",
    "D4": "an array dtype outside the allow-list gets BAD_ARRAYS",
    "D5": "array byte length, shape or frame count disagreeing with the header gets BAD_ARRAYS",
    "D6": "a message over max_message_bytes gets TOO_LARGE",
    "K1": "packed arrays (1.1) are decoded, and a bad packed layout gets BAD_ARRAYS",
    "S2": "ops that need a configured session are refused in GREETED",
    "Q1": "validate (1.2) of the example answers n_points and outputs, changing nothing",
    "Q2": "validate refuses an unknown model key, naming model.no_such_key",
    "M1": "the example conforms to model_schema; validate refuses each counterexample, "
          "naming its path",
    "E1": "configure refuses an unknown model key, naming model.no_such_key, and stays GREETED",
    "E2": "configure refuses an input order outside capabilities.input_orders with UNSUPPORTED",
    "E3": "configure refuses an unknown variable name at coupling.inputs[i] / "
          "coupling.outputs[i]",
    "N1": "configure returns n_points and every coupling output",
    "S3": "ops that need initialize are refused in CONFIGURED",
    "E4": "a failed configure returns to GREETED: the previous model cannot be initialized",
    "N2": "initialize returns every coupling output at t0",
    "S4": "configure and initialize are refused in RUNNING",
    "H2": "hello in RUNNING, from the owner or another peer, changes neither state nor session",
    "O1": "session ops without the session token (1.3), or with a wrong one, get BUSY; the "
          "token makes a request the owner's on any connection",
    "T1": "a step whose t is not the solver's time is refused; a t off by rounding is accepted",
    "A1": "non-finite input gets NON_FINITE and the solver does not advance",
    "A2": "input with the wrong per-sample shape gets BAD_SHAPE",
    "A3": "input that is not float64 gets INVALID_ARGUMENT",
    "A4": "a macro step H <= 0 or not finite is refused and the solver does not advance",
    "A5": "an input array beyond coupling.inputs, or one left out, gets INVALID_ARGUMENT",
    "A6": "a step input order outside capabilities.input_orders gets UNSUPPORTED",
    "N3": "step returns t+H, statistics and every coupling output; outputs repeats them",
    "K2": "a 1.0 request gets an unpacked reply; a 1.1 request the same arrays",
    "I1": "a repeated request id gets the cached reply without a second step",
    "I2": "an older request id gets STALE_ID",
    "I3": "the owner's last reply and id survive requests from many other peers",
    "R1": "save -> step -> restore -> step is bit-identical, also after the tag is saved "
          "again; unknown tag gets UNKNOWN_TAG",
    "X1": "export (1.4) of a saved state, imported into a new session and restored, steps "
          "bit-identically; a foreign or malformed state is refused naming its field",
    "Q3": "validate by the owner and by a second peer answers as configure did and leaves "
          "the running session as it was",
    "P1": "pipelined requests (step, outputs, ping sent at once) are answered in order",
    "B1": "another peer is refused with BUSY while the session is owned",
    "F1": "finalize returns a summary and moves to FINALIZED",
    "S5": "ops of a finished session are refused in FINALIZED",
    "N4": "configure from FINALIZED starts a new session (with a new token, 1.3)",
}

_OVERSIZE_CAP = 256 * 2**20

#: At most this many schema counterexamples are sent (rule M1), in their fixed order.
MAX_COUNTEREXAMPLES = 200

#: Other peers that ping between the owner's requests in rule I3: far more than the 16
#: peers a server must remember (PROTOCOL.md §9), so a table that evicts the owner does.
CROWD = 100

#: Ops that need the session's token while a session is owned (PROTOCOL.md §9), in the
#: order rule O1 sends them without it; shutdown last (a server that obeys it is gone).
TOKEN_OPS = ("step", "save", "restore", "outputs", "finalize", "shutdown")

_OWN = object()  # _Peer.frames: the peer's own session token

_REASON_LIMIT = 1000  # characters of a rule's reason in its report line


@dataclass(frozen=True)
class RuleResult:
    rule_id: str
    title: str
    passed: bool
    reason: str
    skipped: bool = False

    def line(self) -> str:
        tag = "SKIP" if self.skipped else ("PASS" if self.passed else "FAIL")
        # A reason quotes the server: one line, so that a server cannot print "PASS" lines.
        return f"{tag} {self.rule_id:<3} {self.title}" + (
            f" -- {printable(self.reason, _REASON_LIMIT)}" if self.reason else ""
        )


class RuleFailedError(Exception):
    """A rule is broken; the message says why."""


class RuleSkippedError(Exception):
    """A rule cannot be checked against this server; the message says why."""


class NoReplyError(RuleFailedError):
    """The server did not answer within the timeout."""


def expect(cond: bool, reason: str) -> None:
    if not cond:
        raise RuleFailedError(reason)


# ---- a raw peer -------------------------------------------------------------------


class _Peer:
    """A DEALER sending hand-made frames and waiting for the reply with a given id."""

    def __init__(self, endpoint: str, timeout: float, context: zmq.Context):
        self.sock = make_dealer(context, endpoint, heartbeat=Heartbeat())
        self.timeout = timeout
        self.next_id = 1
        #: The token of the session this peer's last configure started (1.3), sent with
        #: every request as a master sends it; None before, or from an older server.
        self.session: str | None = None

    def new_id(self) -> int:
        rid, self.next_id = self.next_id, self.next_id + 1
        return rid

    def frames(
        self,
        op: str,
        args: Mapping[str, Any] | None = None,
        arrays: Mapping[str, np.ndarray] | None = None,
        *,
        rid: int | None = None,
        version: Sequence[int] = PROTOCOL_VERSION,
        session: Any = _OWN,
    ) -> list[Any]:
        """Request frames; ``session``: a token other than the peer's own (None: none)."""
        return encode_request(
            self.new_id() if rid is None else rid, op, args, arrays, version=version,
            session=self.session if session is _OWN else session,
        )

    def send_raw(self, frames: Sequence[Any], expect_id: int | None = None) -> WireReply:
        return self.exchange(frames, expect_id)[1]

    def exchange(
        self, frames: Sequence[Any], expect_id: int | None = None
    ) -> tuple[list[bytes], WireReply]:
        """Send ``frames``; the reply with ``expect_id`` (any, if None), raw and decoded."""
        self.sock.send_multipart(list(frames))
        deadline = time.monotonic() + self.timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self.sock.poll(max(1, int(remaining * 1000))):
                raise NoReplyError(f"no reply within {self.timeout:g} s")
            raw = self.sock.recv_multipart()
            try:
                rep = decode_reply(raw)
            except Exception as exc:
                raise RuleFailedError(f"reply does not decode: {exc}") from exc
            if expect_id is None or rep.id == expect_id:
                if rep.ok and rep.op == "configure":
                    self.session = rep.session
                return raw, rep

    def receive_next(self) -> WireReply:
        """The next reply, whatever its id (pipelined requests)."""
        if not self.sock.poll(max(1, int(self.timeout * 1000))):
            raise NoReplyError(f"no reply within {self.timeout:g} s")
        raw = self.sock.recv_multipart()
        try:
            return decode_reply(raw)
        except Exception as exc:
            raise RuleFailedError(f"reply does not decode: {exc}") from exc

    def call(
        self,
        op: str,
        args: Mapping[str, Any] | None = None,
        arrays: Mapping[str, np.ndarray] | None = None,
        **kw: Any,
    ) -> WireReply:
        frames = self.frames(op, args, arrays, **kw)
        return self.send_raw(frames, msgpack.unpackb(frames[1])["id"])

    def close(self) -> None:
        self.sock.close(0)


def _code(rep: WireReply) -> int | None:
    return None if rep.ok else int(rep.error.get("code", -1))


def _describe(rep: WireReply) -> str:
    if rep.ok:
        return "ok"
    e = rep.error
    return printable(f"error {e.get('code')} {e.get('name', '')}: {e.get('message', '')}")


def _field(rep: WireReply) -> Any:
    details = rep.error.get("details") if not rep.ok else None
    return details.get("field") if isinstance(details, dict) else None


def _has_inf(value: Any) -> bool:
    if isinstance(value, float):
        return math.isinf(value)
    if isinstance(value, dict):
        return any(_has_inf(v) for v in value.values())
    if isinstance(value, list | tuple):
        return any(_has_inf(v) for v in value)
    return False


def _bytes(arrays: Mapping[str, np.ndarray]) -> dict[str, bytes]:
    return {n: a.tobytes() for n, a in arrays.items()}


def _bitwise_differences(want: Mapping[str, bytes], got: Mapping[str, np.ndarray]) -> list[str]:
    """Names of the arrays of ``want`` that ``got`` lacks or holds other bytes for."""
    return sorted(n for n, b in want.items() if n not in got or got[n].tobytes() != b)


def _answer_differences(a: WireReply, b: WireReply) -> list[str]:
    """How two configure/validate replies differ in what the master relies on."""
    out = []
    if a.result.get("n_points") != b.result.get("n_points"):
        out.append(f"n_points {a.result.get('n_points')!r} vs {b.result.get('n_points')!r}")
    outs_a, outs_b = a.result.get("outputs"), b.result.get("outputs")
    keys_a = sorted(outs_a) if isinstance(outs_a, dict) else outs_a
    keys_b = sorted(outs_b) if isinstance(outs_b, dict) else outs_b
    if keys_a != keys_b:
        out.append(f"outputs {keys_a} vs {keys_b}")
    if a.result.get("interface") != b.result.get("interface"):
        out.append("interface differs")
    pa, pb = a.arrays.get("point_positions"), b.arrays.get("point_positions")
    if (pa is None) != (pb is None) or (
            pa is not None and pb is not None and pa.tobytes() != pb.tobytes()):
        out.append("point_positions differ")
    return out


def _name(code: int) -> str:
    try:
        return f"{ErrorCode(code).name} ({code})"
    except ValueError:
        return str(code)


# ---- the kit ------------------------------------------------------------------------


class _Kit:
    def __init__(
        self,
        endpoint: str,
        model: Mapping[str, Any] | None,
        coupling: CouplingSpec | Mapping[str, Any] | None,
        inputs_factory: InputsFactory | None,
        timeout: float,
        context: zmq.Context,
        payload: Mapping[str, Any] | None,
    ):
        self.endpoint = endpoint
        self.context = context
        self.timeout = timeout
        self.peer = _Peer(endpoint, timeout, context)
        self.model = model
        self.coupling: CouplingSpec | None = (
            CouplingSpec.from_wire(coupling) if isinstance(coupling, Mapping) else coupling
        )
        self.inputs_factory = inputs_factory
        self.hello: dict[str, Any] = {}
        self.payload: dict[str, Any] = {}
        self.given_payload = dict(payload) if payload is not None else None
        self.n_points = 0
        self.t0 = 0.0
        self.H = 1e-3
        self.t = 0.0
        self.step_index = 0
        self.initial_state = ""
        self.configured = False
        self.running = False
        self.finalized = False
        self.last_step: tuple[WireReply, list[Any]] | None = None
        self.configure_reply: WireReply | None = None
        self.validate_reply: WireReply | None = None  # Q1's, to hold against configure's
        self.no_validate = ""  # why validate cannot be checked, once known
        self.restore_exact = False  # R1 passed: a restore puts the state back bit for bit
        self.gone = ""  # why the server cannot be checked any further, once it stops answering
        self.lost = ""  # why the session the next rules need could not be set up again

    # ---- helpers ----------------------------------------------------------------------

    def ping(self, peer: _Peer | None = None) -> dict[str, Any]:
        rep = (peer or self.peer).call("ping")
        expect(rep.ok, f"ping refused: {_describe(rep)}")
        return rep.result

    def still_answers(self, what: str) -> None:
        try:
            self.ping()
        except RuleFailedError as exc:
            raise RuleFailedError(f"server stopped answering ping after {what}: {exc}") from None

    def expect_error(self, rep: WireReply, code: ErrorCode, what: str) -> None:
        got = _code(rep)
        expect(got == int(code), f"{what}: expected {_name(code)}, got {_describe(rep)}")
        msg = rep.error.get("message")
        expect(isinstance(msg, str) and bool(msg), f"{what}: error reply without a message")

    def inputs(self, order: int | None = None) -> dict[str, np.ndarray]:
        """The next step's inputs; ``order``: of another order than the configured one
        (the kit's own pattern then, whatever ``inputs_factory`` says)."""
        cs = self.coupling
        if cs is None:
            raise RuleSkippedError("no coupling")
        if self.inputs_factory is not None and order is None:
            return {
                k: np.asarray(v)
                for k, v in self.inputs_factory(cs, self.n_points, self.step_index).items()
            }
        scales = self.payload.get("input_scale", {})
        out = {}
        k = cs.input_order if order is None else order
        for name in cs.inputs:
            shape = (k + 1, *variable_shape(name, self.n_points))
            pattern = 1.0 + 0.25 * np.sin(np.arange(math.prod(shape)) + self.step_index)
            out[name] = float(scales.get(name, 1e-6)) * pattern.reshape(shape)
        return out

    def step_args(self) -> dict[str, Any]:
        order = self.coupling.input_order if self.coupling else 0
        return {"t": self.t, "H": self.H, "order": order}

    def need(self, flag: bool, what: str) -> None:
        if not flag:
            raise RuleSkippedError(self.lost or f"needs {what}, which did not succeed")

    def need_payload(self) -> None:
        if self.model is None or self.coupling is None:
            raise RuleSkippedError("no configure payload")

    def expect_time(self, what: str) -> None:
        """The solver is still at the kit's ``t`` (a refused request did not advance it)."""
        t = self.ping().get("t")
        expect(t == self.t, f"after {what} the solver is at t = {t!r}, not {self.t!r}")

    def undeclared_order(self) -> int:
        """The lowest input order the server did not declare (MAX_ORDER + 1 if it declared
        them all: an order no server can take)."""
        caps = self.hello.get("capabilities")
        declared = caps.get("input_orders") if isinstance(caps, dict) else None
        declared = declared if isinstance(declared, list) else []
        return next((k for k in range(MAX_ORDER + 1) if k not in declared), MAX_ORDER + 1)

    def configure_refused(
        self, args: Mapping[str, Any], code: ErrorCode, field: str, what: str
    ) -> None:
        """configure with ``args`` refused with ``code`` naming ``field``, leaving GREETED."""
        rep = self.peer.call("configure", args)
        self.expect_error(rep, code, what)
        expect(_field(rep) == field, f"{what}: details.field is {_field(rep)!r}, not {field!r}")
        state = self.ping().get("state")
        expect(state == "GREETED", f"after the refused {what} the state is {state!r}, not GREETED")

    # ---- after a failed rule -----------------------------------------------------------

    def expected_state(self) -> str | None:
        """The state the rules still to run expect, once a session was set up."""
        if self.finalized:
            return "FINALIZED"
        if self.running:
            return "RUNNING"
        return "CONFIGURED" if self.configured else None

    def resync(self, after: str) -> None:
        """Read the server's time and state again after rule ``after`` failed, and set the
        session the next rules expect up again where the failure changed it, so that they
        check their own rule rather than fail for this one's."""
        try:
            now = self.ping()
        except NoReplyError:
            self.gone = f"the server stopped answering during rule {after}"
            return
        except RuleFailedError:
            return  # ping itself misbehaves: C1 and the next rules say so
        t = now.get("t")
        if isinstance(t, int | float) and not isinstance(t, bool):
            self.t = float(t)
        want, state = self.expected_state(), now.get("state")
        if want in (None, "FINALIZED", state):
            return
        try:
            self._set_up(want, state)
        except RuleFailedError as exc:
            self.configured = self.running = False
            self.lost = f"the session could not be set up again after {after} failed: {exc}"

    def _set_up(self, want: str, state: Any) -> None:
        """From ``state`` to ``want`` (CONFIGURED or RUNNING) with the example payload."""
        if state == "RUNNING":
            rep = self.peer.call("finalize")
            expect(rep.ok, f"finalize refused: {_describe(rep)}")
        args, _ = self.valid_request("configure")
        rep = self.peer.call("configure", args)
        expect(rep.ok, f"configure refused: {_describe(rep)}")
        if want == "RUNNING":
            rep = self.peer.call("initialize", {"t0": self.t0})
            expect(rep.ok, f"initialize refused: {_describe(rep)}")
            self.t = self.t0

    def wrong_state_ops(self, ops: Sequence[str], state: str) -> None:
        bad = []
        for op in ops:
            args, arrays = self.valid_request(op)
            rep = self.peer.call(op, args, arrays)
            if _code(rep) != ErrorCode.WRONG_STATE:
                bad.append(f"{op} -> {_describe(rep)}")
        expect(not bad, f"in {state}: " + "; ".join(bad))
        got = self.ping().get("state")
        expect(got == state, f"refused ops changed the state from {state} to {got!r}")

    def valid_request(self, op: str) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
        """Arguments that would be valid for ``op`` in the right state."""
        if op == "configure":
            return (
                {
                    "model": dict(self.model or {}),
                    "coupling": self.coupling.to_wire() if self.coupling else {},
                },
                None,
            )
        if op == "initialize":
            return {"t0": self.t0}, None
        if op == "step":
            arrays = self.inputs() if (self.coupling and self.n_points) else {}
            return self.step_args(), arrays
        if op in ("save", "restore"):
            return {"tag": "kit-state"}, None
        return {}, None

    def check_outputs(self, rep: WireReply, what: str) -> None:
        cs = self.coupling
        if cs is None:
            return
        for name in cs.outputs:
            expect(name in rep.arrays, f"{what}: output {name!r} missing")
            a = rep.arrays[name]
            want = variable_shape(name, self.n_points)
            expect(a.shape == want, f"{what}: {name} has shape {a.shape}, expected {want}")
            expect(a.dtype == np.float64, f"{what}: {name} has dtype {a.dtype}, not float64")
            expect(bool(np.isfinite(a).all()), f"{what}: {name} is not finite")

    def check_interface(self, rep: WireReply, what: str) -> None:
        """A declared ``interface`` parses (PROTOCOL.md §5.2) and has n_points points."""
        wire = rep.result.get("interface")
        if wire is None:
            return
        try:
            iface = Interface.from_wire(wire, "interface")
        except InvalidArgument as exc:
            raise RuleFailedError(f"{what}: result.{exc.field}: {exc.message}") from None
        n = rep.result.get("n_points")
        expect(iface.n_points == n,
               f"{what}: interface declares {iface.n_points} point(s), n_points is {n!r}")

    def need_validate(self, done: str = "") -> None:
        """Skip a validate rule when it cannot be checked: protocol < 1.2, no payload, or a
        solver without validate. ``done``: what the rule checked before it needed one."""
        prefix = f"{done}; " if done else ""
        minor = self.negotiated_minor()
        if minor < VALIDATE_MINOR:
            raise RuleSkippedError(f"{prefix}hello negotiated protocol 1.{minor}: no validate")
        if self.model is None or self.coupling is None:
            raise RuleSkippedError(f"{prefix}no configure payload to validate")
        if self.no_validate:
            raise RuleSkippedError(prefix + self.no_validate)

    def validate(self, model: Mapping[str, Any], peer: _Peer | None = None) -> WireReply:
        """``validate`` of ``model`` with the payload's coupling; skips the rule when the
        solver implements none (UNSUPPORTED naming ``validate``)."""
        args = {"model": dict(model), "coupling": self.coupling.to_wire() if self.coupling else {}}
        rep = (peer or self.peer).call("validate", args)
        if _code(rep) == ErrorCode.UNSUPPORTED and _field(rep) == "validate":
            self.no_validate = "the solver implements no validate (UNSUPPORTED)"
            raise RuleSkippedError(self.no_validate)
        return rep

    def check_validate_result(self, rep: WireReply, what: str) -> int:
        """The typed result a configure would give (PROTOCOL.md §5.2); its n_points."""
        expect(rep.ok, f"{what} of the example payload refused: {_describe(rep)}")
        n = rep.result.get("n_points")
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            raise RuleFailedError(f"{what}: result.n_points must be an int >= 1, got {n!r}")
        outs = rep.result.get("outputs")
        if not isinstance(outs, dict):
            raise RuleFailedError(f"{what}: result.outputs must be a map")
        for name in self.coupling.outputs if self.coupling else ():
            info = outs.get(name)
            expect(isinstance(info, dict) and isinstance(info.get("unit"), str)
                   and isinstance(info.get("shape"), list),
                   f"{what}: result.outputs[{name!r}] must be {{shape: list, unit: str}}, "
                   f"got {info!r}")
        expect(isinstance(rep.result.get("info", {}), dict), f"{what}: result.info must be a map")
        pp = rep.arrays.get("point_positions")
        expect(pp is None or (pp.shape == (n,) and pp.dtype == np.float64),
               f"{what}: point_positions must be float64 ({n},)")
        self.check_interface(rep, what)
        return n

    # ---- rules ---------------------------------------------------------------------

    def rule_c1(self) -> str:
        state = self.ping().get("state")
        expect(isinstance(state, str), f"ping result.state must be a string, got {state!r}")
        self.initial_state = str(state)
        return f"state {state}"

    def rule_s1(self) -> str:
        if self.initial_state != "NEW":
            raise RuleSkippedError(f"server is not fresh (state {self.initial_state})")
        self.wrong_state_ops(["configure", "initialize", "step", "finalize"], "NEW")
        return ""

    def rule_v1(self) -> str:
        rep = self.peer.call(
            "hello", {"protocol": [99, 0], "client": "conformance"}, version=(99, 0)
        )
        self.expect_error(rep, ErrorCode.VERSION, "hello with v = [99, 0]")
        rep = self.peer.call("hello", {"protocol": [99, 0], "client": "conformance"})
        self.expect_error(rep, ErrorCode.VERSION, "hello with args.protocol = [99, 0]")
        minor = PROTOCOL_VERSION[1] + 50
        rep = self.peer.call(
            "hello",
            {"protocol": [PROTOCOL_VERSION[0], minor], "client": "conformance"},
            version=(PROTOCOL_VERSION[0], minor),
        )
        expect(rep.ok, f"hello with a newer minor version refused: {_describe(rep)}")
        proto = rep.result.get("protocol")
        expect(
            isinstance(proto, list)
            and len(proto) == 2
            and proto[0] == PROTOCOL_VERSION[0]
            and isinstance(proto[1], int)
            and proto[1] <= minor,
            f"negotiated protocol must be [{PROTOCOL_VERSION[0]}, <= {minor}], got {proto!r}",
        )
        return f"negotiated {proto}"

    def rule_h1(self) -> str:
        rep = self.peer.call(
            "hello", {"protocol": list(PROTOCOL_VERSION), "client": "railcosim-conformance"}
        )
        expect(rep.ok, f"hello refused: {_describe(rep)}")
        r = rep.result
        self.hello = r
        proto = r.get("protocol")
        expect(
            isinstance(proto, list) and len(proto) == 2 and proto[0] == PROTOCOL_VERSION[0],
            f"result.protocol must be [{PROTOCOL_VERSION[0]}, minor], got {proto!r}",
        )
        caps = r.get("capabilities")
        if not isinstance(caps, dict):
            raise RuleFailedError("result.capabilities must be a map")
        for key, typ in (
            ("name", str),
            ("version", str),
            ("coupling", dict),
            ("input_orders", list),
            ("rollback", bool),
        ):
            expect(
                isinstance(caps.get(key), typ),
                f"capabilities.{key} must be a {typ.__name__}, got {caps.get(key)!r}",
            )
        for ctype, roles in caps["coupling"].items():
            expect(
                isinstance(roles, list) and all(x in COUPLING_ROLES for x in roles),
                f"capabilities.coupling[{ctype!r}] must list roles from {COUPLING_ROLES}",
            )
        expect(
            all(o in (0, 1, 2) for o in caps["input_orders"]),
            f"capabilities.input_orders must be within 0..2, got {caps['input_orders']}",
        )
        limits = r.get("limits")
        expect(
            isinstance(limits, dict)
            and isinstance(limits.get("max_message_bytes"), int)
            and limits["max_message_bytes"] > 0,
            "result.limits.max_message_bytes must be a positive integer",
        )
        expect(
            r.get("state") == "GREETED" or self.initial_state != "NEW",
            f"state after hello must be GREETED, got {r.get('state')!r}",
        )
        self._resolve_payload(caps)
        return f"{caps['name']} {caps['version']}"

    def _resolve_payload(self, caps: Mapping[str, Any]) -> None:
        extra = caps.get("extra")
        advertised = extra.get("conformance") if isinstance(extra, dict) else None
        if self.given_payload is not None:
            self.payload = self.given_payload
        elif isinstance(advertised, dict):
            self.payload = advertised
        if self.model is None and isinstance(self.payload.get("model"), dict):
            self.model = self.payload["model"]
        if self.coupling is None and isinstance(self.payload.get("coupling"), dict):
            try:
                self.coupling = CouplingSpec.from_wire(self.payload["coupling"])
            except InvalidArgument as exc:
                raise RuleFailedError(
                    f"the configure payload is not valid: {exc.message}") from None
        self.H = float(self.payload.get("H", self.H))
        self.t0 = float(self.payload.get("t0", self.t0))
        self.t = self.t0

    def rule_d1(self) -> str:
        for frames, what in (
            ([b"", b"\xc1"], "header byte 0xc1"),
            ([b"", b"\x93\x01"], "truncated msgpack"),
            ([b"\xc1"], "no empty delimiter frame"),
        ):
            rep = self.peer.send_raw(frames)
            self.expect_error(rep, ErrorCode.MALFORMED, what)
            self.still_answers(what)
        return ""

    def rule_d2(self) -> str:
        bad = [
            ({"v": [1, 0], "op": "ping"}, "missing id"),
            ({"v": [1, 0], "id": self.peer.new_id(), "op": 7}, "op not a string"),
            ({"v": "1.0", "id": self.peer.new_id(), "op": "ping"}, "v not a list"),
        ]
        rep = self.peer.send_raw([b"", msgpack.packb([1, 2, 3])])
        self.expect_error(rep, ErrorCode.BAD_HEADER, "header that is a list")
        for header, what in bad:
            rep = self.peer.send_raw([b"", msgpack.packb(header)])
            self.expect_error(rep, ErrorCode.BAD_HEADER, what)
        self.still_answers("bad headers")
        return ""

    def rule_d3(self) -> str:
        rep = self.peer.call("teleport")
        self.expect_error(rep, ErrorCode.UNKNOWN_OP, "op 'teleport'")
        self.still_answers("an unknown op")
        return ""

    def _raw_step(
        self, descs: list[dict[str, Any]], payload: list[bytes], **extra: Any
    ) -> WireReply:
        rid = self.peer.new_id()
        header = {
            "v": list(PROTOCOL_VERSION),
            "id": rid,
            "op": "step",
            "args": self.step_args(),
            "arrays": descs,
            **extra,
        }
        return self.peer.send_raw([b"", msgpack.packb(header), *payload], rid)

    def negotiated_minor(self) -> int:
        """The minor version hello (H1) negotiated; 0 when it did not say."""
        proto = self.hello.get("protocol")
        if isinstance(proto, list) and len(proto) == 2 and isinstance(proto[1], int):
            return int(proto[1])
        return 0

    def rule_d4(self) -> str:
        for dtype in ("complex128", "float16", ">f8", "object"):
            rep = self._raw_step([{"name": "x", "dtype": dtype, "shape": [2]}], [b"\0" * 16])
            self.expect_error(rep, ErrorCode.BAD_ARRAYS, f"dtype {dtype!r}")
        self.still_answers("bad dtypes")
        return ""

    def rule_d5(self) -> str:
        d = {"name": "x", "dtype": "float64", "shape": [3]}
        for descs, payload, what in (
            ([d], [b"\0" * 23], "23 bytes for float64[3]"),
            ([{**d, "shape": [2, 2]}], [b"\0" * 24], "24 bytes for float64[2, 2]"),
            ([d], [], "descriptor without frame"),
            ([d], [b"\0" * 24, b"\0" * 24], "extra frame"),
            ([], [b"\0" * 8], "frame without descriptor"),
        ):
            rep = self._raw_step(descs, payload)
            self.expect_error(rep, ErrorCode.BAD_ARRAYS, what)
        self.still_answers("mismatched arrays")
        return ""

    def rule_d6(self) -> str:
        limit = self.hello.get("limits", {}).get("max_message_bytes")
        if not isinstance(limit, int):
            raise RuleSkippedError("hello did not advertise max_message_bytes")
        if limit > _OVERSIZE_CAP:
            raise RuleSkippedError(f"max_message_bytes = {limit} is over the kit's 256 MiB cap")
        n = limit // 8 + 1  # one frame of just over `limit` bytes, within 2x the limit
        rep = self._raw_step([{"name": "x", "dtype": "float64", "shape": [n]}], [bytes(8 * n)])
        self.expect_error(rep, ErrorCode.TOO_LARGE, f"a {8 * n}-byte message")
        self.still_answers("an oversize message")
        return f"limit {limit} bytes"

    def rule_k1(self) -> str:
        minor = self.negotiated_minor()
        if minor < PACKED_MINOR:
            raise RuleSkippedError(f"hello negotiated protocol 1.{minor}: no packed arrays")
        descs = [
            {"name": "k", "dtype": "int32", "shape": [1]},
            {"name": "x", "dtype": "float64", "shape": [2]},
        ]
        k = np.array([7], dtype="<i4").tobytes()
        x = np.array([1.0, 2.0], dtype="<f8").tobytes()
        good = k + bytes(4) + x  # x at byte 8: the next multiple of 8 after k's 4 bytes
        rep = self._raw_step(descs, [good], packed=True)
        # Decoded, then refused for the state (GREETED), as any step here: not a decode error.
        self.expect_error(rep, ErrorCode.WRONG_STATE, "a well-formed packed step in GREETED")
        for payload, what in (
            ([good[:-1]], "a packed frame 1 byte short"),
            ([good + b"\0"], "a packed frame 1 byte long"),
            ([good[:8], good[8:]], "packed arrays in two frames"),
            ([k + x], "x at byte 4, not padded to 8"),
        ):
            rep = self._raw_step(descs, payload, packed=True)
            self.expect_error(rep, ErrorCode.BAD_ARRAYS, what)
        rep = self._raw_step(descs, [good], packed="yes")
        self.expect_error(rep, ErrorCode.BAD_HEADER, 'packed = "yes"')
        self.still_answers("packed messages")
        return ""

    def rule_s2(self) -> str:
        self.wrong_state_ops(
            ["initialize", "step", "save", "restore", "outputs", "finalize"], "GREETED"
        )
        return ""

    def rule_q1(self) -> str:
        self.need_validate()
        before = self.ping()
        rep = self.validate(self.model or {})
        n = self.check_validate_result(rep, "validate")
        after = self.ping()
        expect(after == before, f"validate changed the server: ping answered {before} before, "
               f"{after} after")
        self.validate_reply = rep
        return f"{n} coupling point(s)" + (", interface declared" if "interface" in rep.result
                                           else "")

    def rule_q2(self) -> str:
        self.need_validate()
        before = self.ping()
        key = f"model.{schema.UNKNOWN_KEY}"
        rep = self.validate({**(self.model or {}), schema.UNKNOWN_KEY: 1.0})
        self.expect_error(rep, ErrorCode.INVALID_ARGUMENT, f"validate with {key}")
        expect(_field(rep) == key, f"validate with {key}: details.field is {_field(rep)!r}")
        after = self.ping()
        expect(after == before, f"a refused validate changed the server: {before} -> {after}")
        return ""

    def rule_m1(self) -> str:
        caps = self.hello.get("capabilities")
        sch = caps.get("model_schema") if isinstance(caps, dict) else None
        if sch is None:
            raise RuleSkippedError("the server publishes no capabilities.model_schema")
        expect(isinstance(sch, dict), "capabilities.model_schema must be a map")
        if self.model is None:
            raise RuleSkippedError("no configure payload to hold against the schema")
        bad = schema.violations(self.model, sch)
        expect(not bad, "the example model does not conform to model_schema: "
               + "; ".join(f"{p}: {m}" for p, m in bad[:3]))
        self.need_validate("the example conforms")
        before = self.ping()
        cases = list(itertools.islice(
            schema.counterexamples(self.model, sch), MAX_COUNTEREXAMPLES + 1))
        more = len(cases) > MAX_COUNTEREXAMPLES
        cases = cases[:MAX_COUNTEREXAMPLES]
        problems = []
        for path, model, why in cases:
            problem = self._refusal_problem(self.validate(model), path, model)
            if problem:
                problems.append(f"{path} ({why}): {problem}")
        after = self.ping()
        expect(after == before, f"refused validates changed the server: {before} -> {after}")
        expect(not problems, f"{len(problems)} of {len(cases)} counterexamples not refused as "
               "model_schema says: " + "; ".join(problems[:3]))
        return f"{len(cases)} counterexamples refused" + (
            f" (the first {MAX_COUNTEREXAMPLES}; the schema implies more)" if more else "")

    @staticmethod
    def _refusal_problem(rep: WireReply, path: str, model: Any) -> str:
        """What is wrong with ``rep`` as the refusal of a counterexample at ``path``."""
        if rep.ok:
            return "accepted"
        codes = {int(ErrorCode.INVALID_ARGUMENT)}
        if _has_inf(model):  # an infinite number may be NON_FINITE (PROTOCOL.md §7)
            codes.add(int(ErrorCode.NON_FINITE))
        if _code(rep) not in codes:
            return f"answered {_describe(rep)}"
        if _field(rep) != path:
            return f"details.field is {_field(rep)!r}"
        return ""

    def rule_e1(self) -> str:
        self.need_payload()
        key = f"model.{schema.UNKNOWN_KEY}"
        args, _ = self.valid_request("configure")
        args["model"] = {**args["model"], schema.UNKNOWN_KEY: 1.0}
        self.configure_refused(args, ErrorCode.INVALID_ARGUMENT, key, f"configure with {key}")
        return ""

    def rule_e2(self) -> str:
        self.need_payload()
        order = self.undeclared_order()
        args, _ = self.valid_request("configure")
        args["coupling"] = {**args["coupling"], "input_order": order}
        self.configure_refused(args, ErrorCode.UNSUPPORTED, "coupling.input_order",
                               f"configure with input_order {order}")
        return f"input order {order}"

    def rule_e3(self) -> str:
        self.need_payload()
        name = "kit_no_such_variable"
        for key in ("inputs", "outputs"):
            args, _ = self.valid_request("configure")
            names = [*args["coupling"][key], name]
            args["coupling"] = {**args["coupling"], key: names}
            self.configure_refused(args, ErrorCode.INVALID_ARGUMENT,
                                   f"coupling.{key}[{len(names) - 1}]",
                                   f"configure naming {name!r} in coupling.{key}")
        return ""

    def rule_n1(self) -> str:
        if self.model is None or self.coupling is None:
            raise RuleSkippedError(
                "no configure payload: pass model/coupling or advertise "
                "capabilities.extra.conformance"
            )
        for name in (*self.coupling.inputs, *self.coupling.outputs):
            if name not in VARIABLES:
                raise RuleFailedError(f"coupling names unknown variable {name!r}")
        args, _ = self.valid_request("configure")
        rep = self.peer.call("configure", args)
        expect(rep.ok, f"configure refused: {_describe(rep)}")
        n = rep.result.get("n_points")
        if not (isinstance(n, int) and n >= 1):
            raise RuleFailedError(f"result.n_points must be an int >= 1, got {n!r}")
        self.n_points = n
        outs = rep.result.get("outputs")
        if not isinstance(outs, dict):
            raise RuleFailedError("result.outputs must be a map")
        for name in self.coupling.outputs:
            info = outs.get(name)
            expect(
                isinstance(info, dict)
                and isinstance(info.get("unit"), str)
                and isinstance(info.get("shape"), list),
                f"result.outputs[{name!r}] must be {{shape: list, unit: str}}, got {info!r}",
            )
        if "point_positions" in rep.arrays:
            pp = rep.arrays["point_positions"]
            expect(
                pp.shape == (self.n_points,) and pp.dtype == np.float64,
                f"point_positions must be float64 ({self.n_points},), got {pp.dtype}{pp.shape}",
            )
        self.check_interface(rep, "configure")
        state = self.ping().get("state")
        expect(state == "CONFIGURED", f"state after configure is {state!r}")
        self.configure_reply = rep
        self.configured = True
        return f"{self.n_points} coupling point(s)"

    def rule_s3(self) -> str:
        self.need(self.configured, "configure (N1)")
        self.wrong_state_ops(["step", "save", "restore", "outputs"], "CONFIGURED")
        return ""

    def rule_e4(self) -> str:
        self.need(self.configured, "configure (N1)")
        # Any refusal will do; a coupling type nobody declares is one no other rule needs.
        args, _ = self.valid_request("configure")
        args["coupling"] = {**args["coupling"], "type": "kit-no-such-type"}
        rep = self.peer.call("configure", args)
        code = _code(rep)
        expect(code is not None and code // 100 == 4,
               f"configure with coupling.type 'kit-no-such-type' in CONFIGURED: expected a "
               f"4xx refusal, got {_describe(rep)}")
        state = self.ping().get("state")
        expect(state == "GREETED", f"a failed configure in CONFIGURED left the state {state!r}, "
               "not GREETED: the previous model is still in use")
        rep = self.peer.call("initialize", {"t0": self.t0})
        self.expect_error(rep, ErrorCode.WRONG_STATE, "initialize after a failed configure")
        args, _ = self.valid_request("configure")
        rep = self.peer.call("configure", args)
        expect(rep.ok, f"configure after the failed one refused: {_describe(rep)}")
        return ""

    def rule_n2(self) -> str:
        self.need(self.configured, "configure (N1)")
        rep = self.peer.call("initialize", {"t0": self.t0})
        expect(rep.ok, f"initialize refused: {_describe(rep)}")
        expect(rep.result.get("t") == self.t0, f"result.t = {rep.result.get('t')!r} != t0")
        self.check_outputs(rep, "initialize")
        state = self.ping().get("state")
        expect(state == "RUNNING", f"state after initialize is {state!r}")
        self.running = True
        return ""

    def rule_s4(self) -> str:
        self.need(self.running, "initialize (N2)")
        self.wrong_state_ops(["configure", "initialize"], "RUNNING")
        return ""

    def rule_h2(self) -> str:
        self.need(self.running, "initialize (N2)")
        before = self.ping()
        outs_before = self.peer.call("outputs")
        expect(outs_before.ok, f"outputs refused: {_describe(outs_before)}")
        other = _Peer(self.endpoint, self.timeout, self.context)
        try:
            for who, peer in (("the owner", self.peer), ("a second peer", other)):
                rep = peer.call("hello", {"protocol": list(PROTOCOL_VERSION),
                                          "client": "railcosim-conformance"})
                expect(rep.ok, f"hello from {who} in RUNNING refused: {_describe(rep)}")
                got = rep.result.get("state")
                expect(got == "RUNNING", f"hello from {who} in RUNNING answered state {got!r}")
                after = self.ping()
                expect(after == before, f"hello from {who} changed the server: ping answered "
                       f"{before} before, {after} after")
        finally:
            other.close()
        outs_after = self.peer.call("outputs")
        expect(outs_after.ok, f"the owner's outputs after the hellos answered "
               f"{_describe(outs_after)} (the session changed hands?)")
        diff = _bitwise_differences(_bytes(outs_before.arrays), outs_after.arrays)
        expect(not diff, f"the outputs op answers differently after the hellos in {diff}")
        return ""

    def rule_o1(self) -> str:
        self.need(self.running, "initialize (N2)")
        minor = self.negotiated_minor()
        if minor < SESSION_MINOR:
            raise RuleSkippedError(f"hello negotiated protocol 1.{minor}: no session token")
        token = self.peer.session
        expect(isinstance(token, str) and len(token) >= 32,
               "the 1.3 configure (N1) answered no header.session of at least 32 characters")
        assert token is not None
        before = self.ping()
        outs = self.peer.call("outputs")
        expect(outs.ok, f"outputs with the token refused: {_describe(outs)}")
        wrong = token[:-1] + ("0" if token[-1] != "0" else "1")
        other = _Peer(self.endpoint, self.timeout, self.context)
        try:
            bad = self._tokenless_refusals(wrong, other)
            expect(not bad, "served without the session token: " + "; ".join(bad[:4]))
            # The token, not the connection, makes the owner (a master that reconnects).
            other.session = token
            for who, peer in (("a second peer holding the token", other),
                              ("the owner again", self.peer)):
                rep = peer.call("outputs")
                expect(rep.ok, f"outputs from {who} refused: {_describe(rep)}")
                diff = _bitwise_differences(_bytes(outs.arrays), rep.arrays)
                expect(not diff, f"outputs from {who} differ in {diff}")
        finally:
            other.close()
        after = self.ping()
        expect(after == before, f"the refused requests changed the server: ping answered "
               f"{before} before, {after} after")
        return f"{len(TOKEN_OPS)} ops refused without the token and with a wrong one"

    def _tokenless_refusals(self, wrong: str, other: _Peer) -> list[str]:
        """What rule O1 saw served that BUSY should have refused: each session op from the
        owner's connection without a token and with ``wrong``, then from ``other``
        without one. shutdown goes only once every other op was refused (a server that
        obeys it cannot be checked further)."""
        bad: list[str] = []
        for peer, session, what in ((self.peer, None, "without the token"),
                                    (self.peer, wrong, "with a wrong token"),
                                    (other, None, "from a second peer")):
            for op in TOKEN_OPS:
                if op == "shutdown" and bad:
                    continue
                args, arrays = self.valid_request(op)
                rep = peer.call(op, args, arrays, session=session)
                if _code(rep) != ErrorCode.BUSY:
                    bad.append(f"{op} {what} -> {_describe(rep)}")
        return bad

    def rule_t1(self) -> str:
        self.need(self.running and self.coupling is not None, "initialize (N2)")
        tol = 1e-9 * max(1.0, abs(self.t))  # PROTOCOL.md §5.4
        for t, what in ((self.t + self.H, "t + H (the next step's start)"),
                        (self.t - 10.0 * tol, "t - 1e-8 max(1, |t|)")):
            rep = self.peer.call("step", {**self.step_args(), "t": t}, self.inputs())
            self.expect_error(rep, ErrorCode.INVALID_ARGUMENT, f"a step at {what}")
            expect(_field(rep) in ("t", "args.t"),
                   f"a step at {what}: details.field is {_field(rep)!r}, not 't'")
            self.expect_time(f"a step at {what} was refused")
        off = 1e-3 * tol  # rounding: a master's t0 + n H against the accumulated time
        rep = self.peer.call("step", {**self.step_args(), "t": self.t + off}, self.inputs())
        expect(rep.ok, f"a step whose t is off by {off:.3g} s (rounding, within the tolerance) "
               f"refused: {_describe(rep)}")
        t_new = self.t + self.H
        got = rep.result.get("t")
        if not (isinstance(got, float)
                and math.isclose(got, t_new, rel_tol=1e-9, abs_tol=1e-12)):
            raise RuleFailedError(f"that step answered t = {got!r}, expected {t_new!r}")
        self.t = got
        self.step_index += 1
        return ""

    def _bad_step(
        self,
        mutate: Callable[[dict[str, np.ndarray]], None],
        code: ErrorCode,
        what: str,
        args: Mapping[str, Any] | None = None,
        fields: tuple[str, ...] = (),
    ) -> None:
        """A step with the inputs ``mutate`` spoils (and ``args`` over the valid ones) is
        refused with ``code`` (naming one of ``fields`` when given); the time is unchanged."""
        self.need(
            self.running and bool(self.coupling and self.coupling.inputs),
            "a running session with inputs",
        )
        inputs = self.inputs()
        mutate(inputs)
        rep = self.peer.call("step", {**self.step_args(), **(args or {})}, inputs)
        self.expect_error(rep, code, what)
        expect(not fields or _field(rep) in fields,
               f"{what}: details.field is {_field(rep)!r}, not {fields[0] if fields else ''!r}")
        self.expect_time(f"{what} was refused")

    def rule_a1(self) -> str:
        def nan(inputs: dict[str, np.ndarray]) -> None:
            name = next(iter(inputs))
            a = inputs[name].copy()
            a.flat[0] = np.nan
            inputs[name] = a

        self._bad_step(nan, ErrorCode.NON_FINITE, "a NaN input sample")
        return ""

    def rule_a2(self) -> str:
        def extra_point(inputs: dict[str, np.ndarray]) -> None:
            name = next(iter(inputs))
            a = inputs[name]
            inputs[name] = np.concatenate([a, a[:, :1]], axis=1)

        self._bad_step(extra_point, ErrorCode.BAD_SHAPE, "one coupling point too many")
        return ""

    def rule_a3(self) -> str:
        def single(inputs: dict[str, np.ndarray]) -> None:
            name = next(iter(inputs))
            inputs[name] = inputs[name].astype(np.float32)

        self._bad_step(single, ErrorCode.INVALID_ARGUMENT, "float32 input")
        return ""

    def rule_a4(self) -> str:
        def unchanged(inputs: dict[str, np.ndarray]) -> None:
            return None

        for H, code in ((0.0, ErrorCode.INVALID_ARGUMENT), (-self.H, ErrorCode.INVALID_ARGUMENT),
                        (math.inf, ErrorCode.NON_FINITE), (math.nan, ErrorCode.NON_FINITE)):
            self._bad_step(unchanged, code, f"a step with H = {H!r}", {"H": H}, ("H", "args.H"))
        return ""

    def rule_a5(self) -> str:
        cs = self.coupling
        self.need(self.running and bool(cs and cs.inputs), "a running session with inputs")
        configured = cs.inputs if cs is not None else ()
        other = next((v for v in VARIABLES if v not in configured), "kit_extra_input")

        def extra(inputs: dict[str, np.ndarray]) -> None:
            k = next(iter(inputs.values())).shape[0]
            per_point = VARIABLES[other].per_point if other in VARIABLES else ()
            inputs[other] = np.full((k, self.n_points, *per_point), 1e-6)

        def left_out(inputs: dict[str, np.ndarray]) -> None:
            del inputs[next(iter(inputs))]

        self._bad_step(extra, ErrorCode.INVALID_ARGUMENT, f"an array {other!r} beyond "
                       f"coupling.inputs {list(configured)}")
        self._bad_step(left_out, ErrorCode.INVALID_ARGUMENT,
                       f"a step without the configured input {configured[0]!r}")
        return f"extra array {other!r}"

    def rule_a6(self) -> str:
        order = self.undeclared_order()

        def reorder(inputs: dict[str, np.ndarray]) -> None:
            inputs.update(self.inputs(order))

        self._bad_step(reorder, ErrorCode.UNSUPPORTED, f"a step of input order {order}",
                       {"order": order})
        return f"order {order}"

    def _step(self) -> tuple[WireReply, list[Any]]:
        frames = self.peer.frames("step", self.step_args(), self.inputs())
        rid = msgpack.unpackb(frames[1])["id"]
        return self.peer.send_raw(frames, rid), frames

    def rule_n3(self) -> str:
        self.need(self.running, "initialize (N2)")
        rep, frames = self._step()
        expect(rep.ok, f"step refused: {_describe(rep)}")
        t_new = self.t + self.H
        t = rep.result.get("t")
        if not (isinstance(t, float) and math.isclose(t, t_new, rel_tol=1e-9, abs_tol=1e-12)):
            raise RuleFailedError(f"result.t = {t!r}, expected t + H = {t_new!r}")
        stats = rep.result.get("stats")
        if not isinstance(stats, dict):
            raise RuleFailedError("result.stats must be a map")
        for key, typ in (
            ("microsteps", int),
            ("iterations", int),
            ("wall_time", float),
            ("wall_start", float),
            ("wall_end", float),
        ):
            expect(
                isinstance(stats.get(key), typ) and not isinstance(stats.get(key), bool),
                f"stats.{key} must be {typ.__name__}, got {stats.get(key)!r}",
            )
        expect(stats["wall_start"] <= stats["wall_end"], "stats.wall_start > stats.wall_end")
        self.check_outputs(rep, "step")
        self.t = t
        self.step_index += 1
        self.last_step = (rep, frames)
        out = self.peer.call("outputs")
        expect(out.ok, f"outputs refused: {_describe(out)}")
        for name, a in rep.arrays.items():
            b = out.arrays.get(name)
            expect(
                b is not None and b.tobytes() == a.tobytes(),
                f"outputs.{name} differs from the step reply",
            )
        return f"t = {self.t:.6g} s"

    def rule_k2(self) -> str:
        self.need(self.running, "initialize (N2)")
        replies = {}
        for version in ((PROTOCOL_VERSION[0], 0), (PROTOCOL_VERSION[0], PACKED_MINOR)):
            frames = self.peer.frames("outputs", version=version)
            raw, rep = self.peer.exchange(frames, msgpack.unpackb(frames[1])["id"])
            expect(rep.ok, f"outputs with v = {list(version)} refused: {_describe(rep)}")
            replies[version[1]] = (msgpack.unpackb(raw[1]).get("packed", False), rep)
        packed_10, rep_10 = replies[0]
        expect(packed_10 is False, "the reply to a request with v = [1, 0] is packed: a 1.0 "
               "client cannot read it")
        if self.negotiated_minor() < PACKED_MINOR:
            return "server speaks 1.0: replies unpacked"
        packed_11, rep_11 = replies[PACKED_MINOR]
        expect(set(rep_11.arrays) == set(rep_10.arrays),
               f"a 1.1 request got arrays {sorted(rep_11.arrays)}, a 1.0 one "
               f"{sorted(rep_10.arrays)}")
        for name, a in rep_10.arrays.items():
            b = rep_11.arrays[name]
            expect(a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(),
                   f"{name} differs between the 1.0 and the 1.1 reply")
        return "1.1 reply packed" if packed_11 is True else "1.1 reply not packed (allowed)"

    def rule_i1(self) -> str:
        self.need(self.running and self.last_step is not None, "a step (N3)")
        # Step once more, then send that very request again (same id, same frames): the
        # reply cache must answer it without stepping a second time.
        rep, frames = self._step()
        expect(rep.ok, f"step refused: {_describe(rep)}")
        self.t = float(rep.result["t"])
        self.step_index += 1
        again = self.peer.send_raw(frames, msgpack.unpackb(frames[1])["id"])
        expect(again.ok, f"repeated id answered {_describe(again)} instead of the cached reply")
        expect(
            again.result == rep.result,
            "repeated id answered with a different result (the step ran again?)",
        )
        for name, a in rep.arrays.items():
            b = again.arrays.get(name)
            expect(
                b is not None and b.tobytes() == a.tobytes(),
                f"repeated id answered with different {name}",
            )
        t = self.ping().get("t")
        expect(
            isinstance(t, float) and math.isclose(t, self.t, rel_tol=1e-12),
            f"solver at t = {t!r} after a repeated id, expected {self.t!r} (stepped twice?)",
        )
        return ""

    def rule_i2(self) -> str:
        rep = self.peer.call("ping", rid=1)
        self.expect_error(rep, ErrorCode.STALE_ID, "ping with id 1 after later ids")
        return ""

    def rule_i3(self) -> str:
        self.need(self.running and self.last_step is not None, "a step (N3)")
        rep, frames = self._step()
        expect(rep.ok, f"step refused: {_describe(rep)}")
        self.t = float(rep.result["t"])
        self.step_index += 1
        crowd = []
        try:
            for _ in range(CROWD):
                crowd.append(_Peer(self.endpoint, self.timeout, self.context))
                expect(crowd[-1].call("ping").ok, "a ping from another peer was refused")
        finally:
            for peer in crowd:
                peer.close()
        stale = self.peer.call("ping", rid=1)
        self.expect_error(stale, ErrorCode.STALE_ID,
                          f"the owner's ping with id 1 after {CROWD} other peers pinged")
        again = self.peer.send_raw(frames, msgpack.unpackb(frames[1])["id"])
        expect(again.ok and again.result == rep.result,
               f"the owner's step sent again after {CROWD} other peers pinged answered "
               f"{_describe(again)}, not the cached reply (stepped again?)")
        t = self.ping().get("t")
        expect(isinstance(t, float) and math.isclose(t, self.t, rel_tol=1e-12),
               f"solver at t = {t!r}, expected {self.t!r} (the repeated step ran again)")
        return f"{CROWD} other peers"

    def rule_r1(self) -> str:
        self.need(self.running, "initialize (N2)")
        if not self.hello.get("capabilities", {}).get("rollback", False):
            rep = self.peer.call("save", {"tag": "kit"})
            self.expect_error(rep, ErrorCode.UNSUPPORTED, "save with rollback=False")
            raise RuleSkippedError("rollback=False (save correctly refused with UNSUPPORTED)")
        rep = self.peer.call("save", {"tag": "kit-a"})
        expect(rep.ok, f"save refused: {_describe(rep)}")
        expect(
            rep.result.get("tag") == "kit-a" and rep.result.get("t") == self.t,
            f"save result must be {{tag, t}} at t = {self.t}, got {rep.result}",
        )
        runs = self._step_and_restore("kit-a", 3, "after save")
        for k in (1, 2):
            diff = [n for n in runs[0] if runs[k].get(n) != runs[0][n]]
            expect(not diff, f"repeat {k} after restore differs bitwise in {diff}")
        # Saving the tag again, one step later, must capture the new state (a server may
        # reuse the replaced state's buffers, PROTOCOL.md 5.5, but not its contents).
        step, _ = self._step()
        expect(step.ok, f"step after the restores refused: {_describe(step)}")
        self.t = float(step.result["t"])
        self.step_index += 1
        rep = self.peer.call("save", {"tag": "kit-a"})
        expect(rep.ok and rep.result.get("t") == self.t,
               f"saving tag kit-a again at t = {self.t}: {_describe(rep)}")
        again = self._step_and_restore("kit-a", 2, "after saving the tag again")
        diff = [n for n in again[0] if again[1].get(n) != again[0][n]]
        expect(not diff, f"after saving the tag again, the repeat differs bitwise in {diff} "
               "(the second save kept the first one's state?)")
        rep = self.peer.call("restore", {"tag": "kit-never-saved"})
        self.expect_error(rep, ErrorCode.UNKNOWN_TAG, "restore of an unknown tag")
        self.restore_exact = True
        return ""

    def rule_x1(self) -> str:
        self.need(self.running, "initialize (N2)")
        minor = self.negotiated_minor()
        if minor < CHECKPOINT_MINOR:
            raise RuleSkippedError(f"hello negotiated protocol 1.{minor}: no export/import")
        caps = self.hello.get("capabilities") or {}
        if caps.get("checkpoint") is not True:
            bad = [f"{op} -> {_describe(rep)}" for op, rep in (
                ("export", self.peer.call("export", {"tag": "kit-x"})),
                ("import", self.peer.call("import", {"tag": "kit-x", "state": {}})))
                if _code(rep) != ErrorCode.UNSUPPORTED]
            expect(not bad, "checkpoint is not declared, but " + "; ".join(bad))
            return "checkpoint not declared: export and import refused with UNSUPPORTED"
        self.need(self.restore_exact, "exact rollback (R1)")
        rep = self.peer.call("export", {"tag": "kit-never-saved"})
        self.expect_error(rep, ErrorCode.UNKNOWN_TAG, "export of an unknown tag")
        state, arrays = self._exported(caps)
        t_a, index_a = self.t, self.step_index
        step, _ = self._step()
        expect(step.ok, f"step after the export refused: {_describe(step)}")
        reference = _bytes(step.arrays)
        self.t, self.step_index = float(step.result["t"]), self.step_index + 1
        self._set_up("RUNNING", "RUNNING")  # a new session: nothing of the old one is left
        self._foreign_states_refused(state, arrays, caps)
        rep = self.peer.call("import", {"tag": "kit-y", "state": state}, arrays)
        expect(rep.ok, f"import of the exported state refused: {_describe(rep)}")
        self.expect_time("import (it must not change the solver)")
        back = self.peer.call("restore", {"tag": "kit-y"})
        expect(back.ok and back.result.get("t") == t_a,
               f"restore of the imported state: {_describe(back)}, t = "
               f"{back.result.get('t')!r} (expected the exported state's {t_a!r})")
        self.t, self.step_index = t_a, index_a
        again, _ = self._step()
        expect(again.ok, f"step from the imported state refused: {_describe(again)}")
        self.t, self.step_index = float(again.result["t"]), self.step_index + 1
        diff = _bitwise_differences(reference, again.arrays)
        expect(not diff, f"the step from the imported state differs bitwise in {diff} from "
               "the same step in the exporting session (the state is incomplete, or the "
               "import was not used)")
        return f"{len(arrays)} array(s)"

    def _exported(self, caps: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Save and export ``kit-x`` now; the state's meta (its top-level keys checked)."""
        rep = self.peer.call("save", {"tag": "kit-x"})
        expect(rep.ok, f"save refused: {_describe(rep)}")
        rep = self.peer.call("export", {"tag": "kit-x"})
        expect(rep.ok, f"export refused: {_describe(rep)}")
        state = rep.result.get("state")
        expect(isinstance(state, dict), f"export result.state must be a map, got {state!r}")
        assert isinstance(state, dict)
        for key, typ in (("format", str), ("format_version", int), ("solver", str),
                         ("fingerprint", str), ("t", float)):
            expect(isinstance(state.get(key), typ) and not isinstance(state.get(key), bool),
                   f"export result.state.{key} must be a {typ.__name__}, "
                   f"got {state.get(key)!r}")
        expect(state["solver"] == caps.get("name"),
               f"state.solver {state['solver']!r} is not capabilities.name {caps.get('name')!r}")
        expect(state["t"] == self.t and rep.result.get("t") == self.t,
               f"export at t = {self.t!r} answered t = {rep.result.get('t')!r}, state.t = "
               f"{state['t']!r}")
        return state, {k: np.array(a) for k, a in rep.arrays.items()}

    def _foreign_states_refused(self, state: Mapping[str, Any],
                                arrays: Mapping[str, np.ndarray], caps: Mapping[str, Any]) -> None:
        """A state of another format, version, solver or configure, and one array short:
        INVALID_ARGUMENT, naming ``args.state.<key>`` for the first four; nothing changes."""
        for key, value in (("format", f"{state['format']}-other"),
                           ("format_version", state["format_version"] + 1000),
                           ("solver", f"{caps.get('name')}-other"),
                           ("fingerprint", "0" * 64)):
            rep = self.peer.call("import", {"tag": "kit-y", "state": {**state, key: value}},
                                 arrays)
            what = f"import of a state with another {key}"
            self.expect_error(rep, ErrorCode.INVALID_ARGUMENT, what)
            expect(_field(rep) == f"args.state.{key}",
                   f"{what}: details.field is {_field(rep)!r}, not 'args.state.{key}'")
        if arrays:
            short = dict(arrays)
            short.pop(sorted(short)[-1])
            rep = self.peer.call("import", {"tag": "kit-y", "state": state}, short)
            self.expect_error(rep, ErrorCode.INVALID_ARGUMENT, "import with an array left out")
        self.expect_time("the refused imports")
        rep = self.peer.call("restore", {"tag": "kit-y"})
        self.expect_error(rep, ErrorCode.UNKNOWN_TAG, "restore of a tag only refused imports "
                          "named")

    def rule_q3(self) -> str:
        self.need(self.running and self.configure_reply is not None, "a running session (N2)")
        self.need_validate()
        configured = self.configure_reply
        assert configured is not None
        if self.validate_reply is not None:
            diff = _answer_differences(self.validate_reply, configured)
            expect(not diff, "validate (Q1) and the configure that followed answered "
                   "differently: " + "; ".join(diff))
        before = self.ping()
        reference = self._reference_step()
        outs_before = self.peer.call("outputs")
        expect(outs_before.ok, f"outputs refused: {_describe(outs_before)}")
        other = _Peer(self.endpoint, self.timeout, self.context)
        try:
            for who, peer in (("a second peer", other), ("the owner", self.peer)):
                rep = self.validate(self.model or {}, peer)
                expect(_code(rep) != ErrorCode.BUSY,
                       f"validate from {who} answered BUSY while a session is owned")
                self.check_validate_result(rep, f"validate from {who}")
                diff = _answer_differences(rep, configured)
                expect(not diff, f"validate from {who} and configure answered differently: "
                       + "; ".join(diff))
        finally:
            other.close()
        after = self.ping()
        expect(after == before, f"validate changed the session: ping answered {before} before, "
               f"{after} after")
        outs_after = self.peer.call("outputs")
        expect(outs_after.ok, f"outputs after validate refused: {_describe(outs_after)}")
        diff = _bitwise_differences(_bytes(outs_before.arrays), outs_after.arrays)
        expect(not diff, f"the outputs op answers differently after validate in {diff}")
        step, _ = self._step()
        expect(step.ok, f"the owner's step after validate refused: {_describe(step)}")
        self.t = float(step.result["t"])  # the session moved on, whatever the verdict
        self.step_index += 1
        if reference is not None:
            diff = _bitwise_differences(reference, step.arrays)
            expect(not diff, f"the step after validate differs bitwise in {diff} from the same "
                   "step before it (validate changed the solver's state)")
        return "" if reference is not None else "state and outputs compared (no exact rollback)"

    def _reference_step(self) -> dict[str, bytes] | None:
        """With exact rollback (R1 passed): the next step's outputs, the state then put back,
        so that the same step after a validate can be compared bit for bit; else None."""
        if not self.restore_exact:
            return None
        rep = self.peer.call("save", {"tag": "kit-q3"})
        expect(rep.ok, f"save refused: {_describe(rep)}")
        step, _ = self._step()
        expect(step.ok, f"step refused: {_describe(step)}")
        back = self.peer.call("restore", {"tag": "kit-q3"})
        expect(back.ok and back.result.get("t") == self.t, f"restore: {_describe(back)}")
        return _bytes(step.arrays)

    def _step_and_restore(self, tag: str, times: int, when: str) -> list[dict[str, bytes]]:
        """Step and restore ``tag`` ``times`` times; the output bytes of each step."""
        runs = []
        for k in range(times):
            step, _ = self._step()
            expect(step.ok, f"step {k} {when} refused: {_describe(step)}")
            runs.append({n: a.tobytes() for n, a in step.arrays.items()})
            back = self.peer.call("restore", {"tag": tag})
            expect(back.ok, f"restore refused: {_describe(back)}")
            expect(
                back.result.get("t") == self.t,
                f"restore put the solver at t = {back.result.get('t')!r}, not {self.t!r}",
            )
        return runs

    def rule_p1(self) -> str:
        # A master may send a request before the previous reply is in (the railcosim
        # master sends restore and the next step together while iterating): the server
        # must handle them one at a time, in arrival order, each answered once.
        self.need(self.running, "initialize (N2)")
        batch = [
            self.peer.frames("step", self.step_args(), self.inputs()),
            self.peer.frames("outputs"),
            self.peer.frames("ping"),
        ]
        ids = [msgpack.unpackb(f[1])["id"] for f in batch]
        for f in batch:
            self.peer.sock.send_multipart(list(f))
        got = [self.peer.receive_next() for _ in batch]
        order = [r.id for r in got]
        expect(order == ids, f"replies came as ids {order}, sent {ids}")
        step, out, ping = got
        for what, r in (("step", step), ("outputs", out), ("ping", ping)):
            expect(r.ok, f"pipelined {what} answered {_describe(r)}")
        t_new = self.t + self.H
        for what, t in (("step", step.result.get("t")), ("ping", ping.result.get("t"))):
            expect(
                isinstance(t, float) and math.isclose(t, t_new, rel_tol=1e-9, abs_tol=1e-12),
                f"pipelined {what} answered t = {t!r}, expected {t_new!r}",
            )
        for name, a in step.arrays.items():
            b = out.arrays.get(name)
            expect(b is not None and b.tobytes() == a.tobytes(),
                   f"outputs after the pipelined step differ in {name}")
        self.t = float(step.result["t"])
        self.step_index += 1
        return ""

    def rule_b1(self) -> str:
        self.need(self.configured, "a configured session (N1)")
        other = _Peer(self.endpoint, self.timeout, self.context)
        try:
            self.ping(other)  # read-only ops are allowed to anyone
            args, _ = self.valid_request("configure")
            rep = other.call("configure", args)
            self.expect_error(rep, ErrorCode.BUSY, "configure from a second peer")
        finally:
            other.close()
        return ""

    def rule_f1(self) -> str:
        self.need(self.configured, "a configured session (N1)")
        rep = self.peer.call("finalize")
        expect(rep.ok, f"finalize refused: {_describe(rep)}")
        expect(isinstance(rep.result.get("summary"), dict), "result.summary must be a map")
        state = self.ping().get("state")
        expect(state == "FINALIZED", f"state after finalize is {state!r}")
        self.finalized = True
        return ""

    def rule_s5(self) -> str:
        self.need(self.finalized, "finalize (F1)")
        self.wrong_state_ops(
            ["initialize", "step", "save", "restore", "outputs", "finalize"], "FINALIZED"
        )
        return ""

    def rule_n4(self) -> str:
        self.need(self.finalized, "finalize (F1)")
        args, _ = self.valid_request("configure")
        previous = self.peer.session
        rep = self.peer.call("configure", args)
        expect(rep.ok, f"configure from FINALIZED refused: {_describe(rep)}")
        expect(previous is None or rep.session != previous,
               "the new session has the token of the previous one")
        rep = self.peer.call("finalize")
        expect(rep.ok, f"finalize of the new session refused: {_describe(rep)}")
        return ""

    def run(self) -> Iterator[RuleResult]:
        for rule_id, title in RULES.items():
            if self.gone:
                yield RuleResult(rule_id, title, False, f"not run: {self.gone}")
                continue
            method: Callable[[], str] = getattr(self, f"rule_{rule_id.lower()}")
            try:
                reason = method()
                yield RuleResult(rule_id, title, True, reason)
                continue
            except RuleSkippedError as exc:
                yield RuleResult(rule_id, title, True, str(exc), skipped=True)
                continue
            except NoReplyError as exc:
                if rule_id == "C1":
                    raise ServerUnreachable(
                        f"no reply within {self.timeout:g} s: the server is down, the "
                        "address is wrong, or CURVE authentication failed; no rule was checked",
                        endpoint=self.endpoint, op="ping",
                    ) from None
                reason = str(exc)
            except RuleFailedError as exc:
                reason = str(exc)
            except Exception as exc:  # a broken server may send anything; report, go on
                reason = f"{type(exc).__name__}: {exc}"
            if rule_id == "C1":  # without a working ping nothing else can be judged
                self.gone = "the server does not answer ping as PROTOCOL.md §5.8 says (C1)"
            else:
                self.resync(rule_id)
            yield RuleResult(rule_id, title, False, reason)


def run_checks(
    endpoint_address: str,
    *,
    model: Mapping[str, Any] | None = None,
    coupling: CouplingSpec | Mapping[str, Any] | None = None,
    inputs_factory: InputsFactory | None = None,
    timeout: float = 10.0,
    context: zmq.Context | None = None,
    payload: Mapping[str, Any] | None = None,
) -> list[RuleResult]:
    """Run every rule of :data:`RULES` against the server at ``endpoint_address``.

    ``inputs_factory(coupling, n_points, step_index)`` returns the step
    inputs, arrays of shape ``(order + 1, *variable_shape)``; the default is
    a small deterministic pattern scaled by ``input_scale`` (default 1e-6).
    ``timeout`` bounds each reply. ``payload`` replaces the server's advertised
    ``capabilities.extra.conformance`` (same keys); ``model``/``coupling``
    override both. Raises :class:`~railcosim.protocol.errors.ServerUnreachable` when the
    server does not answer the first ping: nothing can be checked then.
    """
    kit = _Kit(
        endpoint_address,
        model,
        coupling,
        inputs_factory,
        timeout,
        context or zmq.Context.instance(),
        payload,
    )
    try:
        return list(kit.run())
    finally:
        kit.peer.close()


def report(results: Sequence[RuleResult], echo: Callable[[str], Any] = click.echo) -> int:
    """Print one line per rule and a summary; return the exit code (1 if any rule failed)."""
    for r in results:
        echo(r.line())
    failed = sum(not r.passed for r in results)
    skipped = sum(r.skipped for r in results)
    echo(f"{len(results) - failed - skipped} passed, {failed} failed, {skipped} skipped")
    return 1 if failed else 0


def model_schema(
    endpoint_address: str, *, timeout: float = 10.0, context: zmq.Context | None = None
) -> dict[str, Any] | None:
    """The ``capabilities.model_schema`` the server at ``endpoint_address`` publishes in
    hello (PROTOCOL.md §5.1): every model parameter, its type, unit, range and default.
    None when it publishes none; :class:`~railcosim.protocol.errors.ServerUnreachable`
    when it does not answer."""
    peer = _Peer(endpoint_address, timeout, context or zmq.Context.instance())
    try:
        rep = peer.call("hello", {"protocol": list(PROTOCOL_VERSION),
                                  "client": "railcosim-check"})
    except NoReplyError:
        raise ServerUnreachable(
            f"no reply within {timeout:g} s: the server is down, the address is "
            "wrong, or CURVE authentication failed", endpoint=endpoint_address, op="hello",
        ) from None
    finally:
        peer.close()
    caps = rep.result.get("capabilities") if rep.ok else None
    found = caps.get("model_schema") if isinstance(caps, dict) else None
    return found if isinstance(found, dict) else None


@click.command("check")
@click.argument("endpoint")
@click.option(
    "--timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="Seconds to wait for each reply.",
)
@click.option(
    "--payload",
    type=click.File("r"),
    default=None,
    help="JSON file {model, coupling[, H, t0, input_scale]} for the configure "
    "rules (default: the server's capabilities.extra.conformance).",
)
@click.option(
    "--schema",
    "print_schema",
    is_flag=True,
    help="Print the server's model parameters (capabilities.model_schema, JSON Schema: "
    "type, unit, range and default of each) instead of checking it.",
)
def check_command(endpoint: str, timeout: float, payload: Any, print_schema: bool) -> None:
    """Check the solver server at ENDPOINT against PROTOCOL.md, one line per rule.

    Exit status: 0 all rules passed, 1 a rule failed, 2 the server did not answer.
    """
    import json

    ctx = click.get_current_context()
    data = json.load(payload) if payload is not None else None
    if data is not None and not isinstance(data, dict):
        raise click.BadParameter("must hold a JSON object", param_hint="--payload")
    try:
        if print_schema:
            found = model_schema(endpoint, timeout=timeout)
            if found is None:
                click.echo(f"railcosim check: {endpoint} publishes no "
                           "capabilities.model_schema", err=True)
                ctx.exit(1)
            click.echo(json.dumps(found, indent=2))
            return
        results = run_checks(endpoint, timeout=timeout, payload=data)
    except ServerUnreachable as exc:
        click.echo(f"railcosim check: {exc}", err=True)
        ctx.exit(2)
    ctx.exit(report(results))
