"""Gauss-Seidel (sequential) scheme, paper §3-4 (Fig. 6, dotted).

The ``first`` solver (default "upper" = vehicle, as in the paper) steps with
inputs extrapolated from outputs up to t_n; its outputs at t_{n+1} are then
published, so the second solver's inputs interpolate between t_n and t_{n+1}.
"""

from __future__ import annotations

from ..macro_step import MacroStep
from .base import Scheme

__all__ = ["GaussSeidel"]


class GaussSeidel(Scheme):
    NAME = "gauss-seidel"
    PARALLEL = False

    def _advance_impl(self, ms: MacroStep) -> None:
        for role in self.order_of_roles:
            reply = ms.step(role, ms.inputs(role))
            ms.publish(role, reply)  # the next solver interpolates with it
