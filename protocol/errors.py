"""Typed errors: codes on the wire, two exception families in Python.

On the wire an error is a reply ``{"ok": false, "error": {"code", "name",
"message", "details"}}`` (PROTOCOL.md §7). Code ranges:

=========  ==========================================================
100-199    decode / protocol (malformed frames, header, limits, op)
200-299    version (handshake)
300-399    state (operation not allowed in the current state, tags)
400-499    invalid argument (parameters, shapes, non-finite, capability)
500-599    solver failure (Newton failure, divergence, tolerance)
900-999    internal (a bug in the server; the traceback is in details)
=========  ==========================================================

Inside a solver process, physics code raises :class:`InvalidArgument` or
:class:`SolverFailure` (or a subclass); the server runtime turns them into
error replies and never dies of them. On the master side every failure re-raises
as one of two families, both :class:`CosimError`:

* :class:`SetupError`: anything that fails before the first macro step
  (hello, configure, initialize, capability mismatch, unreachable server);
* :class:`RunError`: anything that fails during the macro-step loop
  (step, save, restore, outputs, finalize, a server lost or too slow).

Each carries the server's name, its endpoint, the op and the macro step, so
the message alone says where it happened. This module imports no ZeroMQ.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any

from .logsafe import printable

__all__ = [
    "CapabilityMismatch",
    "CosimError",
    "DeadlineExceeded",
    "Divergence",
    "ErrorCode",
    "Interrupted",
    "InvalidArgument",
    "RemoteError",
    "RunError",
    "ServerLost",
    "SetupError",
    "SolverError",
    "SolverFailure",
    "StateError",
]


class ErrorCode(IntEnum):
    """Wire error codes (PROTOCOL.md §7). Never renumber; only add."""

    MALFORMED = 100  # frames or msgpack that cannot be decoded
    BAD_HEADER = 101  # header decoded but not a valid header map
    BAD_ARRAYS = 102  # array frames disagree with their descriptors
    TOO_LARGE = 103  # message over the advertised size limit
    UNKNOWN_OP = 104
    STALE_ID = 105  # request id not greater than the last one answered
    VERSION = 200
    WRONG_STATE = 300
    UNKNOWN_TAG = 301
    BUSY = 302  # another master holds the session
    INVALID_ARGUMENT = 400
    BAD_SHAPE = 401
    NON_FINITE = 402
    UNSUPPORTED = 403  # coupling type / role / input order / rollback not declared
    SOLVER_FAILURE = 500
    DIVERGENCE = 501
    NO_CONVERGENCE = 502
    INTERRUPTED = 503  # 1.3: the server was told to stop during the op; it exits after the reply
    INTERNAL = 900

    @property
    def family(self) -> str:
        """'decode', 'version', 'state', 'argument', 'solver' or 'internal'."""
        return {1: "decode", 2: "version", 3: "state", 4: "argument", 5: "solver"}.get(
            self.value // 100, "internal"
        )


# --- raised by solver (physics) code, inside a server process ----------------


class SolverError(Exception):
    """Base of the errors a Solver may raise; the runtime replies with ``code``."""

    code: ErrorCode = ErrorCode.SOLVER_FAILURE

    def __init__(self, message: str, **details: Any):
        super().__init__(message)
        self.message = message
        self.details = details

    def to_wire(self) -> dict[str, Any]:
        return {
            "code": int(self.code),
            "name": self.code.name,
            "message": self.message,
            "details": self.details,
        }


class InvalidArgument(SolverError):  # noqa: N818 (public contract name)
    """A parameter or input is wrong. ``field`` names it (dotted path)."""

    code = ErrorCode.INVALID_ARGUMENT

    def __init__(self, field: str, message: str, **details: Any):
        super().__init__(f"{field}: {message}", field=field, **details)
        self.field = field


class BadShape(InvalidArgument):
    code = ErrorCode.BAD_SHAPE


class NonFinite(InvalidArgument):
    code = ErrorCode.NON_FINITE


class Unsupported(InvalidArgument):
    """A coupling type, role, input order or rollback the solver did not declare."""

    code = ErrorCode.UNSUPPORTED


class StateError(SolverError):
    code = ErrorCode.WRONG_STATE


class UnknownTag(StateError):  # noqa: N818 (public contract name)
    code = ErrorCode.UNKNOWN_TAG


class SolverFailure(SolverError):  # noqa: N818 (public contract name)
    """The solver could not advance; the state is left as before the step."""

    code = ErrorCode.SOLVER_FAILURE

    def __init__(self, message: str, *, t: float | None = None, **details: Any):
        if t is not None:
            message = f"{message} (at t = {t:.9g} s)"
            details["t"] = t
        super().__init__(message, **details)


class Divergence(SolverFailure):
    code = ErrorCode.DIVERGENCE


class NoConvergence(SolverFailure):
    code = ErrorCode.NO_CONVERGENCE


class Interrupted(SolverFailure):
    """The server process was told to stop (SIGTERM, SIGINT) while the solver worked:
    raised by :meth:`railcosim.protocol.solver.Solver.check_interrupted`, answered, and then
    the server exits (PROTOCOL.md §5.9). The solver's state does not matter any more."""

    code = ErrorCode.INTERRUPTED


# --- raised on the master side ------------------------------------------------


class CosimError(Exception):
    """Base of every error the master raises about a solver.

    ``server`` is the solver's role name (e.g. "vehicle"), ``endpoint`` its
    address, ``op`` the operation, ``macro_step`` the step index (None before
    the loop).
    """

    def __init__(
        self,
        message: str,
        *,
        server: str | None = None,
        endpoint: str | None = None,
        op: str | None = None,
        macro_step: int | None = None,
        code: int | None = None,
        details: dict[str, Any] | None = None,
    ):
        self.message = message
        self.server = server
        self.endpoint = endpoint
        self.op = op
        self.macro_step = macro_step
        self.code = code
        self.details = details or {}
        super().__init__(self._render())

    def _render(self) -> str:
        where = []
        if self.server is not None:
            where.append(f"server {self.server!r}")
        if self.endpoint is not None:
            where.append(f"at {self.endpoint}")
        if self.op is not None:
            where.append(f"op {self.op!r}")
        if self.macro_step is not None:
            where.append(f"macro step {self.macro_step}")
        prefix = ", ".join(where)
        code = ""
        if self.code is not None:
            try:
                code = f" [{ErrorCode(self.code).name} {self.code}]"
            except ValueError:
                code = f" [code {self.code}]"
        return f"{prefix}:{code} {self.message}" if prefix else f"{self.message}{code}"

    def with_context(self, **context: Any) -> CosimError:
        """A copy with more context filled in (e.g. the macro step)."""
        kw: dict[str, Any] = {
            "server": self.server,
            "endpoint": self.endpoint,
            "op": self.op,
            "macro_step": self.macro_step,
            "code": self.code,
            "details": self.details,
        }
        kw.update({k: v for k, v in context.items() if v is not None})
        return type(self)(self.message, **kw)


class SetupError(CosimError):
    """Failure before the macro-step loop: handshake, validate, configure, initialize."""


class RunError(CosimError):
    """Failure during the macro-step loop."""


class CapabilityMismatch(SetupError):  # noqa: N818 (public contract name)
    """Two solvers, or a solver and the scenario, cannot be coupled as asked."""


class RemoteError(CosimError):
    """Mixin marker: the server replied with an error (code + message + details)."""


class RemoteSetupError(SetupError, RemoteError):
    pass


class RemoteRunError(RunError, RemoteError):
    pass


class ServerLost(RunError):  # noqa: N818 (public contract name)
    """The server's process died or its link went down (socket monitor / heartbeat)."""


class DeadlineExceeded(RunError):  # noqa: N818 (public contract name)
    """No reply within the per-call deadline."""


class ServerUnreachable(SetupError):  # noqa: N818 (public contract name)
    """No reply to the handshake: down, wrong address, or CURVE authentication failed."""


SETUP_OPS = frozenset({"hello", "validate", "configure", "initialize"})

#: Characters of a server's error message kept in the master's exception (the messages that
#: list every known key of a large model run to a few hundred).
REMOTE_MESSAGE_LIMIT = 2000


def remote_error(
    wire: dict[str, Any], *, server: str, endpoint: str, op: str, macro_step: int | None
) -> CosimError:
    """The master-side exception for an error reply ``wire`` to ``op``.

    The message is the server's text, and the master logs and prints it: it is made one
    printable line of bounded length (:func:`railcosim.protocol.logsafe.printable`) like
    everything else a peer sends.
    """
    cls: type[CosimError] = RemoteSetupError if op in SETUP_OPS else RemoteRunError
    return cls(
        printable(str(wire.get("message", "")), REMOTE_MESSAGE_LIMIT),
        server=server,
        endpoint=endpoint,
        op=op,
        macro_step=macro_step,
        code=int(wire.get("code", ErrorCode.INTERNAL)),
        details=dict(wire.get("details") or {}),
    )
