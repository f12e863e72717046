"""Jacobi (parallel) scheme, paper §3-4 (Fig. 6, dashed).

Both solvers get inputs built from outputs up to t_n only, both requests are
sent before either reply is awaited, and the replies are gathered under one
deadline — so the solver processes compute at the same time.
"""

from __future__ import annotations

from ..macro_step import MacroStep
from .base import Scheme

__all__ = ["Jacobi"]


class Jacobi(Scheme):
    NAME = "jacobi"
    PARALLEL = True

    def __init__(self, first: str = "upper"):
        super().__init__(first)
        self._last_wall: dict[str, float] = {}

    @property
    def send_order(self) -> tuple[str, ...]:
        """The solver that took longest last step first (the configured order until then):
        its request leaves, and its server wakes, while the others' are being sent, so
        the longest job starts earliest. The results do not depend on it: every input is
        built before the first request leaves."""
        roles = self.order_of_roles
        if len(self._last_wall) < len(roles):
            return roles
        return tuple(sorted(roles, key=lambda r: -self._last_wall[r]))  # stable on ties

    def _advance_impl(self, ms: MacroStep) -> None:
        roles = self.send_order
        inputs = {r: ms.inputs(r) for r in roles}  # all built before anyone steps
        pending = {r: ms.send(r, inputs[r]) for r in roles}
        for role, reply in ms.gather(pending).items():
            self._last_wall[role] = reply.stats.wall_time
