"""The end-of-run summary of ``railcosim run``, computed from its results file.

* PPV = max|v_z| (paper Eq. 6b), PPV_tot (Eq. 6a) and KB_Fmax at the receiver distances;
* peak wheel/rail contact force (total, compression +) and its minimum (0 = loss of
  contact); whether the wheel lost contact, in how many macro steps and from when;
  peak dynamic ballast force over the coupling sleepers — in X-X both the
  vehicle's and the soil's copy;
* the interface energy residual R (final and max |R|, J; :mod:`railcosim.master.energy`):
  the energy the coupling created, and that as a fraction of the energy that crossed
  the interface (the master's summary: ``energy_exchanged``, ``energy_created_fraction``;
  absent from files written before the master reported them);
* wall time split (s): set-up (hello/configure/initialize/finalize, including the
  soil's assembly), vehicle solver, soil solver, and communication + master — the
  macro-step loop's wall time minus the solvers' critical path (Gauss-Seidel: the
  sum of both solvers' step times; Jacobi: the larger of the two, they overlap);
* the instability verdict.

:meth:`RunReport.statistics` is what goes into the file's ``/statistics``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from railcosim.master.stability import Verdict
from railcosim.protocol.errors import InvalidArgument

from .compare import RunErrors
from .indicators import ppv_of
from .ppv import PPVTable
from .results_reader import Results

__all__ = ["RunReport", "WallSplit"]


@dataclass(frozen=True)
class WallSplit:
    """Wall time of a run (s); see module doc."""

    total: float
    setup: float
    vehicle: float
    soil: float
    communication: float

    @classmethod
    def of(cls, res: Results) -> WallSplit:
        total = float(res.summary.get("wall_time", float("nan")))
        vehicle = res.solver_time("upper")
        soil = res.solver_time("lower")
        loop = float(res.summary.get("master_step_time", vehicle + soil))
        wu = res.stats.get("upper", {}).get("wall_time")
        wl = res.stats.get("lower", {}).get("wall_time")
        if "critical_path_time" in res.summary:  # over every pass (coupling iteration)
            critical = float(res.summary["critical_path_time"])
        elif wu is None or wl is None:
            critical = vehicle + soil
        elif res.scheme == "jacobi":
            critical = float(np.sum(np.maximum(wu, wl)))
        else:
            critical = float(np.sum(wu + wl))
        return cls(total, max(0.0, total - loop), vehicle, soil, max(0.0, loop - critical))


def _contact_loss(res: Results, cf: np.ndarray) -> dict[str, Any]:
    """How often and from when the wheel lost contact: the vehicle's ``loss_of_contact``
    flag per step (1 if the contact force was zero at any microstep), else a zero
    contact force at the step ends (which can miss a short loss within a step)."""
    if res.has("upper", "loss_of_contact"):
        lost = res.output("upper", "loss_of_contact")[1:, 0] > 0.5
    else:
        lost = cf[1:] == 0.0
    hits = np.flatnonzero(lost)
    if hits.size == 0:
        return {"contact_lost_steps": 0, "contact_lost_from": None}
    return {"contact_lost_steps": int(hits.size),
            "contact_lost_from": float(res.time[hits[0] + 1])}


@dataclass(frozen=True)
class RunReport:
    """Everything the summary prints (module doc)."""

    name: str
    status: str
    steps: int
    steps_planned: int
    ppv: PPVTable | None
    contact_force_max: float
    contact_force_min: float
    #: Macro steps in which the wheel left the rail at some microstep, and when the first
    #: of them ended (s; None: never).
    contact_lost_steps: int
    contact_lost_from: float | None
    ballast_force_peak: float
    soil_ballast_force_peak: float | None
    energy_residual: float
    energy_residual_max: float
    wall: WallSplit
    verdict: Verdict | None
    errors: tuple[RunErrors, ...] = ()
    iteration: Mapping[str, Any] | None = None  # the summary's, when the run iterated
    energy_exchanged: float | None = None  # J, both directions (the master's summary)
    energy_created_fraction: float | None = None  # R / energy_exchanged

    @classmethod
    def of(cls, res: Results, errors: tuple[RunErrors, ...] = ()) -> RunReport:
        cf = res.output("upper", "contact_force")[:, 0] if res.has("upper", "contact_force") \
            else np.full(1, np.nan)
        bf = res.output("upper", "ballast_force")
        sbf = res.output("lower", "soil_ballast_force") if res.has(
            "lower", "soil_ballast_force") else None
        R = res.monitors.get("residual", np.zeros(0))
        try:
            ppv = ppv_of(res)
        except InvalidArgument:  # no receiver samples (a run stopped at once)
            ppv = None
        return cls(
            name=str(res.scenario.get("name", res.path.stem)),
            status=res.status,
            steps=max(0, res.time.size - 1),
            steps_planned=int(res.summary.get("steps_planned", max(0, res.time.size - 1))),
            ppv=ppv,
            contact_force_max=float(np.max(cf)),
            contact_force_min=float(np.min(cf)),
            **_contact_loss(res, cf),
            ballast_force_peak=float(np.max(np.abs(bf))),
            soil_ballast_force_peak=None if sbf is None else float(np.max(np.abs(sbf))),
            energy_residual=float(R[-1]) if R.size else 0.0,
            energy_residual_max=float(np.max(np.abs(R))) if R.size else 0.0,
            wall=WallSplit.of(res),
            energy_exchanged=_number(res.summary.get("energy_exchanged")),
            energy_created_fraction=_number(res.summary.get("energy_created_fraction")),
            verdict=res.verdict,
            errors=errors,
            iteration=res.summary.get("iteration"),
        )

    def statistics(self) -> tuple[dict[str, Any], dict[str, str]]:
        """(values, units) for :func:`railcosim.master.results.add_statistics`."""
        v: dict[str, Any] = {
            "contact_force_max": self.contact_force_max,
            "contact_force_min": self.contact_force_min,
            "contact_lost_steps": self.contact_lost_steps,
            "ballast_force_peak": self.ballast_force_peak,
            "energy_residual_max": self.energy_residual_max,
        }
        u = {"contact_force_max": "N", "contact_force_min": "N", "contact_lost_steps": "1",
             "ballast_force_peak": "N",
             "energy_residual_max": "J"}
        if self.soil_ballast_force_peak is not None:
            v["soil_ballast_force_peak"] = self.soil_ballast_force_peak
            u["soil_ballast_force_peak"] = "N"
        if self.ppv is not None:
            v.update(receiver_distance=self.ppv.distance, ppv_z=self.ppv.ppv_z,
                     ppv_tot=self.ppv.ppv_tot, kb_fmax=self.ppv.kb_fmax)
            u.update(receiver_distance="m", ppv_z="m/s", ppv_tot="m/s", kb_fmax="m/s")
        for e in self.errors:
            key = e.reference.replace(" ", "_").replace("-", "m")
            v[f"error_{key}_ppv"] = e.ppv
            v[f"error_{key}_mid_velocity"] = e.mid_velocity
            v[f"error_{key}_vehicle_displacement"] = e.vehicle_displacement
            u.update({f"error_{key}_ppv": "1", f"error_{key}_mid_velocity": "1",
                      f"error_{key}_vehicle_displacement": "1"})
        return v, u

    def format(self) -> str:
        w = self.wall
        lines = [f"{self.name}: {self.status} ({self.steps}/{self.steps_planned} macro steps)"]
        if self.verdict is not None:
            lines.append(f"  stability: {self.verdict.describe()}")
        if self.ppv is not None:
            lines.append("  PPV vs distance:   d (m)   max|v_z| (mm/s)   max||v|| (mm/s)   "
                         "KB_Fmax (mm/s)")
            for d, a, b, c in self.ppv.rows():
                lines.append(f"                 {d:7.2f}   {1e3 * a:15.4g}   {1e3 * b:15.4g}   "
                             f"{1e3 * c:14.4g}")
        lines.append(f"  contact force: max {1e-3 * self.contact_force_max:.4g} kN, "
                     f"min {1e-3 * self.contact_force_min:.4g} kN")
        if self.contact_lost_steps:
            share = 100.0 * self.contact_lost_steps / max(1, self.steps)
            lines.append(f"  CONTACT LOST: the wheel left the rail in {self.contact_lost_steps} "
                         f"macro step(s) ({share:.3g} % of the run), the first ending at "
                         f"t = {self.contact_lost_from:.6g} s")
        else:
            lines.append("  contact: kept throughout (the wheel never left the rail)")
        bl = f"  peak dynamic ballast force: {1e-3 * self.ballast_force_peak:.4g} kN (vehicle)"
        if self.soil_ballast_force_peak is not None:
            bl += f", {1e-3 * self.soil_ballast_force_peak:.4g} kN (soil's copy, X-X)"
        lines.append(bl)
        lines.append(f"  interface energy residual: final {self.energy_residual:.4g} J, "
                     f"max |R| {self.energy_residual_max:.4g} J")
        if self.energy_exchanged is not None and self.energy_created_fraction is not None:
            created = 100 * self.energy_created_fraction
            lines.append(f"  energy created by the coupling: {created:+.3g} % of the "
                         f"{self.energy_exchanged:.4g} J that crossed the interface")
        it = self.iteration
        if it and self.steps:
            lines.append(f"  coupling iteration: {it['passes_total'] / self.steps:.3g} passes "
                         f"per macro step (max {it['passes_max']}), "
                         f"{it['unconverged_steps']} step(s) not converged")
        lines.append(f"  wall time {w.total:.2f} s: set-up {w.setup:.2f} s, vehicle "
                     f"{w.vehicle:.2f} s, soil {w.soil:.2f} s, communication + master "
                     f"{w.communication:.2f} s")
        for e in self.errors:
            lines.append(f"  error vs {e.reference}: PPV max {100 * e.ppv_max:.3g} %, soil "
                         f"velocity under mid sleeper {100 * e.mid_velocity:.3g} %, vehicle "
                         f"displacement {100 * e.vehicle_displacement:.3g} %")
        return "\n".join(lines)


def _number(value: Any) -> float | None:
    """A summary's number, None when absent or not one (an older file, no exchange)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return None
