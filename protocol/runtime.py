"""The solver runtime: state machine, session, reply cache and op dispatch.

:class:`SolverRuntime` turns the frames of one request into the frames of its
reply, around a :class:`~railcosim.protocol.solver.Solver`. It owns everything the
protocol promises independently of the transport (PROTOCOL.md §7-10):

* decoding and validation through :mod:`railcosim.protocol.codec` (typed 1xx errors);
* version check (200), unknown op (104: also an op newer than the request's
  minor version, :data:`OP_MINOR`), non-finite input arrays (402);
* session ownership: a configure starts a session; one of protocol 1.3 gets
  a token (``secrets.token_hex(16)``, in the configure reply's header) that
  every later session op must carry, from whatever connection; a session of
  an older client belongs to the routing id that configured. Anyone else gets
  BUSY (302) unless the owner has sent no session op for ``idle_timeout``, in
  which case the session is logged, finalized and dropped; hello, ping and
  validate are answered to anyone and change nothing (the owner's idle clock
  included: a peer that only pings holds no server);
* request ids: a repeated id gets the cached reply (the solver is not called
  again), an older id gets STALE_ID (105); the owner's record is kept for as
  long as its session lasts, however many other peers send (they cannot push
  it out of the table to replay or re-run the owner's requests);
* shutdown: from the session's owner, or from anyone while no session is
  owned when the server allows it (``allow_remote_shutdown``), else
  UNSUPPORTED naming ``shutdown``;
* ``export`` / ``import`` (1.4): a saved state out as meta + arrays, and back in under a
  tag, for a solver that declares ``checkpoint``;
* the state machine (:data:`ALLOWED`), enforced here and not by each solver,
  with WRONG_STATE (300) naming the state and the allowed ones;
* every :class:`~railcosim.protocol.errors.SolverError` becomes an error reply with its
  code, message and details; any other exception becomes INTERNAL (900) with
  the traceback in details. :meth:`SolverRuntime.handle` never raises.

The ZeroMQ server (:mod:`railcosim.protocol.server`) and the in-process
:class:`~railcosim.protocol.local.LocalEndpoint` both call :meth:`SolverRuntime.handle`,
so both paths behave identically.

Nothing a peer chose is logged as it came (:mod:`railcosim.protocol.logsafe`): op
names, client strings and error messages are escaped and truncated, peers are
named by a label and never by routing id, and the session token is not logged.
"""

from __future__ import annotations

import hmac
import logging
import math
import secrets
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from .codec import (
    CHECKPOINT_MINOR,
    PACKED_MINOR,
    PROTOCOL_VERSION,
    SESSION_MINOR,
    VALIDATE_MINOR,
    DecodeError,
    Frame,
    Limits,
    Request,
    StaleIdError,
    UnknownOpError,
    check_finite,
    decode_request,
    encode_error,
    encode_reply,
)
from .errors import (
    BadShape,
    ErrorCode,
    InvalidArgument,
    NonFinite,
    SolverError,
    StateError,
    UnknownTag,
    Unsupported,
)
from .logsafe import peer_label, printable
from .signals import MAX_ORDER, InputSignal
from .solver import ConfigureResult, CouplingSpec, Solver

__all__ = [
    "ALLOWED",
    "OPS",
    "OP_MINOR",
    "BusyError",
    "InternalError",
    "Outcome",
    "SolverRuntime",
    "State",
    "VersionError",
]

log = logging.getLogger(__name__)


class State(StrEnum):
    """Server states (PROTOCOL.md §8)."""

    NEW = "NEW"
    GREETED = "GREETED"
    CONFIGURED = "CONFIGURED"
    RUNNING = "RUNNING"
    FINALIZED = "FINALIZED"


_ANY = frozenset(State)
_AFTER_HELLO = _ANY - {State.NEW}

#: op -> states in which it is allowed; anything else is WRONG_STATE (300).
ALLOWED: dict[str, frozenset[State]] = {
    "hello": _ANY,
    "ping": _ANY,
    "shutdown": _ANY,
    "validate": _AFTER_HELLO,
    "configure": frozenset({State.GREETED, State.CONFIGURED, State.FINALIZED}),
    "initialize": frozenset({State.CONFIGURED}),
    "step": frozenset({State.RUNNING}),
    "save": frozenset({State.RUNNING}),
    "restore": frozenset({State.RUNNING}),
    "export": frozenset({State.RUNNING}),
    "import": frozenset({State.RUNNING}),
    "outputs": frozenset({State.RUNNING}),
    "finalize": frozenset({State.CONFIGURED, State.RUNNING}),
}

OPS: tuple[str, ...] = tuple(ALLOWED)

#: Ops a peer that does not own the session may still send (they change nothing).
_READ_ONLY_OPS = frozenset({"hello", "ping", "validate"})

#: Ops a later minor version added -> that minor: a request whose ``v`` is older gets
#: UNKNOWN_OP, as from a server of its own version (PROTOCOL.md §12).
OP_MINOR: dict[str, int] = {"validate": VALIDATE_MINOR, "export": CHECKPOINT_MINOR,
                            "import": CHECKPOINT_MINOR}


class VersionError(SolverError):
    code = ErrorCode.VERSION


class BusyError(StateError):
    code = ErrorCode.BUSY


class InternalError(SolverError):
    """Any exception that is not a SolverError: a bug in the solver or the runtime."""

    code = ErrorCode.INTERNAL


@dataclass
class Outcome:
    """Reply frames for one request, and what the transport must do next."""

    frames: list[Frame]
    op: str = ""
    request_id: int = 0
    ok: bool = True
    replayed: bool = False  # the cached reply to a repeated id
    shutdown: bool = False  # the server must exit after sending
    session_ended: bool = False  # a finalize succeeded


@dataclass
class _PeerRecord:
    last_id: int
    frames: list[Frame]


@dataclass
class _Session:
    owner: bytes | None = None  # the routing id the owner's requests come from
    last_seen: float = 0.0  # clock time of the owner's last session op
    saved: dict[str, Any] = field(default_factory=dict)
    #: 1.3: what every session op must carry; None for a session of an older client, which
    #: belongs to its routing id.
    token: str | None = None

    def owned_by(self, req: Request, peer: bytes) -> bool:
        if self.token is None:
            return self.owner == peer
        # Constant time: how much of a guess matched must not show in the reply's latency.
        return req.session is not None and hmac.compare_digest(
            req.session.encode(), self.token.encode())


def new_token() -> str:
    """A session token: 128 bits from the OS's CSPRNG, as 32 hex digits (PROTOCOL.md §9)."""
    return secrets.token_hex(16)


def _float_arg(args: Mapping[str, Any], name: str) -> float:
    v = args.get(name)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InvalidArgument(f"args.{name}", f"must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise NonFinite(f"args.{name}", f"must be finite, got {v!r}")
    return f


def _int_arg(args: Mapping[str, Any], name: str) -> int:
    v = args.get(name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise InvalidArgument(f"args.{name}", f"must be an integer, got {v!r}")
    return v


def _str_arg(args: Mapping[str, Any], name: str, max_len: int = 256) -> str:
    v = args.get(name)
    if not (isinstance(v, str) and 1 <= len(v) <= max_len):
        raise InvalidArgument(f"args.{name}", f"must be a string of 1..{max_len} chars, got {v!r}")
    return v


def _map_arg(args: Mapping[str, Any], name: str) -> dict[str, Any]:
    v = args.get(name)
    if not isinstance(v, dict):
        raise InvalidArgument(f"args.{name}", f"must be a map, got {type(v).__name__}")
    return v


def _configure_reply(res: ConfigureResult) -> tuple[dict[str, Any], dict[str, Any]]:
    """Result and arrays of a configure (or validate) reply (PROTOCOL.md §5.2)."""
    arrays = {}
    if res.point_positions is not None:
        arrays["point_positions"] = np.asarray(res.point_positions, dtype=np.float64)
    result: dict[str, Any] = {
        "n_points": int(res.n_points),
        "outputs": {k: v.to_wire() for k, v in res.outputs.items()},
        "info": dict(res.info),
    }
    if res.interface is not None:
        result["interface"] = res.interface.to_wire()
    return result, arrays


class SolverRuntime:
    """Dispatch of requests to one :class:`Solver`, with the protocol's rules.

    ``clock`` (monotonic seconds) is injectable so the idle timeout can be
    tested without sleeping. ``advertised`` is merged into hello's
    ``limits`` (the server adds its heartbeat settings).
    ``allow_remote_shutdown``: a peer may stop the server with ``shutdown``
    while no session is owned (the owner of a session always may); without it
    only a signal stops an idle server.
    """

    max_saved_states = 64
    max_peers = 16

    def __init__(
        self,
        solver: Solver,
        *,
        limits: Limits | None = None,
        idle_timeout: float = 300.0,
        clock: Callable[[], float] = time.monotonic,
        advertised: Mapping[str, Any] | None = None,
        allow_remote_shutdown: bool = False,
    ):
        if not idle_timeout > 0:
            raise ValueError(f"idle_timeout must be > 0, got {idle_timeout!r}")
        self.solver = solver
        self.limits = limits or Limits()
        self.idle_timeout = float(idle_timeout)
        self.allow_remote_shutdown = bool(allow_remote_shutdown)
        self.state = State.NEW
        self._clock = clock
        self._advertised = dict(advertised or {})
        self._session = _Session()
        self._peers: OrderedDict[bytes, _PeerRecord] = OrderedDict()
        # The dispatch table: op -> handler(request, peer) -> (result, arrays).
        self._handlers: dict[
            str, Callable[[Request, bytes], tuple[dict[str, Any], Mapping[str, np.ndarray]]]
        ] = {
            "hello": self._op_hello,
            "validate": self._op_validate,
            "configure": self._op_configure,
            "initialize": self._op_initialize,
            "step": self._op_step,
            "save": self._op_save,
            "restore": self._op_restore,
            "export": self._op_export,
            "import": self._op_import,
            "outputs": self._op_outputs,
            "finalize": self._op_finalize,
            "ping": self._op_ping,
            "shutdown": self._op_shutdown,
        }

    @property
    def owner(self) -> bytes | None:
        """Identity of the peer holding the session (None when free)."""
        return self._session.owner

    def interrupt(self) -> None:
        """The process must stop: the solver's next check raises (Solver rule 11)."""
        self.solver.interrupt()

    # ---- the one entry point -------------------------------------------------

    def handle(self, frames: Sequence[Any], peer: bytes) -> Outcome:
        """The reply to one request from ``peer``. Never raises."""
        try:
            return self._handle(frames, peer)
        except Exception as exc:  # a bug here must not take the server down
            log.exception("internal error while handling a request")
            return self._error(0, "", self._internal(exc))

    def _handle(self, frames: Sequence[Any], peer: bytes) -> Outcome:
        try:
            req = decode_request(frames, self.limits)
        except DecodeError as exc:
            log.info("rejected request from peer %s: %s", peer_label(peer),
                     printable(exc.message))
            return self._error(exc.request_id, exc.op, exc)
        try:
            self._admit(req, peer)
        except SolverError as exc:
            log.info("rejected %s #%d from peer %s: %s", printable(req.op), req.id,
                     peer_label(peer), printable(exc.message))
            return self._error(req.id, req.op, exc)
        cached = self._cached(req, peer)
        if cached is not None:
            return cached
        outcome = self._dispatch(req, peer)
        self._remember(peer, req.id, outcome.frames)
        if self._session.owner == peer and req.op not in _READ_ONLY_OPS:
            # Idle means "no session op served since": a step of ten minutes is activity.
            self._session.last_seen = self._clock()
        return outcome

    def _cached(self, req: Request, peer: bytes) -> Outcome | None:
        """The cached reply to a repeated id, STALE_ID for an older one, None for a new one."""
        record = self._peers.get(peer)
        if record is None or req.id > record.last_id:
            return None
        if req.id == record.last_id:
            log.info("repeated request id %d (%s): replaying cached reply", req.id,
                     printable(req.op))
            return Outcome(list(record.frames), req.op, req.id, replayed=True)
        stale = StaleIdError(
            f"request id {req.id} is older than the last answered id {record.last_id}",
            last_id=record.last_id,
        )
        return self._error(req.id, req.op, stale)

    # ---- admission: version, op, finiteness, ownership ------------------------

    def _admit(self, req: Request, peer: bytes) -> None:
        if req.version[0] != PROTOCOL_VERSION[0]:
            raise VersionError(
                f"protocol major version {req.version[0]} not supported; server speaks "
                f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}",
                server=list(PROTOCOL_VERSION),
                client=list(req.version),
            )
        if req.op not in self._handlers:
            raise UnknownOpError(
                f"unknown op {printable(req.op)!r}; known: {sorted(self._handlers)}")
        if req.version[1] < OP_MINOR.get(req.op, 0):
            raise UnknownOpError(
                f"op {req.op!r} is protocol {PROTOCOL_VERSION[0]}.{OP_MINOR[req.op]}; the "
                f"request speaks {req.version[0]}.{req.version[1]}"
            )
        check_finite(req.arrays)
        self._check_owner(req, peer)

    def _check_owner(self, req: Request, peer: bytes) -> None:
        """Session ops of an owned session from its owner only (PROTOCOL.md §9): the holder
        of its token (1.3), on whatever connection, or the routing id that configured it
        (older clients). Looking (hello, ping, validate) is anyone's and changes nothing,
        not even the owner's idle clock."""
        s = self._session
        if s.owner is None or req.op in _READ_ONLY_OPS:
            return
        if s.owned_by(req, peer):
            if s.owner != peer:
                log.info("session of peer %s resumed by peer %s (it holds the token)",
                         peer_label(s.owner), peer_label(peer))
                s.owner = peer
            s.last_seen = self._clock()
            return
        idle = self._clock() - s.last_seen
        if idle > self.idle_timeout:
            log.warning(
                "session of peer %s idle for %.1f s (> idle_timeout %.1f s) in state %s: "
                "dropped so that peer %s can connect",
                peer_label(s.owner),
                idle,
                self.idle_timeout,
                self.state.value,
                peer_label(peer),
            )
            self._drop_session()
            return
        raise self._busy(req, peer, idle)

    def _busy(self, req: Request, peer: bytes, idle: float) -> BusyError:
        s = self._session
        details: dict[str, Any] = {
            "state": self.state.value, "idle": idle, "idle_timeout": self.idle_timeout}
        if s.token is not None:
            details["token"] = "missing" if req.session is None else "wrong"
        if s.token is not None and req.session is not None:
            who = "the request's session token is not that of the session"
        elif s.token is not None and peer == s.owner:
            who = "the request carries no session token, and this session requires one"
        else:
            who = "another master holds the session"
        return BusyError(
            f"{who} (state {self.state.value}, idle {idle:.1f} s; it is dropped after "
            f"idle_timeout = {self.idle_timeout:.1f} s without a session op)",
            **details,
        )

    def idle_time(self) -> float | None:
        """Seconds since the session owner's last session op; None when no session is owned."""
        if self._session.owner is None:
            return None
        return self._clock() - self._session.last_seen

    def abandon_session(self, why: str) -> None:
        """Finalize and drop the owned session (its master is gone), logged; state GREETED."""
        s = self._session
        if s.owner is None:
            return
        log.warning(
            "session of peer %s abandoned (%s) after %.1f s without a request in state %s: "
            "finalized; ready for a new master",
            peer_label(s.owner),
            why,
            self._clock() - s.last_seen,
            self.state.value,
        )
        self._drop_session()

    def _drop_session(self) -> None:
        try:
            self.solver.finalize()
        except Exception:
            log.exception("finalize of a dropped session failed (ignored)")
        self._session = _Session()
        # The newcomer has typically sent hello already (it saw the old state there).
        self.state = State.GREETED

    def _remember(self, peer: bytes, request_id: int, frames: list[Frame]) -> None:
        """Record ``peer``'s last id and reply; the table holds ``max_peers`` records, the
        least recent going first, but never the session owner's: any number of other peers
        must not make a retried step run twice or a stale id run at all."""
        peers = self._peers
        peers[peer] = _PeerRecord(request_id, frames)
        peers.move_to_end(peer)
        owner = self._session.owner
        while len(peers) > self.max_peers:  # len >= 2 here: one record besides the owner's
            oldest = next(iter(peers))
            if oldest == owner:
                peers.move_to_end(oldest)
            else:
                del peers[oldest]

    # ---- dispatch -------------------------------------------------------------

    def _check_state(self, op: str) -> None:
        allowed = ALLOWED[op]
        if self.state not in allowed:
            raise StateError(
                f"{op} not allowed in state {self.state.value}; allowed in "
                f"{sorted(s.value for s in allowed)}",
                state=self.state.value,
                allowed=sorted(s.value for s in allowed),
            )

    def _dispatch(self, req: Request, peer: bytes) -> Outcome:
        try:
            self._check_state(req.op)
        except StateError as exc:
            return self._error(req.id, req.op, exc)
        try:
            result, arrays = self._handlers[req.op](req, peer)
            # The token travels in the configure reply's header, never in its result: a
            # master keeps results (in its results file), and a token must not outlive its use.
            session = self._session.token if req.op == "configure" else None
            frames = encode_reply(req.id, req.op, result, arrays, pack=self._may_pack(req),
                                  session=session)
        except SolverError as exc:
            log.info("%s #%d failed: [%s] %s", req.op, req.id, exc.code.name,
                     printable(exc.message))
            self._after_failure(req.op)
            return self._error(req.id, req.op, exc)
        except Exception as exc:
            log.exception("%s #%d: internal error", req.op, req.id)
            self._after_failure(req.op)
            return self._error(req.id, req.op, self._internal(exc))
        out = Outcome(frames, req.op, req.id)
        out.shutdown = req.op == "shutdown"
        out.session_ended = req.op == "finalize"
        return out

    @staticmethod
    def _may_pack(req: Request) -> bool:
        """Packed reply arrays only for a client that speaks 1.1 (its request's v says so)."""
        return req.version[1] >= PACKED_MINOR

    def _after_failure(self, op: str) -> None:
        # A failed configure may have half-overwritten the solver's model: configure again.
        if op == "configure" and self.state in (State.CONFIGURED, State.FINALIZED):
            self.state = State.GREETED
            self._session = _Session()

    def _error(self, request_id: int, op: str, exc: SolverError) -> Outcome:
        return Outcome(encode_error(request_id, op, exc.to_wire()), op, request_id, ok=False)

    @staticmethod
    def _internal(exc: BaseException) -> SolverError:
        return InternalError(
            f"internal error: {type(exc).__name__}: {exc}",
            exception=type(exc).__name__,
            traceback="".join(traceback.format_exception(exc)),
        )

    # ---- handlers ---------------------------------------------------------------

    def _op_hello(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        theirs = req.args.get("protocol", list(req.version))
        if not (
            isinstance(theirs, list)
            and len(theirs) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) for x in theirs)
        ):
            raise InvalidArgument("args.protocol", f"must be [major, minor], got {theirs!r}")
        if theirs[0] != PROTOCOL_VERSION[0]:
            raise VersionError(
                f"client speaks protocol {theirs[0]}.{theirs[1]}, server "
                f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}: major versions must match",
                server=list(PROTOCOL_VERSION),
                client=theirs,
            )
        if self.state is State.NEW:
            self.state = State.GREETED
        log.info("hello from peer %s (%s)", peer_label(peer),
                 printable(req.args.get("client", "?")))
        limits = {
            **self.limits.to_wire(),
            "max_saved_states": self.max_saved_states,
            "idle_timeout": self.idle_timeout,
            **self._advertised,
        }
        return {
            "protocol": [PROTOCOL_VERSION[0], min(PROTOCOL_VERSION[1], theirs[1])],
            "capabilities": self.solver.capabilities.to_wire(),
            "limits": limits,
            "state": self.state.value,
        }, {}

    def _op_configure(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        model = _map_arg(req.args, "model")
        coupling = CouplingSpec.from_wire(_map_arg(req.args, "coupling"))
        res = self.solver.configure(model, coupling)
        self.state = State.CONFIGURED
        # A 1.3 client gets a token; an older one, which would not send it back, a session
        # of its routing id (PROTOCOL.md §12). Decided by this request's v, once: later
        # requests cannot shed the token by claiming an older version.
        token = new_token() if req.version[1] >= SESSION_MINOR else None
        self._session = _Session(owner=peer, last_seen=self._clock(), token=token)
        log.info("session started by peer %s (%s)", peer_label(peer),
                 "token issued" if token else "no token: the client speaks "
                 f"{req.version[0]}.{req.version[1]}")
        return _configure_reply(res)

    def _op_validate(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        # Neither the state, nor the session, nor its saved states are touched: any peer
        # may check a model at any time after hello, also while another peer's session runs.
        model = _map_arg(req.args, "model")
        coupling = None
        if req.args.get("coupling") is not None:
            coupling = CouplingSpec.from_wire(_map_arg(req.args, "coupling"))
        return _configure_reply(self.solver.validate(model, coupling))

    def _op_initialize(self, req: Request, peer: bytes) -> tuple[dict[str, Any], Any]:
        t0 = _float_arg(req.args, "t0")
        outputs = self.solver.initialize(t0)
        self.state = State.RUNNING
        return {"t": t0}, outputs

    def _step_inputs(self, req: Request, t: float, H: float, order: int) -> dict[str, InputSignal]:
        # H > 0 and t against the solver's time: Solver.step checks them, before any
        # signal is evaluated.
        inputs = {}
        for name, a in req.arrays.items():
            if a.dtype != np.float64:
                raise InvalidArgument(f"inputs.{name}", f"dtype must be float64, got {a.dtype}")
            if a.ndim < 1 or a.shape[0] != order + 1:
                raise BadShape(
                    f"inputs.{name}",
                    f"order {order} needs {order + 1} samples on axis 0, got shape {a.shape}",
                )
            inputs[name] = InputSignal._from_admitted(t, H, a)  # finite: checked in _admit
        return inputs

    def _op_step(self, req: Request, peer: bytes) -> tuple[dict[str, Any], Any]:
        args = req.args
        t, H, order = args.get("t"), args.get("H"), args.get("order")
        # Every well-formed step passes this one test; anything else gets the checks
        # that name the offending field.
        if not (
            type(t) is float and type(H) is float and type(order) is int
            and math.isfinite(t) and math.isfinite(H)
        ):
            t = _float_arg(args, "t")
            H = _float_arg(args, "H")
            order = _int_arg(args, "order")
        if not 0 <= order <= MAX_ORDER:
            raise Unsupported("args.order", f"input order must be 0..{MAX_ORDER}, got {order}")
        inputs = self._step_inputs(req, t, H, order)
        wall_start = time.time()
        res = self.solver.step(t, H, inputs)
        wall_end = time.time()
        stats = {
            "microsteps": int(res.microsteps),
            "iterations": int(res.iterations),
            **res.stats,
            "wall_start": wall_start,
            "wall_end": wall_end,
        }
        return {"t": self.solver.time, "stats": stats}, res.outputs

    def _op_save(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        tag = _str_arg(req.args, "tag")
        saved = self._session.saved
        if tag not in saved and len(saved) >= self.max_saved_states:
            raise InvalidArgument(
                "args.tag",
                f"at most {self.max_saved_states} saved states; reuse a tag to overwrite",
            )
        # The state this tag held is dropped now: the solver may reuse its buffers, so a
        # failed save leaves no state under the tag (PROTOCOL.md 5.5), never a torn one.
        previous = saved.pop(tag, None)
        saved[tag] = self.solver.save(reuse=previous)
        return {"tag": tag, "t": self.solver.time}, {}

    def _op_restore(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        tag = _str_arg(req.args, "tag")
        saved = self._session.saved
        if tag not in saved:
            raise UnknownTag(f"no state saved under tag {tag!r}; saved: {sorted(saved)}", tag=tag)
        self.solver.restore(saved[tag])
        return {"tag": tag, "t": self.solver.time}, {}

    def _op_export(self, req: Request, peer: bytes) -> tuple[dict[str, Any], Any]:
        # The state saved under the tag, as meta + arrays (PROTOCOL.md 5.11); nothing changes.
        tag = _str_arg(req.args, "tag")
        saved = self._session.saved
        if tag not in saved:
            self.solver._require_checkpoint("export")  # UNSUPPORTED before UNKNOWN_TAG
            raise UnknownTag(f"no state saved under tag {tag!r}; saved: {sorted(saved)}", tag=tag)
        meta, arrays = self.solver.export_state(saved[tag])
        return {"tag": tag, "t": self.solver.time, "state": meta}, arrays

    def _op_import(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        # An exported state stored under the tag, for restore; the solver itself unchanged.
        tag = _str_arg(req.args, "tag")
        meta = _map_arg(req.args, "state")
        saved = self._session.saved
        if tag not in saved and len(saved) >= self.max_saved_states:
            raise InvalidArgument(
                "args.tag",
                f"at most {self.max_saved_states} saved states; reuse a tag to overwrite",
            )
        state = self.solver.import_state(meta, req.arrays)
        saved[tag] = state
        return {"tag": tag, "t": self.solver.time, "state_t": state[0]}, {}

    def _op_outputs(self, req: Request, peer: bytes) -> tuple[dict[str, Any], Any]:
        return {"t": self.solver.time}, self.solver.outputs()

    def _op_finalize(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        summary = self.solver.finalize()
        self.state = State.FINALIZED
        self._session = _Session()
        return {"summary": summary}, {}

    def _op_ping(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        return {"state": self.state.value, "t": self.solver.time}, {}

    def _op_shutdown(self, req: Request, peer: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
        # An owned session's owner passed _check_owner; with none, the server's operator
        # decides whether the network may stop it (PROTOCOL.md §5.9).
        if self._session.owner is None and not self.allow_remote_shutdown:
            raise Unsupported(
                "shutdown",
                "this server takes shutdown only from the master that owns its session, and "
                "none does; stop it with a signal (SIGTERM), or start it with "
                "--allow-remote-shutdown",
            )
        log.info("shutdown requested by peer %s", peer_label(peer))
        return {}, {}
