"""The monolithic reference in the co-simulation's results format (railcosim.master.results).

Written by :class:`railcosim.master.results.ResultsWriter` (format "railcosim-results"),
so every macro-grid history sits where a co-simulated run has it::

    /time                         (N+1,)            s
    /outputs/upper/<var>          (N+1, *shape)     ballast_force, sleeper_motion, wheel_*,
                                                    contact_force, rail_deflection_under_wheel,
                                                    loss_of_contact, wheel_position
    /outputs/lower/<var>          (N+1, *shape)     ground_motion, soil_ballast_force
    /stats/monolithic/<field>     (N,)              microsteps, iterations (contact Newton),
                                                    wall_time, wall_start, wall_end
    /solvers/upper, /solvers/lower                  server "monolithic", configure info
    /  attrs config (JSON: {"kind": "monolithic", microstep, ...}), scenario, summary

plus, because the receivers are sampled at their own times (several samples
per macro step), one documented extra group — the flat sample stream::

    /samples/lower/receiver_times      (n_samples,)         s
    /samples/lower/receiver_velocity   (n_samples, n_rec, 3) m/s
        attrs: names (JSON), positions (JSON, m)

The root attribute ``kind`` is "monolithic". :func:`read_results` reads a
file back into a :class:`~railcosim.monolithic.reference.MonolithicResult`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from railcosim.master.dimensions import label_dimensions
from railcosim.master.record import StepRecord
from railcosim.master.results import ResultsWriter
from railcosim.protocol.endpoint import StepStats
from railcosim.protocol.variables import VARIABLES
from railcosim.vehicle_server.solver import MONITORED

from .reference import LOWER_OUTPUTS, UPPER_OUTPUTS, MonolithicResult

__all__ = ["read_results", "write_results"]

ROLE_OUTPUTS = {"upper": UPPER_OUTPUTS, "lower": LOWER_OUTPUTS}


def _unit(var: str) -> str:
    if var in VARIABLES:
        return VARIABLES[var].unit
    return MONITORED[var][0]


def write_results(path: str | Path, res: MonolithicResult,
                  scenario: Any | None = None) -> Path:
    """Write ``res`` to ``path`` (parents created); returns the path."""
    path = Path(path)
    config = {"kind": "monolithic", "microstep": res.microstep, "t0": float(res.times[0]),
              "t_end": float(res.times[-1]),
              "H": float(res.times[1] - res.times[0]) if res.n_done else 0.0, **res.info}
    w = ResultsWriter(path, flush_interval=0.0)
    w.start(config, scenario.to_mapping() if scenario is not None else None)
    for role, names in ROLE_OUTPUTS.items():
        w.write_solver(
            role, server="monolithic", address="in-process",
            hello={"kind": "monolithic"},
            configure={"outputs": {v: {"unit": _unit(v)} for v in names}, "info": res.info},
            point_positions=res.point_positions,
        )
    w.write_initial(float(res.times[0]),
                    {role: {v: res.outputs[role][v][0] for v in names}
                     for role, names in ROLE_OUTPUTS.items()})
    H = float(res.times[1] - res.times[0]) if res.n_done else 0.0
    per = res.stats.get("microsteps_per_macro_step", res.info.get("microsteps_per_macro_step", 0))
    now = time.time()
    for n in range(res.n_done):
        w.append(StepRecord(
            n=n, t=float(res.times[n]), H=H, inputs={},
            outputs={role: {v: res.outputs[role][v][n + 1] for v in names}
                     for role, names in ROLE_OUTPUTS.items()},
            stats={"monolithic": StepStats(microsteps=int(per), wall_start=now, wall_end=now)},
            passes=1, monitor={}, master_wall_time=0.0,
        ))
    w.close("completed", summary={"wall_time": res.stats.get("wall_time"),
                                  "steps": res.n_done, **res.stats})
    with h5py.File(path, "a", locking=False) as f:
        f.attrs["kind"] = "monolithic"
        g = f.require_group("samples/lower")
        ds = g.create_dataset("receiver_times", data=res.receiver_times)
        ds.attrs["units"] = "s"
        ds = g.create_dataset("receiver_velocity", data=res.receiver_velocity)
        ds.attrs["units"] = "m/s"
        ds.attrs["names"] = json.dumps(list(res.receiver_names))
        ds.attrs["positions"] = json.dumps(np.asarray(res.receiver_positions).tolist())
        label_dimensions(f)  # the receiver samples added after close, too
    return path


def read_results(path: str | Path) -> MonolithicResult:
    """A monolithic results file back in memory."""
    with h5py.File(path, "r", locking=False) as f:
        if f.attrs.get("kind") != "monolithic":
            raise ValueError(f"{path} is not a monolithic results file")
        times = f["time"][()]
        outputs = {role: {v: f[f"outputs/{role}/{v}"][()] for v in names}
                   for role, names in ROLE_OUTPUTS.items()}
        rv = f["samples/lower/receiver_velocity"]
        config = json.loads(f.attrs["config"])
        summary = json.loads(f.attrs.get("summary", "{}"))
        return MonolithicResult(
            times=times,
            outputs=outputs,
            receiver_times=f["samples/lower/receiver_times"][()],
            receiver_velocity=rv[()],
            receiver_names=tuple(json.loads(rv.attrs["names"])),
            receiver_positions=np.asarray(json.loads(rv.attrs["positions"])),
            point_positions=f["solvers/upper/point_positions"][()],
            microstep=float(config["microstep"]),
            stats=summary,
            info=config,
        )
