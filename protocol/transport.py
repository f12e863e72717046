"""ZeroMQ sockets for the protocol, created in one place.

Both ends get ``linger = 0`` (closing never blocks on unsent messages) and
ZMTP heartbeats (PROTOCOL.md §11): every ``ivl`` seconds each side sends a
PING; if nothing arrives for ``timeout`` seconds the connection is dropped,
which the client's socket monitor reports as a lost server. Heartbeats are
answered by ZeroMQ's I/O thread, so a server busy in a long ``step`` keeps
its connection alive; a hung step is caught by the client's deadline instead.

``security`` is the hook for CurveZMQ: a callable applied to the socket after
the standard options and before bind/connect (the only moment CURVE options
take effect): :class:`railcosim.protocol.security.CurveServer` sets
``CURVE_SERVER``/``CURVE_PUBLICKEY``/``CURVE_SECRETKEY`` and starts the ZAP
authenticator, :class:`railcosim.protocol.security.CurveClient` sets
``CURVE_SERVERKEY``/``CURVE_PUBLICKEY``/``CURVE_SECRETKEY``. A hook may also
have a ``close()`` method, which :class:`~railcosim.protocol.server.SolverServer` calls
after closing its socket. Nothing else in the package creates protocol sockets.

The ROUTER does not set ZMQ_ROUTER_HANDOVER (PROTOCOL.md §2): with it, a peer
that connects with the routing id of a connected master takes that master's
connection over (the master sees its server vanish, the newcomer gets its
replies). Without it the newcomer's messages wait, unread, until the first
connection is gone; a master that reconnects keeps its session through the
session token (§9), not through its routing id.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import zmq

__all__ = [
    "Heartbeat",
    "SocketSecurity",
    "is_loopback",
    "make_dealer",
    "make_router",
    "recv_frames",
    "send_frames",
]

#: Applied to a new socket before bind/connect (CURVE keys, ZAP domain, ...).
SocketSecurity = Callable[[zmq.Socket], None]


#: Bounds of a heartbeat timeout (s): ZMTP carries the TTL in units of 100 ms, and the
#: socket options are milliseconds in a C int.
MIN_HEARTBEAT_TIMEOUT = 0.1
MAX_HEARTBEAT_TIMEOUT = 3600.0


@dataclass(frozen=True)
class Heartbeat:
    """ZMTP heartbeat settings in seconds (ZMQ_HEARTBEAT_IVL/TIMEOUT/TTL)."""

    # A peer that stops answering (process frozen, host or link down) is dropped 2.0-2.5 s
    # after its last traffic: PING every 0.5 s, no traffic for 2 s after one.
    ivl: float = 0.5
    timeout: float = 2.0
    ttl: float = 2.0

    def __post_init__(self) -> None:
        if not (self.ivl > 0 and self.timeout > 0 and self.ttl > 0):
            raise ValueError(f"heartbeat times must be > 0, got {self}")

    @classmethod
    def for_timeout(cls, timeout: float) -> Heartbeat:
        """Settings that drop a silent peer after ``timeout`` s (PING every min(0.5, t/4) s).

        The default 2 s tells a frozen server within 2-3 s; a host whose processes can be
        starved of CPU for longer (heavily overloaded, swapping) needs more.
        """
        if not MIN_HEARTBEAT_TIMEOUT <= timeout <= MAX_HEARTBEAT_TIMEOUT:  # also NaN
            raise ValueError(
                f"heartbeat timeout must be in {MIN_HEARTBEAT_TIMEOUT}..{MAX_HEARTBEAT_TIMEOUT} "
                f"s, got {timeout!r}"
            )
        return cls(ivl=min(0.5, timeout / 4.0), timeout=float(timeout), ttl=float(timeout))

    def apply(self, sock: zmq.Socket) -> None:
        sock.setsockopt(zmq.HEARTBEAT_IVL, int(self.ivl * 1000))
        sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, int(self.timeout * 1000))
        # TTL travels in units of 100 ms on the wire; libzmq rounds it down.
        sock.setsockopt(zmq.HEARTBEAT_TTL, int(self.ttl * 1000))

    def to_wire(self) -> dict[str, float]:
        return {"heartbeat_ivl": self.ivl, "heartbeat_timeout": self.timeout}


def make_router(
    context: zmq.Context,
    bind: str,
    *,
    heartbeat: Heartbeat,
    max_frame_bytes: int,
    security: SocketSecurity | None = None,
) -> zmq.Socket:
    """The server's ROUTER, bound to ``bind`` (``tcp://127.0.0.1:*`` picks a free port).

    ``max_frame_bytes`` is the hard cap (ZMQ_MAXMSGSIZE): a peer that sends a
    larger frame is disconnected before the frame is buffered.
    """
    sock = context.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    # A reply to a peer that is gone raises (and is logged) instead of vanishing silently.
    sock.setsockopt(zmq.ROUTER_MANDATORY, 1)
    # No handover: a second connection with a live connection's routing id must not take
    # it over (module doc). Off is libzmq's default; said here so that no one turns it on.
    sock.setsockopt(zmq.ROUTER_HANDOVER, 0)
    sock.setsockopt(zmq.MAXMSGSIZE, int(max_frame_bytes))
    heartbeat.apply(sock)
    if security is not None:
        security(sock)
    try:
        sock.bind(bind)
    except zmq.ZMQError:
        sock.close(0)
        raise
    return sock


def make_dealer(
    context: zmq.Context,
    endpoint: str,
    *,
    heartbeat: Heartbeat,
    routing_id: bytes | None = None,
    security: SocketSecurity | None = None,
    connect: bool = True,
) -> zmq.Socket:
    """A DEALER connected to ``endpoint`` with a stable routing id.

    The id is chosen here (random, 14 bytes) rather than by the server, whose
    own ids are a counter that anyone can guess. ``connect=False``: the caller
    connects (``sock.connect(endpoint)``) once it has attached what must see
    the connection from its first event, a socket monitor (the handshake on
    loopback can be over before a monitor attached afterwards exists).
    """
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.ROUTING_ID, routing_id or b"rc" + os.urandom(14))
    heartbeat.apply(sock)
    if security is not None:
        security(sock)
    if connect:
        try:
            sock.connect(endpoint)
        except zmq.ZMQError:
            sock.close(0)
            raise
    return sock


def is_loopback(endpoint: str) -> bool:
    """Whether a bind address reaches this host only: ``ipc://``/``inproc://``, or TCP on
    127.0.0.0/8, ``::1`` or ``localhost``. ``tcp://*:p``, ``0.0.0.0``, any other address
    and any interface name (``tcp://eth0:p``, ``tcp://lo:p`` too: the name is not checked
    against the host's interfaces) are not."""
    scheme, sep, rest = endpoint.partition("://")
    if not sep:
        return False
    if scheme in ("ipc", "inproc"):
        return True
    if scheme != "tcp":
        return False
    host = rest[1:].partition("]")[0] if rest.startswith("[") else rest.rpartition(":")[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# pyzmq's Socket.send_multipart is Python: it type-checks every part, then calls the
# Python-level Socket.send for each, which calls the compiled backend send. For a
# 12-frame vehicle reply that layer costs three to four times the backend's send
# called directly (inproc, hot): the same C call, the same copy_threshold
# rule (small frames copied, large ones sent without a copy), none of the wrappers.
_backend_send = zmq.backend.Socket.send


#: What every multipart send runs inside (:func:`set_send_guard`); None: nothing.
_send_guard: Callable[[], contextlib.AbstractContextManager[Any]] | None = None


def set_send_guard(
    guard: Callable[[], contextlib.AbstractContextManager[Any]] | None,
) -> Callable[[], contextlib.AbstractContextManager[Any]] | None:
    """Run every :func:`send_frames` inside ``guard()``; returns the previous guard.

    The frames of one message are sent one call each, and a Python signal handler
    runs between any two calls: a KeyboardInterrupt there would leave half a message
    on the socket, which the next send (the interrupt's own ``finalize``) completes
    into one malformed message the peer cannot answer. A program that turns signals
    into exceptions installs a guard that holds them until the message is whole (the
    engine's :func:`railcosim.master.interrupts.interrupt_signals` does).
    """
    global _send_guard
    previous, _send_guard = _send_guard, guard
    return previous


def send_frames(socket: zmq.Socket, frames: Sequence[Any], flags: int = 0) -> None:
    """Send ``frames`` as one multipart message without copying large frames.

    What ``socket.send_multipart(frames, copy=False, flags=flags)`` does, without
    pyzmq's per-frame Python layer (comment above). Frames are bytes-like (bytes,
    memoryview, bytearray) as the codec makes them; ZeroMQ queues the parts of a
    message and delivers all or none — once they are all sent, which the send guard
    (:func:`set_send_guard`) makes sure of under signals.
    """
    more = zmq.SNDMORE | flags
    last = len(frames) - 1
    guard = _send_guard
    if guard is None:
        for i, frame in enumerate(frames):
            _backend_send(socket, frame, more if i < last else flags, False)
        return
    with guard():
        for i, frame in enumerate(frames):
            _backend_send(socket, frame, more if i < last else flags, False)


_backend_recv = zmq.backend.Socket.recv
_backend_get = zmq.backend.Socket.get


def recv_frames(socket: zmq.Socket, flags: int = 0) -> list[zmq.Frame]:
    """Receive one multipart message as zmq.Frame objects (no copy).

    What ``socket.recv_multipart(flags, copy=False)`` does, through the backend's
    recv and RCVMORE test directly (pyzmq's Python layer again: about a sixth of a
    12-frame receive).
    """
    parts = [_backend_recv(socket, flags, False)]
    while _backend_get(socket, zmq.RCVMORE):
        parts.append(_backend_recv(socket, flags, False))
    return parts
