"""One macro step as a scheme sees it: inputs from the history, send, receive, publish.

A scheme (:mod:`railcosim.master.schemes`) only decides *in which order* solvers step
and *which outputs* each one's inputs are built from; this object does the
rest: builds the input samples with the extrapolation, talks to the
endpoints (the only way the master reaches a solver), validates replies and
keeps what was exchanged for the record.

Overlap. ``idle`` is work the master has left over from the previous macro
step (its record, energy monitor, results file, alarm: see
:class:`railcosim.master.cosimulation.Cosimulation`). It runs once, just before this
step first waits for a reply, i.e. after the first request of the step is
sent: the master does it while the solvers compute instead of keeping them
waiting for it.

Non-matching points. With a :class:`~railcosim.master.mappings.CouplingMap` (the lower
solver declared coupling points of its own) every input is built from the history on
its producer's points, as always, then mapped onto the receiver's points
(:meth:`MacroStep.inputs`): the mapping is linear, so mapping the k+1 samples is mapping
the polynomial. :attr:`MacroStep.inputs_sent` holds what each solver received, on its own
points (the record, the energy monitor); :attr:`MacroStep.inputs_built` the same samples
on the producer's points, before the mapping (the coupling iteration compares them with
the producer's outputs). Without a mapping the two are the same arrays.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping

import numpy as np
from railcosim.protocol.client import gather as client_gather
from railcosim.protocol.endpoint import Endpoint, Reply
from railcosim.protocol.errors import CosimError, RunError

from .couplings import CouplingType
from .extrapolation import Extrapolation
from .history import OutputHistory
from .mappings import CouplingMap

__all__ = ["MacroStep", "gather"]

log = logging.getLogger(__name__)


def gather(endpoints: Mapping[str, Endpoint], pending: Mapping[str, int]) -> dict[str, Reply]:
    """Replies to several pending requests, waited for under one deadline.

    :func:`railcosim.protocol.client.gather` polls every socket endpoint at once and
    receives other endpoints (LocalEndpoint, fakes) one after the other.
    """
    roles = list(pending)
    got = client_gather([(endpoints[r], pending[r]) for r in roles])
    return dict(zip(roles, got, strict=True))


class MacroStep:
    """Macro step ``n`` over [t, t+H]; see module doc."""

    def __init__(
        self,
        *,
        n: int,
        t: float,
        H: float,
        order: int,
        coupling: CouplingType,
        extrapolation: Extrapolation,
        history: OutputHistory,
        endpoints: Mapping[str, Endpoint],
        n_points: Mapping[str, int],
        idle: Callable[[], None] | None = None,
        mapping: CouplingMap | None = None,
    ):
        self.n = n
        self.t = t
        self.H = H
        self.t_next = t + H
        self.order = order
        self.coupling = coupling
        self.extrapolation = extrapolation
        self.history = history
        self.endpoints = endpoints
        self.n_points = n_points  # role -> its number of coupling points
        self.idle = idle
        self.mapping = mapping
        self.inputs_sent: dict[str, dict[str, np.ndarray]] = {}
        self.inputs_built: dict[str, dict[str, np.ndarray]] = {}
        self.replies: dict[str, Reply] = {}

    # ---- building blocks for schemes ---------------------------------------------

    def inputs(self, role: str) -> dict[str, np.ndarray]:
        """Input samples (order+1, *shape) of ``role`` from the history (+ provisional),
        on ``role``'s points (module doc)."""
        built = {}
        for var, source in self.coupling.sources(role).items():
            times, values = self.history.points(source, var)
            built[var] = self.extrapolation.samples(times, values, self.t, self.H)
        self.inputs_built[role] = built
        if self.mapping is None:
            return dict(built)
        return {var: self.mapping.apply(source, var, built[var], axis=1)
                for var, source in self.coupling.sources(role).items()}

    def send(self, role: str, inputs: Mapping[str, np.ndarray]) -> int:
        self.inputs_sent[role] = dict(inputs)
        ep = self.endpoints[role]
        ep.macro_step = self.n
        args = {"t": self.t, "H": self.H, "order": self.order}
        return ep.send("step", args, inputs)

    def receive(self, role: str, request_id: int) -> Reply:
        self.run_idle()
        return self.accept(role, self.endpoints[role].receive(request_id))

    def step(self, role: str, inputs: Mapping[str, np.ndarray]) -> Reply:
        """Send and wait: one solver advances [t, t+H]."""
        return self.receive(role, self.send(role, inputs))

    def gather(self, pending: Mapping[str, int]) -> dict[str, Reply]:
        """Wait for several solvers at once (Jacobi)."""
        self.run_idle()
        got = gather(self.endpoints, pending)
        return {r: self.accept(r, rep) for r, rep in got.items()}

    def run_idle(self) -> None:
        """Do the left-over work (module doc) now, if it is not done yet."""
        task, self.idle = self.idle, None
        if task is not None:
            task()

    def publish(self, role: str, reply: Reply) -> None:
        """Make ``role``'s outputs at t+H available to the inputs built next."""
        self.history.set_provisional(role, self.t_next, reply.arrays)

    # ---- validation ---------------------------------------------------------------

    def accept(self, role: str, reply: Reply) -> Reply:
        """Check a step reply (time, outputs present and shaped) and keep it."""
        ep = self.endpoints[role]
        t_reply = reply.result.get("t") if isinstance(reply.result, Mapping) else None
        problem = None
        if not isinstance(t_reply, int | float) or not math.isclose(
            float(t_reply), self.t_next, rel_tol=1e-9, abs_tol=1e-12
        ):
            problem = f"step reply says t = {t_reply!r}, expected {self.t_next!r}"
        else:
            problem = self.coupling.check_outputs(role, reply.arrays, self.n_points[role])
        if problem is not None:
            raise RunError(
                f"protocol violation: {problem}",
                server=ep.name,
                endpoint=ep.address,
                op="step",
                macro_step=self.n,
            )
        self.replies[role] = reply
        return reply


def with_step_context(exc: CosimError, n: int) -> CosimError:
    """``exc`` with the macro step filled in if the endpoint did not."""
    return exc if exc.macro_step is not None else exc.with_context(macro_step=n)
