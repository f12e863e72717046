"""The master's view of one solver: the :class:`Endpoint` interface.

The master reaches every solver through an object of this shape and nothing
else. Two implementations exist:

* :class:`railcosim.protocol.client.SolverClient` — a solver server over ZeroMQ
  (DEALER to the server's ROUTER), with deadlines, heartbeats and a socket
  monitor;
* :class:`railcosim.protocol.local.LocalEndpoint` — a :class:`~railcosim.protocol.solver.Solver`
  in this process, through the same runtime dispatch and codec (tests,
  monolithic comparisons, no sockets).

Every method either returns a :class:`Reply` or raises a
:class:`~railcosim.protocol.errors.CosimError` (``SetupError`` for hello/validate/
configure/initialize, ``RunError`` afterwards) naming the server, endpoint, op and the
current :attr:`Endpoint.macro_step`.

``step`` and every other op are also available split in two (``send`` then
``receive``) so that a Jacobi scheme can have several solvers working at the
same time; :func:`railcosim.protocol.client.gather` waits for several pending replies
under one deadline.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .solver import CouplingSpec

__all__ = ["Endpoint", "Reply", "StepStats"]


@dataclass(frozen=True)
class StepStats:
    """Statistics of one macro step as reported by the solver.

    ``wall_start``/``wall_end`` are the server's ``time.time()`` at the start
    and end of the solver's work (used to show Jacobi steps overlap).
    """

    microsteps: int = 0
    iterations: int = 0
    wall_time: float = 0.0
    wall_start: float = 0.0
    wall_end: float = 0.0
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_wire(cls, d: Mapping[str, Any] | None) -> StepStats:
        d = dict(d or {})
        known = {k: d.pop(k) for k in ("microsteps", "iterations", "wall_time",
                                       "wall_start", "wall_end") if k in d}
        return cls(**known, extra=d)


@dataclass(frozen=True)
class Reply:
    """A successful reply: ``result`` (msgpack map) and ``arrays`` (name -> ndarray).

    For ``initialize``, ``step`` and ``outputs`` the arrays are the solver's
    outputs at ``result["t"]``; for ``step`` ``result["stats"]`` holds the
    :class:`StepStats` fields.
    """

    op: str
    id: int
    result: Mapping[str, Any]
    arrays: Mapping[str, np.ndarray]

    @functools.cached_property
    def stats(self) -> StepStats:
        # Read for every step reply (solver times, record): parsed once per reply.
        return StepStats.from_wire(self.result.get("stats"))


@runtime_checkable
class Endpoint(Protocol):
    """One solver as the master sees it."""

    #: Role name the master gave this solver ("vehicle", "soil", "mass1", ...).
    name: str
    #: Where it is ("tcp://host:5601", "local:OscillatorSolver", ...).
    address: str
    #: Index of the macro step in progress, for error messages (None before the loop).
    macro_step: int | None

    def hello(self) -> Reply: ...

    def validate(self, model: Mapping[str, Any], coupling: CouplingSpec | None = None) -> Reply:
        """What configure would answer, changing nothing (protocol 1.2; PROTOCOL.md §5.10)."""
        ...

    def configure(self, model: Mapping[str, Any], coupling: CouplingSpec) -> Reply: ...

    def initialize(self, t0: float) -> Reply: ...

    def step(self, t: float, H: float, inputs: Mapping[str, np.ndarray]) -> Reply:
        """Advance [t, t+H]; ``inputs[name]`` has shape (order+1, *variable_shape)."""
        ...

    def save(self, tag: str) -> Reply: ...

    def restore(self, tag: str) -> Reply: ...

    def outputs(self) -> Reply: ...

    def finalize(self) -> Reply: ...

    def ping(self) -> Reply: ...

    def shutdown(self) -> None: ...

    def send(self, op: str, args: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> int:
        """Send a request without waiting; returns its id."""
        ...

    def receive(self, request_id: int, timeout: float | None = None) -> Reply:
        """Wait for the reply to ``request_id`` (deadline: ``timeout`` or the op's default)."""
        ...

    def close(self) -> None: ...
