"""The op catalogue as methods: what every Endpoint implementation shares.

:class:`EndpointMethods` builds the arguments of each op (PROTOCOL.md §5)
and calls ``self.send`` / ``self.receive``; an Endpoint implementation
(:class:`~railcosim.protocol.client.SolverClient`, :class:`~railcosim.protocol.local.LocalEndpoint`)
only provides transport: ``send``, ``receive``, ``close``. The transport also
keeps the session token (:attr:`EndpointMethods.session_token`): it takes it
from the header of every successful configure reply, whoever sent that
configure (a master may ``send`` any op itself), and puts it in the header of
every request after it, so no caller handles it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .codec import CHECKPOINT_MINOR, PACKED_MINOR, PROTOCOL_VERSION, VALIDATE_MINOR
from .endpoint import Reply
from .errors import SETUP_OPS, CosimError, ErrorCode, RunError, SetupError
from .signals import MAX_ORDER
from .solver import CouplingSpec

__all__ = ["EndpointMethods", "step_args"]


def step_args(t: float, H: float, inputs: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """``step`` arguments; the order is read from the inputs' first axis (order + 1 samples)."""
    orders = {int(np.shape(a)[0]) - 1 for a in inputs.values() if np.ndim(a) >= 1}
    if len(orders) > 1:
        raise ValueError(f"all inputs of one step must have the same order, got {sorted(orders)}")
    order = orders.pop() if orders else 0
    if not 0 <= order <= MAX_ORDER:
        raise ValueError(f"input order must be 0..{MAX_ORDER}, got {order}")
    return {"t": float(t), "H": float(H), "order": order}


def protocol_failure(op: str, message: str, **context: Any) -> CosimError:
    """A master-side error for a reply that breaks the protocol (family from the op)."""
    cls: type[CosimError] = SetupError if op in SETUP_OPS else RunError
    return cls(message, op=op, **context)


class EndpointMethods:
    """hello/configure/.../shutdown on top of ``send`` and ``receive``.

    After :meth:`hello`, :attr:`server_hello` holds the server's hello result
    (protocol, capabilities, limits, state).
    """

    name: str
    address: str
    macro_step: int | None
    server_hello: Mapping[str, Any] | None = None
    #: Whether requests may carry packed arrays: set by :meth:`hello` (the server's minor).
    pack_arrays: bool = False
    #: Whether the server takes ``validate``: set by :meth:`hello` (negotiated minor >= 2).
    validates: bool = False
    #: Whether the server takes ``export`` / ``import``: set by :meth:`hello` (negotiated
    #: minor >= 4 and ``capabilities.checkpoint``).
    checkpoints: bool = False
    #: The token of the session this endpoint's last configure started (protocol 1.3), sent
    #: with every later request; None before, and with a server that issues none. A secret:
    #: never logged, never in a Reply.
    session_token: str | None = None
    client_name = "railcosim-master"

    # Provided by the transport class.
    def send(self, op: str, args: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> int:
        raise NotImplementedError

    def receive(self, request_id: int, timeout: float | None = None) -> Reply:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _note_session(self, op: str, token: str | None) -> None:
        """A successful configure started a new session: its token (None from a server
        older than 1.3) replaces the last one."""
        if op == "configure":
            self.session_token = token

    def call(
        self,
        op: str,
        args: Mapping[str, Any] | None = None,
        arrays: Mapping[str, np.ndarray] | None = None,
        timeout: float | None = None,
    ) -> Reply:
        """Send ``op`` and wait for its reply."""
        return self.receive(self.send(op, args or {}, arrays or {}), timeout)

    def hello(self) -> Reply:
        reply = self.call("hello", {"protocol": list(PROTOCOL_VERSION), "client": self.client_name})
        theirs = reply.result.get("protocol")
        if not (
            isinstance(theirs, list) and len(theirs) == 2
            and all(type(x) is int and x >= 0 for x in theirs)
            and theirs[0] == PROTOCOL_VERSION[0]
        ):
            raise protocol_failure(
                "hello",
                f"server answered hello with protocol {theirs!r}; this master speaks "
                f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}",
                server=self.name,
                endpoint=self.address,
            )
        self.server_hello = dict(reply.result)
        # Packed arrays (1.1) only to a server that negotiated them (PROTOCOL.md §4.1).
        self.pack_arrays = theirs[1] >= PACKED_MINOR
        self.validates = theirs[1] >= VALIDATE_MINOR
        caps = reply.result.get("capabilities")
        self.checkpoints = theirs[1] >= CHECKPOINT_MINOR and isinstance(caps, Mapping) and (
            caps.get("checkpoint") is True)
        return reply

    def validate(self, model: Mapping[str, Any], coupling: CouplingSpec | None = None) -> Reply:
        """What ``configure(model, coupling)`` would answer, without configuring (PROTOCOL.md
        §5.10): a scenario's model is checked before any session starts, also on a server
        another master is using.

        Sent only to a server whose hello negotiated 1.2 or later: to an older one (or before
        hello) nothing is sent and a :class:`SetupError` is raised with ``code`` UNKNOWN_OP,
        what such a server would have answered, so a caller handles "no pre-check available"
        once: ``code`` UNKNOWN_OP, or UNSUPPORTED with ``details.field == "validate"`` from a
        solver that implements no validation.
        """
        if not self.validates:
            proto = (self.server_hello or {}).get("protocol")
            why = "before hello" if proto is None else f"to a server that negotiated {proto}"
            raise SetupError(
                f"validate not sent {why}: it needs protocol "
                f"{PROTOCOL_VERSION[0]}.{VALIDATE_MINOR} or later",
                server=self.name,
                endpoint=self.address,
                op="validate",
                code=ErrorCode.UNKNOWN_OP,
            )
        args: dict[str, Any] = {"model": dict(model)}
        if coupling is not None:
            args["coupling"] = coupling.to_wire()
        return self.call("validate", args)

    def configure(self, model: Mapping[str, Any], coupling: CouplingSpec) -> Reply:
        return self.call("configure", {"model": dict(model), "coupling": coupling.to_wire()})

    def initialize(self, t0: float) -> Reply:
        return self.call("initialize", {"t0": float(t0)})

    def step(self, t: float, H: float, inputs: Mapping[str, np.ndarray]) -> Reply:
        return self.call("step", step_args(t, H, inputs), inputs)

    def send_step(self, t: float, H: float, inputs: Mapping[str, np.ndarray]) -> int:
        """Send a ``step`` without waiting (Jacobi: send to all, then ``gather``)."""
        return self.send("step", step_args(t, H, inputs), inputs)

    def save(self, tag: str) -> Reply:
        return self.call("save", {"tag": tag})

    def restore(self, tag: str) -> Reply:
        return self.call("restore", {"tag": tag})

    def export_state(self, tag: str) -> Reply:
        """The state saved under ``tag`` (PROTOCOL.md §5.11): ``result["state"]`` (a map) and
        the reply's arrays. Sent only to a server that negotiated 1.4 and declares
        ``checkpoint``; otherwise a :class:`RunError` with ``code`` UNSUPPORTED is raised
        here, what such a server answers."""
        self._require_checkpoints("export")
        return self.call("export", {"tag": tag})

    def import_state(self, tag: str, state: Mapping[str, Any],
                     arrays: Mapping[str, np.ndarray]) -> Reply:
        """Store an exported state under ``tag`` (PROTOCOL.md §5.11); ``restore(tag)`` then
        puts it back. The same condition as :meth:`export_state`."""
        self._require_checkpoints("import")
        return self.call("import", {"tag": tag, "state": dict(state)}, arrays)

    def _require_checkpoints(self, op: str) -> None:
        if self.checkpoints:
            return
        proto = (self.server_hello or {}).get("protocol")
        why = ("before hello" if proto is None else
               f"to a server that negotiated {proto} and declares checkpoint = "
               f"{((self.server_hello or {}).get('capabilities') or {}).get('checkpoint')!r}")
        raise RunError(
            f"{op} not sent {why}: it needs protocol {PROTOCOL_VERSION[0]}.{CHECKPOINT_MINOR} "
            "and the capability checkpoint",
            server=self.name, endpoint=self.address, op=op, code=ErrorCode.UNSUPPORTED,
            macro_step=self.macro_step,
        )

    def outputs(self) -> Reply:
        return self.call("outputs")

    def finalize(self) -> Reply:
        return self.call("finalize")

    def ping(self) -> Reply:
        return self.call("ping")

    def shutdown(self) -> None:
        self.call("shutdown")
        self.close()
