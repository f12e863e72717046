"""What one macro step exchanged, and the in-memory record of a whole run."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from railcosim.protocol.endpoint import StepStats

__all__ = ["STAT_FIELDS", "RunRecord", "StepRecord"]

#: Step statistics every solver reports (protocol wire format), recorded per step.
STAT_FIELDS = ("microsteps", "iterations", "wall_time", "wall_start", "wall_end")


@dataclass(frozen=True)
class StepRecord:
    """Macro step ``n`` over [t, t+H]: inputs sent, outputs at t+H, statistics, monitor."""

    n: int
    t: float
    H: float
    inputs: Mapping[str, Mapping[str, np.ndarray]]  # role -> var -> (order+1, *shape)
    outputs: Mapping[str, Mapping[str, np.ndarray]]  # role -> var -> array at t+H
    stats: Mapping[str, StepStats]
    passes: int
    monitor: Mapping[str, float]
    master_wall_time: float
    #: Relative residual of the coupling iteration's last pass (NaN: explicit coupling).
    coupling_residual: float = float("nan")

    @property
    def t_next(self) -> float:
        return self.t + self.H


@dataclass
class RunRecord:
    """Every exchanged variable and statistic of a run, kept in memory.

    ``outputs[role][var]`` has shape (n_done + 1, *shape) on :attr:`times`
    (t0 first); ``inputs[role][var]`` (n_done, order+1, *shape); stats and
    monitor values (n_done,), at the end of each step.
    """

    t0: float
    initial: Mapping[str, Mapping[str, np.ndarray]]
    steps: list[StepRecord] = field(default_factory=list)

    def append(self, rec: StepRecord) -> None:
        self.steps.append(rec)

    @property
    def n_done(self) -> int:
        return len(self.steps)

    @property
    def times(self) -> np.ndarray:
        return np.array([self.t0] + [s.t_next for s in self.steps])

    def output(self, role: str, var: str) -> np.ndarray:
        first = np.asarray(self.initial[role][var])
        return np.stack([first] + [np.asarray(s.outputs[role][var]) for s in self.steps])

    def input(self, role: str, var: str) -> np.ndarray:
        return np.stack([np.asarray(s.inputs[role][var]) for s in self.steps])

    def stat(self, role: str, name: str) -> np.ndarray:
        vals: list[Any] = []
        for s in self.steps:
            st = s.stats[role]
            vals.append(getattr(st, name) if name in STAT_FIELDS else st.extra.get(name))
        return np.array(vals, dtype=float)

    def monitor(self, name: str) -> np.ndarray:
        return np.array([s.monitor[name] for s in self.steps], dtype=float)

    @property
    def passes(self) -> np.ndarray:
        return np.array([s.passes for s in self.steps], dtype=int)
