"""SolverServer: one Solver served on a ZeroMQ ROUTER socket.

The loop is deliberately small: receive a multipart message, split off the
peer identity, hand the rest to :meth:`protocol.runtime.SolverRuntime.handle`
(which decodes, enforces the state machine, the session and the reply cache,
calls the solver and encodes the reply or the typed error), send the reply
back to that identity. Requests are served one at a time; a server is one
solver's process.

The server never dies of a request: the runtime turns every failure into an
error reply, and a failing send (peer gone, peer not reading) is logged and
dropped. It stops on ``shutdown``, on :meth:`SolverServer.close` (from a
signal handler or another thread), or after a finalized session when
``on_session_end="exit"``.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, ClassVar, Literal

import zmq

from .codec import Limits
from .runtime import SolverRuntime
from .solver import Solver
from .transport import Heartbeat, SocketSecurity, make_router

__all__ = ["SolverServer"]

log = logging.getLogger(__name__)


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
        bind: str = "tcp://*:5601",
        *,
        limits: Limits | None = None,
        idle_timeout: float = 300.0,
        heartbeat: Heartbeat | None = None,
        on_session_end: Literal["accept", "exit"] = "accept",
        context: zmq.Context | None = None,
        security: SocketSecurity | None = None,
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
        )
        self._context = context or zmq.Context.instance()
        # Frames up to twice the soft limit are received and answered TOO_LARGE; beyond that
        # the peer is disconnected by ZeroMQ before the frame is buffered (PROTOCOL.md §10).
        self._socket = make_router(
            self._context,
            bind,
            heartbeat=self.heartbeat,
            max_frame_bytes=2 * self.limits.max_message_bytes,
            security=security,
        )
        self.endpoint: str = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._stop = threading.Event()
        self._serving = False
        self._closed = False
        self.requests_served = 0
        log.info("serving %s on %s", solver.capabilities.name, self.endpoint)

    def serve_forever(self) -> None:
        """Answer requests until shutdown, :meth:`close` or the end of a session ("exit")."""
        self._serving = True
        try:
            while not self._stop.is_set():
                try:
                    if not self._socket.poll(int(self.poll_interval * 1000)):
                        continue
                    frames = self._socket.recv_multipart(copy=False)
                except zmq.ZMQError:
                    if self._stop.is_set():  # closed under us by close()
                        break
                    raise
                if self._serve_one(frames):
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
        try:
            self._socket.send_multipart([identity, *outcome.frames], copy=False, flags=zmq.NOBLOCK)
        except zmq.ZMQError as exc:
            # EHOSTUNREACH: peer gone; EAGAIN: peer not reading its replies. Neither may
            # block or kill the server.
            log.warning(
                "reply to %s #%d (%s) not delivered: %s",
                identity.hex(),
                outcome.request_id,
                outcome.op,
                exc,
            )
        if outcome.shutdown:
            return True
        if outcome.session_ended and self.on_session_end == "exit":
            log.info("session finalized; exiting (on_session_end='exit')")
            return True
        return False

    def close(self) -> None:
        """Stop serving (safe from a signal handler or another thread)."""
        self._stop.set()
        if not self._serving:
            self._close_socket()

    def _close_socket(self) -> None:
        if not self._closed:
            self._closed = True
            self._socket.close(0)

    def __enter__(self) -> SolverServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
