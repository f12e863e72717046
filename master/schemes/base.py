"""Co-simulation schemes: in which order solvers step within a macro step.

:meth:`Scheme.advance` does the bookkeeping (logging, timing, checking that
every role stepped exactly once and that its outputs are published);
:meth:`Scheme._advance_impl` is the scheme proper, written against
:class:`railcosim.master.macro_step.MacroStep` only — a scheme never sees a solver's
name or internals (STYLE).
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from typing import ClassVar

from railcosim.protocol.errors import RunError
from railcosim.protocol.solver import COUPLING_ROLES

from ..macro_step import MacroStep

__all__ = ["Scheme"]

log = logging.getLogger(__name__)


class Scheme(ABC):
    NAME: ClassVar[str]
    #: True if the solvers of one macro step may compute at the same time.
    PARALLEL: ClassVar[bool]

    def __init__(self, first: str = "upper"):
        if first not in COUPLING_ROLES:
            raise ValueError(f"first must be one of {list(COUPLING_ROLES)}, got {first!r}")
        self.first = first
        self.steps = 0
        self.wall_time = 0.0

    @property
    def order_of_roles(self) -> tuple[str, ...]:
        other = [r for r in COUPLING_ROLES if r != self.first]
        return (self.first, *other)

    @property
    def iterated_roles(self) -> tuple[str, ...]:
        """Roles whose outputs at t_{n+1} a coupling iteration iterates on
        (railcosim.master.iteration):
        those a solver reads before they are recomputed within a pass. Parallel schemes:
        every role; sequential: all but the first (which reads them from the last pass)."""
        roles = self.order_of_roles
        return roles if self.PARALLEL else roles[1:]

    def advance(self, ms: MacroStep) -> None:
        """Step every solver once over [ms.t, ms.t + ms.H]."""
        t0 = time.perf_counter()
        self._advance_impl(ms)
        missing = [r for r in COUPLING_ROLES if r not in ms.replies]
        if missing:  # a scheme bug, not a solver's: say so plainly
            raise RunError(
                f"scheme {self.NAME!r} did not step {missing}", op="step", macro_step=ms.n
            )
        for role in COUPLING_ROLES:
            ms.publish(role, ms.replies[role])
        self.steps += 1
        self.wall_time += time.perf_counter() - t0
        if log.isEnabledFor(logging.DEBUG):
            log.debug("macro step %d [%.9g, %.9g] done by %s", ms.n, ms.t, ms.t_next, self.NAME)

    @abstractmethod
    def _advance_impl(self, ms: MacroStep) -> None: ...
