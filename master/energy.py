"""Interface energy residual monitor.

The coupling element transmits power P = sum f * v (f the ballast force on
the lower subsystem, positive downward; v the ground velocity, positive
upward). Each side sees its own version (:attr:`CouplingType.POWER`):

* upper: its own ballast force times the ground velocity it *received*;
* lower: the force it received (X-T) or computed itself (X-X) times its own
  ground velocity.

Monolithically both are the same function of time. The monitor integrates
each over the macro steps with the trapezoidal rule on the step's end
points — at t_n the value of the step's input polynomial at t_n and the
outputs at t_n, at t_{n+1} the polynomial at t_{n+1} and the new outputs —

    W_side(t_N) = sum_n H/2 * (P_side(t_n+) + P_side(t_{n+1}-))

and reports the residual R = W_upper - W_lower (J), the energy created or
destroyed by the coupling. R -> 0 as H -> 0 at the rate of the coupling
error (measured in tests/master/test_energy_residual.py).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from railcosim.protocol.solver import COUPLING_ROLES

from .couplings import CouplingType

__all__ = ["EnergyMonitor"]


class EnergyMonitor:
    def __init__(self, coupling: CouplingType):
        self.coupling = coupling
        self.work = dict.fromkeys(COUPLING_ROLES, 0.0)

    @property
    def residual(self) -> float:
        return self.work["upper"] - self.work["lower"]

    def update(
        self,
        t: float,
        H: float,
        inputs: Mapping[str, Mapping[str, np.ndarray]],
        outputs_start: Mapping[str, Mapping[str, np.ndarray]],
        outputs_end: Mapping[str, Mapping[str, np.ndarray]],
    ) -> dict[str, float]:
        """Add macro step [t, t+H]; returns the step's powers and the running works."""
        rec: dict[str, float] = {}
        for role in COUPLING_ROLES:
            # sample_nodes puts the first sample at t and, for order >= 1, the
            # last at t+H; order 0 holds its one sample over the step.
            at_start = {v: s[0] for v, s in inputs[role].items()}
            at_end = {v: s[-1] for v, s in inputs[role].items()}
            p0 = self.coupling.interface_power(role, at_start, outputs_start[role])
            p1 = self.coupling.interface_power(role, at_end, outputs_end[role])
            self.work[role] += 0.5 * H * (p0 + p1)
            rec[f"power_{role}"] = p1
            rec[f"work_{role}"] = self.work[role]
        rec["residual"] = self.residual
        return rec
