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

    def _advance_impl(self, ms: MacroStep) -> None:
        roles = self.order_of_roles
        inputs = {r: ms.inputs(r) for r in roles}  # all built before anyone steps
        pending = {r: ms.send(r, inputs[r]) for r in roles}
        ms.gather(pending)
