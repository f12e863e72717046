"""LocalEndpoint: a Solver in this process, through the runtime and the codec.

Everything a request goes through over the network happens here too, in the
same code: :func:`railcosim.protocol.codec.encode_request`, the bytes copied as a socket
would, :meth:`railcosim.protocol.runtime.SolverRuntime.handle` (decode, version, ids,
state machine, dispatch, error replies), then :func:`railcosim.protocol.codec.decode_reply`
and :func:`railcosim.protocol.errors.remote_error`. Only the sockets are missing, so a
master tested against LocalEndpoints behaves the same against servers.

``send`` runs the request at once and keeps the reply; ``receive`` returns it.
The session token of a configure is taken at ``send`` (the reply exists then),
so even a request sent before the configure's reply is received carries it.
The runtime takes ``shutdown`` from this endpoint at any time: whoever holds
an in-process solver owns it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .codec import REPLY_LIMITS, Limits, WireReply, decode_reply, encode_request
from .endpoint import Reply
from .errors import remote_error
from .ops import EndpointMethods, protocol_failure
from .runtime import SolverRuntime
from .solver import Solver

__all__ = ["LocalEndpoint"]

_PEER = b"local"


def _as_wire(frames: list[Any]) -> list[bytes]:
    # A socket delivers its own copy of every frame: no aliasing between caller and solver.
    return [bytes(memoryview(f)) for f in frames]


class LocalEndpoint(EndpointMethods):
    """:class:`railcosim.protocol.endpoint.Endpoint` for a :class:`Solver` in this process."""

    def __init__(self, solver: Solver, name: str = "local", *, limits: Limits | None = None):
        self.name = name
        self.address = f"local:{type(solver).__name__}"
        self.macro_step: int | None = None
        # Nothing else can connect to an in-process runtime: no idle timeout needed, and
        # the one caller may stop it.
        self.runtime = SolverRuntime(solver, limits=limits, idle_timeout=math.inf,
                                     allow_remote_shutdown=True)
        self._next_id = 1
        self._replies: dict[int, tuple[str, list[bytes]]] = {}
        self._closed = False

    def send(self, op: str, args: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> int:
        if self._closed:
            raise protocol_failure(
                op,
                "endpoint is closed",
                server=self.name,
                endpoint=self.address,
                macro_step=self.macro_step,
            )
        rid = self._next_id
        self._next_id += 1
        request = _as_wire(encode_request(rid, op, args, arrays, pack=self.pack_arrays,
                                          session=self.session_token))
        outcome = self.runtime.handle(request, _PEER)
        reply = _as_wire(outcome.frames)
        self._replies[rid] = (op, reply)
        if op == "configure" and outcome.ok:
            self._note_session(op, self._decode(op, reply).session)
        if outcome.shutdown:
            self._closed = True
        return rid

    def send_frames(self, frames: list[Any]) -> list[bytes]:
        """Hand raw request frames to the runtime and return the raw reply (tests)."""
        return _as_wire(self.runtime.handle(_as_wire(frames), _PEER).frames)

    def receive(self, request_id: int, timeout: float | None = None) -> Reply:
        try:
            op, frames = self._replies.pop(request_id)
        except KeyError:
            raise LookupError(f"no request {request_id} pending on {self.address}") from None
        msg = self._decode(op, frames)
        if not msg.ok:
            raise remote_error(
                msg.error,
                server=self.name,
                endpoint=self.address,
                op=op,
                macro_step=self.macro_step,
            )
        return Reply(op=op, id=request_id, result=msg.result, arrays=msg.arrays)

    def _decode(self, op: str, frames: list[bytes]) -> WireReply:
        try:
            return decode_reply(frames, REPLY_LIMITS)
        except Exception as exc:
            raise protocol_failure(
                op,
                f"undecodable reply: {exc}",
                server=self.name,
                endpoint=self.address,
                macro_step=self.macro_step,
            ) from exc

    def shutdown(self) -> None:
        self.call("shutdown")
        self.close()

    def close(self) -> None:
        self._closed = True
        self._replies.clear()
