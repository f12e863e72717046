"""Errors of one run against a reference run of the same scenario (the study table).

Three measures, each relative to the reference's own scale so that soils
and runs compare (paper §5-7: PPV, soil velocity under the mid sleeper,
vehicle displacement)::

    ppv[i]        = |PPV_i - PPV_ref,i| / PPV_ref,i          at every receiver distance i
    mid_velocity  = max_t |v_mid(t) - v_mid,ref(t)| / max_t |v_mid,ref|
    vehicle       = max_t |q_v(t) - q_v,ref(t)|     / max_t |q_v,ref|

Time histories are compared on the run's macro grid, the reference
interpolated linearly onto it (exact at the common grid points: a 1e-3 s
grid lies on a 1e-4 s one), over the time both cover — a run the alarm
stopped early is compared up to where it stopped (its PPV is then that of
the part computed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .indicators import ppv_of
from .results_reader import Results

__all__ = ["RunErrors", "history_error", "run_errors"]


@dataclass(frozen=True)
class RunErrors:
    """Relative errors of a run against ``reference`` (its label); ``ppv`` per receiver."""

    reference: str
    distance: np.ndarray
    ppv: np.ndarray
    mid_velocity: float
    vehicle_displacement: float

    @property
    def ppv_max(self) -> float:
        return float(np.max(self.ppv)) if self.ppv.size else float("nan")


def history_error(t: np.ndarray, y: np.ndarray, t_ref: np.ndarray, y_ref: np.ndarray) -> float:
    """max |y - y_ref| / max |y_ref| over the common time span (module doc)."""
    t_hi = min(float(t[-1]), float(t_ref[-1]))
    keep = t <= t_hi * (1 + 1e-12)
    ref_on_t = np.interp(t[keep], t_ref, y_ref)
    scale = float(np.max(np.abs(y_ref[t_ref <= t_hi * (1 + 1e-12)])))
    if not scale > 0.0:
        return float("nan")
    return float(np.max(np.abs(y[keep] - ref_on_t)) / scale)


def run_errors(run: Results, ref: Results) -> RunErrors:
    """The errors of ``run`` against ``ref`` (same receivers and coupling points)."""
    p, pr = ppv_of(run), ppv_of(ref)
    if p.distance.shape != pr.distance.shape or not np.allclose(p.distance, pr.distance):
        raise InvalidArgument(
            str(ref.path), f"receiver distances {pr.distance.tolist()} differ from the run's "
            f"{p.distance.tolist()}: not the same scenario"
        )
    if run.output("lower", "ground_motion").shape[1:] != ref.output(
            "lower", "ground_motion").shape[1:]:
        raise InvalidArgument(str(ref.path), "has another number of coupling points")
    with np.errstate(divide="ignore", invalid="ignore"):
        ppv = np.abs(p.ppv_z - pr.ppv_z) / pr.ppv_z
    return RunErrors(
        reference=ref.label,
        distance=p.distance,
        ppv=ppv,
        mid_velocity=history_error(run.time, run.mid_soil_velocity, ref.time,
                                   ref.mid_soil_velocity),
        vehicle_displacement=history_error(run.time, run.vehicle_displacement, ref.time,
                                           ref.vehicle_displacement),
    )
