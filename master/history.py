"""The output history the extrapolation draws on.

Per role, the last ``depth`` committed outputs on the macro grid (t_0 ... t_n)
and, while step n is in progress, *provisional* outputs at t_{n+1}: those of
a solver that has already stepped (Gauss-Seidel's first solver) or of the
previous pass of a repeated start-up step. Provisional points are used as the
newest node, so the input polynomial becomes an interpolation.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

import numpy as np
from railcosim.protocol.signals import MAX_ORDER

__all__ = ["OutputHistory"]


class OutputHistory:
    def __init__(self, roles: tuple[str, ...], depth: int = MAX_ORDER + 1):
        self._depth = depth
        self._committed: dict[str, deque[tuple[float, Mapping[str, np.ndarray]]]] = {
            r: deque(maxlen=depth) for r in roles
        }
        self._provisional: dict[str, tuple[float, Mapping[str, np.ndarray]]] = {}

    def commit(self, role: str, t: float, outputs: Mapping[str, np.ndarray]) -> None:
        """Append the outputs of ``role`` at macro time ``t`` (drops its provisional point)."""
        self._committed[role].append((t, outputs))
        self._provisional.pop(role, None)

    def set_provisional(self, role: str, t: float, outputs: Mapping[str, np.ndarray]) -> None:
        self._provisional[role] = (t, outputs)

    def clear_provisional(self) -> None:
        self._provisional.clear()

    def points(self, role: str, variable: str) -> tuple[list[float], list[np.ndarray]]:
        """Times and values of ``variable`` output by ``role``, oldest first."""
        pts = list(self._committed[role])
        if role in self._provisional:
            pts.append(self._provisional[role])
        return [t for t, _ in pts], [o[variable] for _, o in pts]

    def latest(self, role: str) -> tuple[float, Mapping[str, np.ndarray]]:
        """The newest committed (t, outputs) of ``role``."""
        return self._committed[role][-1]

    def state_dict(self) -> dict[str, list[tuple[float, dict[str, np.ndarray]]]]:
        """The committed points by role, oldest first (a checkpoint is taken between steps:
        nothing is provisional then)."""
        return {r: [(t, dict(o)) for t, o in d] for r, d in self._committed.items()}

    def load_state_dict(self, state: Mapping[str, list[tuple[float, Mapping[str, np.ndarray]]]]
                        ) -> None:
        if set(state) != set(self._committed):
            raise ValueError(f"history state for roles {sorted(state)}, this history has "
                             f"{sorted(self._committed)}")
        self._committed = {r: deque(((float(t), o) for t, o in pts), maxlen=self._depth)
                           for r, pts in state.items()}
        self._provisional.clear()

    def __len__(self) -> int:
        """Number of committed macro times (the same for every role)."""
        return min(len(d) for d in self._committed.values())
