"""What one macro step exchanged, and the record of a whole run: in memory, or streamed.

A :class:`RunRecord` that keeps its steps (``keep``, the default) holds every
:class:`StepRecord`: 4.3 KB per step of the two-mass oscillator, far more for the
railway model, so a long run's master grows without bound. A run that writes a
results file does not need that copy: the file holds every step, written while the
run goes (:mod:`railcosim.master.results`). With ``keep=False`` the record keeps only
what the run itself reads — the step count, the last step's monitor values (the energy
residual) and the totals of the summary (passes, the master's time) — and answers
:meth:`~RunRecord.output`, :meth:`~RunRecord.input`, :meth:`~RunRecord.stat`,
:meth:`~RunRecord.monitor`, :attr:`~RunRecord.passes` and :attr:`~RunRecord.times` from
the file once the run has closed it (``source``); :attr:`~RunRecord.steps` then stays
empty. The engine's other state is bounded already: the output history holds the last
k+1 points, the instability alarm its window, the coupling iteration its reuse window.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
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
    """Every exchanged variable and statistic of a run (module doc: kept or streamed).

    ``outputs[role][var]`` has shape (n_done + 1, *shape) on :attr:`times`
    (t0 first); ``inputs[role][var]`` (n_done, order+1, *shape); stats and
    monitor values (n_done,), at the end of each step. ``source``: the results file
    the steps are read back from when they are not kept.
    """

    t0: float
    initial: Mapping[str, Mapping[str, np.ndarray]]
    steps: list[StepRecord] = field(default_factory=list)
    keep: bool = True
    source: Path | None = None
    #: Totals over the steps, kept either way (the summary's).
    passes_total: int = 0
    passes_max: int = 0
    master_step_time: float = 0.0
    #: The last step's monitor values (power, work, energy residual).
    last_monitor: Mapping[str, float] = field(default_factory=dict)
    _n: int = field(default=0, init=False, repr=False)

    def append(self, rec: StepRecord) -> None:
        self._n += 1
        self.passes_total += rec.passes
        self.passes_max = max(self.passes_max, rec.passes)
        self.master_step_time += rec.master_wall_time
        self.last_monitor = rec.monitor
        if self.keep:
            self.steps.append(rec)

    def state_dict(self) -> dict[str, Any]:
        """The totals a checkpoint keeps (the steps themselves are in the results file)."""
        return {"n_done": self._n, "passes_total": self.passes_total,
                "passes_max": self.passes_max, "master_step_time": self.master_step_time,
                "last_monitor": dict(self.last_monitor)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue after the checkpoint's steps; a record that keeps its steps cannot (the
        steps before it are in the results file only)."""
        if self.keep:
            raise ValueError("a resumed run's record cannot keep its steps: the steps before "
                             "the checkpoint are in the results file only")
        self._n = int(state["n_done"])
        self.passes_total = int(state["passes_total"])
        self.passes_max = int(state["passes_max"])
        self.master_step_time = float(state["master_step_time"])
        self.last_monitor = dict(state["last_monitor"])

    @property
    def n_done(self) -> int:
        return self._n

    @property
    def times(self) -> np.ndarray:
        if not self.keep:
            return self._read("time")
        return np.array([self.t0] + [s.t_next for s in self.steps])

    def output(self, role: str, var: str) -> np.ndarray:
        if not self.keep:
            return self._read(f"outputs/{role}/{var}")
        first = np.asarray(self.initial[role][var])
        return np.stack([first] + [np.asarray(s.outputs[role][var]) for s in self.steps])

    def input(self, role: str, var: str) -> np.ndarray:
        if not self.keep:
            return self._read(f"inputs/{role}/{var}")
        return np.stack([np.asarray(s.inputs[role][var]) for s in self.steps])

    def stat(self, role: str, name: str) -> np.ndarray:
        if not self.keep:
            return self._read(f"stats/{role}/{name}").astype(float)
        vals: list[Any] = []
        for s in self.steps:
            st = s.stats[role]
            vals.append(getattr(st, name) if name in STAT_FIELDS else st.extra.get(name))
        return np.array(vals, dtype=float)

    def monitor(self, name: str) -> np.ndarray:
        if not self.keep:
            return self._read(f"monitor/{name}") if self._n else np.zeros(0)
        return np.array([s.monitor[name] for s in self.steps], dtype=float)

    @property
    def passes(self) -> np.ndarray:
        if not self.keep:
            return self._read("steps/passes").astype(int) if self._n else np.zeros(0, int)
        return np.array([s.passes for s in self.steps], dtype=int)

    def _read(self, name: str) -> np.ndarray:
        """A dataset of the results file the steps went to (once the run closed it)."""
        if self.source is None:
            raise LookupError(f"{name}: the steps of this run were not kept and no results "
                              "file holds them")
        with h5py.File(self.source, "r", locking=False) as f:
            if name not in f:
                raise KeyError(f"{name}: not in {self.source} (the results file holds the "
                               "steps of a run that does not keep them)")
            return np.asarray(f[name][()])
