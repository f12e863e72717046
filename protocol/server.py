"""SolverServer: one Solver served on a ZeroMQ ROUTER socket.

The loop is deliberately small: receive a multipart message, split off the
peer identity, hand the rest to :meth:`railcosim.protocol.runtime.SolverRuntime.handle`
(which decodes, enforces the state machine, the session and the reply cache,
calls the solver and encodes the reply or the typed error), send the reply
back to that identity. Requests are served one at a time; a server is one
solver's process.

The server never dies of a request: the runtime turns every failure into an
error reply, and a failing send (peer gone, peer not reading) is logged and
dropped. It stops on ``shutdown`` (from the session's owner, or from anyone
while no session is owned with ``allow_remote_shutdown``), on
:meth:`SolverServer.close` (from a signal handler or another thread), or after
a finalized session when ``on_session_end="exit"``. :meth:`close` during an op
also interrupts the solver (Solver rule 11): a step of minutes is answered
INTERRUPTED at its next microstep, and the loop ends, instead of running on.

It binds loopback unless told otherwise (``tcp://127.0.0.1:5601``); bound
elsewhere without CURVE it says so at WARNING, since then anyone who can
reach the port can drive it (docs/security.md). Peers are named in the log by
:func:`railcosim.protocol.logsafe.peer_label`, never by routing id.

A socket monitor logs connections, disconnections and failed handshakes
(CURVE: wrong server key, CURVE on one side only). It also notices when the
session owner's connection closes (master killed: TCP reset; master frozen
or link down: ZMTP heartbeat timeout): the session is kept for
``idle_timeout`` seconds so that the same master can reconnect, then it is
finalized and dropped (logged), and the server accepts a new session, or
exits when ``on_session_end="exit"`` (PROTOCOL.md §9). With
``exit_with_parent`` (a server spawned by its master) it exits as soon as
its parent process is gone: ``parent_pid``, the pid its spawner gave it, or
else its parent when it is built. (A spawner's pid is the sure one: a server
that takes a second to import its solver may find its spawner dead already,
and then its parent is whoever adopted it, which never goes.)
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from typing import Any, ClassVar, Literal

import zmq
from zmq.utils.monitor import recv_monitor_message

from .codec import Limits
from .logsafe import peer_label, printable
from .runtime import SolverRuntime
from .solver import Solver
from .transport import (
    Heartbeat,
    SocketSecurity,
    is_loopback,
    make_router,
    recv_frames,
    send_frames,
)

__all__ = ["SolverServer"]

log = logging.getLogger(__name__)

_MONITOR_EVENTS = (
    zmq.EVENT_ACCEPTED
    | zmq.EVENT_DISCONNECTED
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


class SolverServer:
    """Serve ``solver`` on ``bind`` (see module doc).

    ``endpoint`` is the address actually bound (the port filled in when
    ``bind`` asked for an ephemeral one, ``tcp://127.0.0.1:*``).
    """

    #: The runtime class; a subclass may swap it (the conformance tests use broken ones).
    runtime_class: ClassVar[type[SolverRuntime]] = SolverRuntime
    poll_interval = 0.1  # s: how quickly close() is noticed

    def __init__(
        self,
        solver: Solver,
        bind: str = "tcp://127.0.0.1:5601",
        *,
        limits: Limits | None = None,
        idle_timeout: float = 300.0,
        heartbeat: Heartbeat | None = None,
        on_session_end: Literal["accept", "exit"] = "accept",
        context: zmq.Context | None = None,
        security: SocketSecurity | None = None,
        exit_with_parent: bool = False,
        allow_remote_shutdown: bool = False,
        parent_pid: int | None = None,
    ):
        if on_session_end not in ("accept", "exit"):
            raise ValueError(f"on_session_end must be 'accept' or 'exit', got {on_session_end!r}")
        self.limits = limits or Limits()
        self.heartbeat = heartbeat or Heartbeat()
        self.on_session_end = on_session_end
        self.runtime = self.runtime_class(
            solver,
            limits=self.limits,
            idle_timeout=idle_timeout,
            advertised=self.heartbeat.to_wire(),
            allow_remote_shutdown=allow_remote_shutdown,
        )
        self._context = context or zmq.Context.instance()
        # Frames up to twice the soft limit are received and answered TOO_LARGE; beyond that
        # the peer is disconnected by ZeroMQ before the frame is buffered (PROTOCOL.md §10).
        try:
            self._socket = make_router(
                self._context,
                bind,
                heartbeat=self.heartbeat,
                max_frame_bytes=2 * self.limits.max_message_bytes,
                security=security,
            )
        except BaseException:
            _close_security(security)  # e.g. the port is taken: stop a started authenticator
            raise
        self._security = security
        # A server spawned by a master exits when that master dies, whatever killed it
        # (the kernel re-parents an orphan, so the parent pid changes).
        self._parent_pid = None
        if exit_with_parent:
            self._parent_pid = os.getppid() if parent_pid is None else parent_pid
        self.endpoint: str = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._monitor = self._socket.get_monitor_socket(_MONITOR_EVENTS)
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        self._poller.register(self._monitor, zmq.POLLIN)
        self._owner_fd: int | None = None  # the session owner's connection (ZMQ_SRCFD)
        self._owner_lost_at: float | None = None  # monotonic time its connection closed
        self._stop = threading.Event()
        self._serving = False
        self._closed = False
        self.requests_served = 0
        log.info("serving %s on %s", solver.capabilities.name, self.endpoint)
        if security is None and not is_loopback(self.endpoint):
            log.warning(
                "serving on %s without CURVE: anyone who can reach this port can read and "
                "change the traffic, and use the server while no master holds a session "
                "(docs/security.md)",
                self.endpoint,
            )

    def serve_forever(self) -> None:
        """Answer requests until shutdown, :meth:`close` or the end of a session ("exit")."""
        self._serving = True
        try:
            while not self._stop.is_set():
                try:
                    ready = dict(self._poller.poll(int(self.poll_interval * 1000)))
                    if self._monitor in ready:
                        self._on_monitor()
                    frames = recv_frames(self._socket) if self._socket in ready else None
                except zmq.ZMQError:
                    if self._stop.is_set():  # closed under us by close()
                        break
                    raise
                if frames is not None and self._serve_one(frames):
                    break
                if self._owner_lost_at is not None and self._abandoned():
                    break
                if self._parent_pid is not None and os.getppid() != self._parent_pid:
                    log.warning("parent process %d is gone: exiting", self._parent_pid)
                    break
        finally:
            self._serving = False
            self._close_socket()
            log.info(
                "server on %s stopped after %d request(s)", self.endpoint, self.requests_served
            )

    def _serve_one(self, frames: list[Any]) -> bool:
        """Answer one message; True when the loop must stop."""
        identity = frames[0].bytes
        outcome = self.runtime.handle(frames[1:], identity)
        self.requests_served += 1
        if self.runtime.owner is None:
            self._owner_fd = self._owner_lost_at = None
        elif self.runtime.owner == identity:  # (re)connected owner: watch this connection
            self._owner_fd = _source_fd(frames[0])
            self._owner_lost_at = None
        try:
            send_frames(self._socket, [identity, *outcome.frames], zmq.NOBLOCK)
        except zmq.ZMQError as exc:
            # EHOSTUNREACH: peer gone; EAGAIN: peer not reading its replies. Neither may
            # block or kill the server.
            log.warning(
                "reply to peer %s #%d (%s) not delivered: %s",
                peer_label(identity),
                outcome.request_id,
                printable(outcome.op),
                exc,
            )
        if outcome.shutdown:
            return True
        if outcome.session_ended and self.on_session_end == "exit":
            log.info("session finalized; exiting (on_session_end='exit')")
            return True
        return False

    def _on_monitor(self) -> None:
        """Log connection events; note when the session owner's connection closes."""
        while True:
            try:
                event = recv_monitor_message(self._monitor, flags=zmq.NOBLOCK)
            except zmq.Again:
                return
            kind, value = event["event"], event["value"]
            if kind == zmq.EVENT_ACCEPTED:
                log.debug("connection accepted (fd %s)", value)
            elif kind == zmq.EVENT_DISCONNECTED:
                self._on_disconnect(value)
            elif kind == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                log.info("a client failed authentication (ZAP status %s)", value)
            else:
                log.warning(
                    "handshake with a client failed (%s, code 0x%x): wrong server key, "
                    "CURVE on one side only, or not a ZMTP peer",
                    zmq.Event(kind).name,
                    value,
                )

    def _on_disconnect(self, fd: int) -> None:
        if self.runtime.owner is None or fd != self._owner_fd:
            log.debug("connection closed (fd %s)", fd)
            return
        log.warning(
            "connection of the session owner (peer %s) closed (master gone or link down) in "
            "state %s; the session is dropped unless it reconnects within "
            "idle_timeout = %.1f s",
            peer_label(self.runtime.owner),
            self.runtime.state.value,
            self.runtime.idle_timeout,
        )
        self._owner_fd = None
        self._owner_lost_at = time.monotonic()

    def _abandoned(self) -> bool:
        """Drop a session whose owner left; True when the loop must stop ("exit")."""
        idle = self.runtime.idle_time()
        if idle is None:
            self._owner_lost_at = None
            return False
        if idle <= self.runtime.idle_timeout:
            return False
        self._owner_lost_at = None
        self.runtime.abandon_session("its connection closed and it did not come back")
        if self.on_session_end == "exit":
            log.info("session abandoned by its master; exiting (on_session_end='exit')")
            return True
        return False

    def close(self) -> None:
        """Stop serving (safe from a signal handler or another thread): after the request
        in progress, whose solver is interrupted at its next check (Solver rule 11)."""
        self._stop.set()
        self.runtime.interrupt()
        if not self._serving:
            self._close_socket()

    def _close_socket(self) -> None:
        if not self._closed:
            self._closed = True
            with contextlib.suppress(zmq.ZMQError):
                self._socket.disable_monitor()
            self._monitor.close(0)
            self._socket.close(0)
            _close_security(self._security)

    def __enter__(self) -> SolverServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _close_security(security: SocketSecurity | None) -> None:
    """Call the hook's optional ``close()`` (CurveServer stops its ZAP authenticator)."""
    stop = getattr(security, "close", None)
    if callable(stop):
        stop()


def _source_fd(frame: Any) -> int | None:
    """The file descriptor of the connection a frame came in on (ZMQ_SRCFD), if known."""
    try:
        return int(frame.get(zmq.SRCFD))
    except (AttributeError, zmq.ZMQError, TypeError, ValueError):
        return None
