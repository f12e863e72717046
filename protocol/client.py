"""SolverClient: the master's Endpoint for one solver server, over a DEALER socket.

Guarantees (PROTOCOL.md §11):

* every call has a deadline: :class:`Timeouts` gives one per op, with its
  own value for ``step`` (FE steps can be slow) and for ``hello`` (the
  connect timeout); no reply in time raises :class:`DeadlineExceeded`, or
  :class:`ServerUnreachable` for ``hello`` ("server unreachable or
  authentication failed");
* a socket monitor watches the connection: when the server's process dies
  its TCP connection closes and the pending call raises :class:`ServerLost`
  at once (well within a second) instead of waiting for the deadline; ZMTP
  heartbeats turn a silent network loss into the same event; a handshake
  that fails (CURVE: wrong server key, this client's key refused, CURVE on
  one side only) fails hello at once with :class:`ServerUnreachable`
  "authentication failed or server unreachable". The monitor is attached
  before the socket connects, so it sees every event of the connection: a
  handshake that succeeded is never taken for a failed one when the
  connection later drops (a frozen or killed server is "connection ...
  closed", not "authentication failed"), and a refused key is reported as
  such even when the refusal came before the first request was sent;
* the session token a 1.3 server issues at configure travels back in every
  later request (header ``session``, PROTOCOL.md §9) without the caller
  doing anything: a master drives a 1.3 server as it drove a 1.2 one;
* replies whose id is not pending (late replies to calls that timed out)
  are dropped;
* error replies re-raise through :func:`railcosim.protocol.errors.remote_error`,
  naming the server, endpoint, op and :attr:`SolverClient.macro_step`;
* a fast server's reply is waited for by busy-polling (yielding the CPU)
  for up to :attr:`railcosim.protocol.spin.SpinWait.budget` before blocking, which
  spares the wake-up of an idle CPU; a slow server's reply is blocked on at
  once (:mod:`railcosim.protocol.spin`).

:func:`gather` waits for pending replies of several clients with one
:class:`zmq.Poller` and one deadline, so Jacobi solvers compute at the same
time. A client is not thread-safe: one thread drives it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zmq
from zmq.utils.monitor import recv_monitor_message

from .codec import REPLY_LIMITS, Limits, decode_reply, encode_request, message_size
from .endpoint import Endpoint, Reply
from .errors import (
    CosimError,
    DeadlineExceeded,
    ErrorCode,
    ServerLost,
    ServerUnreachable,
    remote_error,
)
from .logsafe import printable
from .ops import EndpointMethods, protocol_failure
from .spin import LatencyEstimate, SpinWait, spin
from .transport import Heartbeat, SocketSecurity, make_dealer, recv_frames, send_frames

__all__ = ["SolverClient", "Timeouts", "gather"]

log = logging.getLogger(__name__)

#: s: how long a send that found no connection waits for the monitor to say why.
_CAUSE_WAIT = 0.25

_MONITOR_EVENTS = (
    zmq.EVENT_CONNECTED
    | zmq.EVENT_DISCONNECTED
    | zmq.EVENT_HANDSHAKE_SUCCEEDED
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


@dataclass(frozen=True)
class Timeouts:
    """Deadlines in seconds: ``connect`` for hello, ``step``, ``per_op`` overrides, ``default``.

    Defaults: configure and initialize may assemble and factorise an FE model,
    so they get two minutes, and so does validate, which checks the same model
    (a solver may have to mesh it to count its coupling points), and export and import,
    which carry a whole state (an FE soil's is large); a step one minute.
    """

    connect: float = 10.0
    step: float = 60.0
    default: float = 10.0
    per_op: Mapping[str, float] = field(
        default_factory=lambda: {"validate": 120.0, "configure": 120.0, "initialize": 120.0,
                                 "finalize": 60.0, "export": 120.0, "import": 120.0}
    )

    def __post_init__(self) -> None:
        for name, v in [
            ("connect", self.connect),
            ("step", self.step),
            ("default", self.default),
            *self.per_op.items(),
        ]:
            if not v > 0:
                raise ValueError(f"timeout {name!r} must be > 0 s, got {v!r}")

    def for_op(self, op: str) -> float:
        if op == "hello":
            return self.connect
        if op == "step":
            return self.step
        return float(self.per_op.get(op, self.default))


class SolverClient(EndpointMethods):
    """:class:`railcosim.protocol.endpoint.Endpoint` over ZeroMQ to one solver server."""

    def __init__(
        self,
        endpoint: str,
        name: str,
        *,
        timeouts: Timeouts | None = None,
        heartbeat: Heartbeat | None = None,
        context: zmq.Context | None = None,
        security: SocketSecurity | None = None,
        reply_limits: Limits = REPLY_LIMITS,
        spin_wait: SpinWait | None = None,
    ):
        self.name = name
        self.address = endpoint
        self.macro_step: int | None = None
        self.timeouts = timeouts or Timeouts()
        self._reply_limits = reply_limits
        self._context = context or zmq.Context.instance()
        self._socket = make_dealer(
            self._context, endpoint, heartbeat=heartbeat or Heartbeat(), security=security,
            connect=False,
        )
        # The monitor first, then the connection: on loopback the handshake (or its
        # refusal) can be over before a monitor attached afterwards would exist, and a
        # missed "handshake succeeded" would label a later disconnect a failed handshake.
        self._monitor = self._socket.get_monitor_socket(_MONITOR_EVENTS)
        try:
            self._socket.connect(endpoint)
        except zmq.ZMQError:
            self._monitor.close(0)
            self._socket.close(0)
            raise
        self._poller = zmq.Poller()  # reused by every receive (gather builds its own)
        self._poller.register(self._socket, zmq.POLLIN)
        self._poller.register(self._monitor, zmq.POLLIN)
        self._next_id = 1
        self._pending: dict[int, str] = {}  # id -> op
        self._sent_at: dict[int, float] = {}  # id -> monotonic time sent (latency estimate)
        #: This server's reply latency, and how long a wait may spin (railcosim.protocol.spin).
        self.latency = LatencyEstimate(spin_wait or SpinWait())
        self._done: dict[int, Reply | CosimError] = {}
        self._lost: str | None = None  # why the connection is gone
        #: True once the monitor has seen the connection come up (informative).
        self.connected = False
        self._handshaken = False  # a ZMTP (and CURVE) handshake has succeeded once
        self._closed = False
        self._shutting_down = False

    @property
    def lost(self) -> str | None:
        """Why the connection is gone (closed, heartbeat, failed handshake); None while usable."""
        return self._lost

    # ---- Endpoint transport ----------------------------------------------------

    def send(self, op: str, args: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> int:
        if self._closed:
            raise protocol_failure(
                op, "client is closed", server=self.name, endpoint=self.address,
                macro_step=self.macro_step,
            )
        # A disconnect not yet seen is caught while waiting for the reply (monitor socket),
        # and a send with no connection left fails at once (NOBLOCK below).
        if self._lost is not None:
            raise self._lost_error(op, self._lost)
        rid = self._next_id
        self._next_id += 1
        frames = encode_request(rid, op, args, arrays, pack=self.pack_arrays,
                                session=self.session_token)
        self._check_size(op, frames)
        try:
            # copy=False: large arrays go out without a copy; the caller must not mutate
            # them before the reply arrives (codec docstring). Small frames are copied.
            send_frames(self._socket, frames, zmq.NOBLOCK)
        except zmq.Again:
            raise self._unsendable(op) from None
        self._pending[rid] = op
        self._sent_at[rid] = time.monotonic()
        return rid

    def receive(self, request_id: int, timeout: float | None = None) -> Reply:
        if request_id not in self._pending and request_id not in self._done:
            raise LookupError(f"request {request_id} is not pending on {self.address}")
        if request_id not in self._done:
            op = self._pending[request_id]
            limit = self.timeouts.for_op(op) if timeout is None else timeout
            self._wait_one(request_id, time.monotonic() + limit)
            if request_id not in self._done:
                self._expire(request_id, limit)
        return self._take(request_id)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zmq.ZMQError):
            self._socket.disable_monitor()
        self._monitor.close(0)
        self._socket.close(0)

    def shutdown(self) -> None:
        """Ask the server to exit; a server already gone is not an error."""
        self._shutting_down = True  # the server closing its end is now expected, not news
        try:
            self.call("shutdown")
        except ServerLost:
            pass
        finally:
            self.close()

    def __enter__(self) -> SolverClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- internals ---------------------------------------------------------------

    def _unsendable(self, op: str) -> CosimError:
        """Why a request cannot be queued: ZeroMQ dropped the connection's pipe. Its cause
        is in the monitor's events, which nothing has read yet (they are read while
        waiting for replies): read them, briefly, so that a refused key is reported as
        one rather than as a lost connection of unknown cause."""
        deadline = time.monotonic() + _CAUSE_WAIT
        while self._lost is None:
            left = deadline - time.monotonic()
            if left <= 0 or not self._monitor.poll(max(1, math.ceil(left * 1000))):
                break
            self._on_monitor()
        why = self._lost or (
            "no connection to the server (send would block): server unreachable, or it "
            "dropped the connection without saying why")
        return self._lost_error(op, why)

    def _lost_error(self, op: str, why: str) -> CosimError:
        """The error for ``op`` on a connection that is gone: the handshake's family for
        hello (a setup error), the run's for every other op."""
        cls = ServerUnreachable if op == "hello" else ServerLost
        return cls(why, **self._context_kw(op))

    def _context_kw(self, op: str) -> dict[str, Any]:
        return {
            "server": self.name,
            "endpoint": self.address,
            "op": op,
            "macro_step": self.macro_step,
        }

    def _check_size(self, op: str, frames: Sequence[Any]) -> None:
        if self.server_hello is None:
            return  # before hello the limit is unknown; the server still enforces it
        limit = self.server_hello.get("limits", {}).get("max_message_bytes")
        size = message_size(frames)
        if isinstance(limit, int) and size > limit:
            raise protocol_failure(
                op,
                f"request of {size} bytes exceeds the server's max_message_bytes = {limit}",
                server=self.name,
                endpoint=self.address,
                macro_step=self.macro_step,
                code=int(ErrorCode.TOO_LARGE),
            )

    def _wait_one(self, rid: int, deadline: float) -> None:
        """receive's fast path: this client's own poller, no bookkeeping per call."""
        poll = self._poller.poll

        def poll_once() -> None:
            for sock, _ in poll(0):
                self._service(sock)

        budget = self.latency.budget()
        wake = self.latency.wake_after()
        if wake is not None:  # a slow server: block until shortly before its reply is due
            sent = self._sent_at.get(rid)
            if sent is not None:
                self._block(lambda: rid in self._done, min(sent + wake, deadline))
            budget = self.latency.policy.budget
        spin(lambda: rid in self._done, poll_once, budget, deadline)
        while rid not in self._done:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            for sock, _ in poll(max(1, math.ceil(remaining * 1000))):
                self._service(sock)

    def _block(self, done: Callable[[], bool], until: float) -> None:
        """Block on this client's sockets, servicing them, until ``done()`` or ``until``."""
        _block_on(self._poller, {s: self for s in self._sockets()}, done, until)

    def _sockets(self) -> tuple[zmq.Socket, zmq.Socket]:
        return self._socket, self._monitor

    def _on_monitor(self) -> None:
        event = recv_monitor_message(self._monitor, flags=zmq.NOBLOCK)
        kind = event["event"]
        if kind == zmq.EVENT_CONNECTED:
            self.connected = True
        elif kind == zmq.EVENT_HANDSHAKE_SUCCEEDED:
            self.connected = self._handshaken = True
        elif kind == zmq.EVENT_DISCONNECTED and self._handshaken:
            self._lose("connection to the server closed (process died or network down)")
        elif kind == zmq.EVENT_DISCONNECTED:
            # A server with CURVE drops a client whose hello it cannot decrypt (wrong
            # server key) or that speaks NULL, without telling it why.
            self._lose(
                "connection closed during the handshake: authentication failed or server "
                "unreachable (wrong server key, CURVE on one side only, or not a railcosim "
                "server)"
            )
        elif kind == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
            self._lose(
                "the server refused this client's key: authentication failed or server "
                "unreachable (is its public key in the server's clients directory?)"
            )
        elif kind & (zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL):
            self._lose(
                f"ZMTP handshake failed ({zmq.Event(kind).name}): authentication failed or "
                "server unreachable (wrong server key or CURVE on one side only)"
            )

    def _lose(self, why: str) -> None:
        if self._lost is None:
            level = logging.DEBUG if self._shutting_down else logging.WARNING
            log.log(level, "%s at %s: %s", self.name, self.address, why)
            self._lost = why
        for rid, op in list(self._pending.items()):
            self._done[rid] = self._lost_error(op, why)
            del self._pending[rid]
            self._sent_at.pop(rid, None)

    def _on_reply(self) -> None:
        frames = recv_frames(self._socket)
        now = time.monotonic()
        try:
            msg = decode_reply(frames, self._reply_limits)
        except Exception as exc:
            # An undecodable reply cannot be matched to a request: nothing to wake up.
            log.error(
                "%s at %s sent an undecodable reply (dropped): %s", self.name, self.address,
                printable(str(exc)),
            )
            return
        # A reply came through: the handshake succeeded, whatever the monitor said so far.
        self._handshaken = True
        op = self._pending.pop(msg.id, None)
        if op is None:
            log.info("%s: dropped stale reply id %d (%s)", self.name, msg.id,
                     printable(msg.op))
            return
        self.latency.observe(now - self._sent_at.pop(msg.id, now))
        if msg.ok:
            self._note_session(op, msg.session)
            self._done[msg.id] = Reply(op=op, id=msg.id, result=msg.result, arrays=msg.arrays)
        else:
            self._done[msg.id] = remote_error(
                msg.error,
                server=self.name,
                endpoint=self.address,
                op=op,
                macro_step=self.macro_step,
            )

    def _service(self, sock: Any) -> None:
        if sock is self._monitor:
            self._on_monitor()
        else:
            self._on_reply()

    def _expire(self, rid: int, limit: float) -> None:
        op = self._pending.pop(rid)
        self._sent_at.pop(rid, None)
        self.latency.observe(limit)  # at least this slow: stop spinning for it
        ctx = self._context_kw(op)
        if op == "hello":
            self._done[rid] = ServerUnreachable(
                f"no reply to hello within {limit:.3g} s: server unreachable or "
                "authentication failed",
                **ctx,
            )
        else:
            self._done[rid] = DeadlineExceeded(f"no reply within the {limit:.3g} s deadline", **ctx)

    def _take(self, rid: int) -> Reply:
        out = self._done.pop(rid)
        if isinstance(out, CosimError):
            raise out
        return out


def _wait(
    clients: Iterable[SolverClient], wanted: Mapping[SolverClient, set[int]], deadline: float
) -> None:
    """Poll all clients' sockets until every wanted id is done or the deadline passes."""
    poller = zmq.Poller()
    owner: dict[Any, SolverClient] = {}
    for c in clients:
        for s in c._sockets():
            poller.register(s, zmq.POLLIN)
            owner[s] = c

    def outstanding() -> bool:
        return any(rid not in c._done for c, ids in wanted.items() for rid in ids)

    def poll_once() -> None:
        for sock, _ in poller.poll(0):
            owner[sock]._service(sock)

    # Spin only if every server waited for is fast: the slowest one sets the wait. If
    # some are slow, block until shortly before the last of their replies is due.
    budget = min((c.latency.budget() for c in wanted), default=0.0)
    wakes = [
        c._sent_at[rid] + w
        for c, ids in wanted.items()
        if (w := c.latency.wake_after()) is not None
        for rid in ids
        if rid in c._sent_at
    ]
    if wakes:
        _block_on(poller, owner, lambda: not outstanding(), min(max(wakes), deadline))
        budget = min(c.latency.policy.budget for c in wanted)
    spin(lambda: not outstanding(), poll_once, budget, deadline)
    while outstanding():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        for sock, _ in poller.poll(max(1, math.ceil(remaining * 1000))):
            owner[sock]._service(sock)


def _block_on(
    poller: zmq.Poller, owner: Mapping[Any, SolverClient], done: Callable[[], bool],
    until: float
) -> None:
    """Poll (blocking) and service the sockets until ``done()`` or the monotonic ``until``."""
    while not done():
        ms = math.floor((until - time.monotonic()) * 1000)  # poll's unit; never overshoot
        if ms < 1:
            return
        for sock, _ in poller.poll(ms):
            owner[sock]._service(sock)


def _wait_clients(pending: Sequence[tuple[Endpoint, int]], timeout: float | None) -> float:
    """Wait on every SolverClient in ``pending`` at once; returns the deadline used."""
    clients: dict[SolverClient, set[int]] = {}
    limits = []
    for ep, rid in pending:
        if isinstance(ep, SolverClient):
            clients.setdefault(ep, set()).add(rid)
            if rid in ep._pending:
                limits.append(ep.timeouts.for_op(ep._pending[rid]))
    limit = timeout if timeout is not None else max(limits, default=0.0)
    if clients:
        _wait(clients, clients, time.monotonic() + limit)
        for c, ids in clients.items():
            for rid in ids:
                if rid in c._pending:
                    c._expire(rid, limit)
    return limit


def gather(pending: Sequence[tuple[Endpoint, int]], timeout: float | None = None) -> list[Reply]:
    """Replies to ``pending`` ``(endpoint, request_id)`` pairs, in order, under one deadline.

    Waits until every reply is in, a server is lost or the deadline passes
    (``timeout``, default: the largest per-op deadline of the pending
    requests), then raises the first error in ``pending`` order, if any.
    Endpoints that are not :class:`SolverClient` are received after the
    sockets, one by one (a LocalEndpoint has its reply already).
    """
    _wait_clients(pending, timeout)
    results: list[Reply | CosimError] = []
    for ep, rid in pending:
        try:
            if isinstance(ep, SolverClient):
                results.append(ep._take(rid))
            else:
                results.append(ep.receive(rid, timeout))
        except CosimError as exc:
            results.append(exc)
    for r in results:
        if isinstance(r, CosimError):
            raise r
    return [r for r in results if isinstance(r, Reply)]
