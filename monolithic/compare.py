"""A co-simulated run's error against the monolithic reference of its discretisation.

* :func:`discretisation_id` names a scenario's spatial discretisation: the
  vehicle and soil configure maps without the time-integration settings
  (``vehicle.integrator``, ``soil.integrator``, ``soil.snapshots``) and the
  receiver sampling rate. A reference applies to a run iff the ids match (the
  monolithic results file stores its id in the ``config`` attribute).
* :func:`errors` compares histories on the output grid they share: relative
  max errors max_t,points |y - y_ref| / max |y_ref| for ground velocity (all
  rigid surfaces and the mid sleeper's), ballast force, wheel displacement and
  contact force, and the PPV (max_t |v_z|, paper Eq. 6b) of every receiver.
* :func:`run_histories` takes those histories from a co-simulated
  :class:`railcosim.master.record.RunRecord` (receiver samples concatenated over steps).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument

__all__ = ["discretisation_id", "errors", "histories", "run_histories"]

_TIME_KEYS = {"vehicle": ("integrator",), "soil": ("integrator", "snapshots")}


def _plain(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj


def discretisation_id(scenario: Any) -> str:
    """SHA-256 (hex, 16 chars) of the scenario's spatial discretisation and time span."""
    veh = {k: v for k, v in _plain(scenario.vehicle_model).items()
           if k not in _TIME_KEYS["vehicle"]}
    soil = {k: v for k, v in _plain(scenario.soil_model).items() if k not in _TIME_KEYS["soil"]}
    rec = dict(soil.get("receivers", {}))
    rec.pop("sample_every", None)
    soil["receivers"] = rec
    key = {"vehicle": veh, "soil": soil, "t0": scenario.run.t0, "t_end": scenario.run.t_end}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def histories(times: np.ndarray, output: Any, rec_t: np.ndarray, rec_v: np.ndarray
              ) -> dict[str, np.ndarray]:
    """The compared histories from an ``output(role, var)`` accessor and receiver samples."""
    gm = np.asarray(output("lower", "ground_motion"))
    return {
        "time": np.asarray(times),
        "ground velocity": gm[..., 1],
        "mid sleeper velocity": gm[:, (gm.shape[1] - 1) // 2, 1],
        "ballast force": np.asarray(output("upper", "ballast_force")),
        "wheel displacement": np.asarray(output("upper", "wheel_displacement"))[:, 0],
        "contact force": np.asarray(output("upper", "contact_force"))[:, 0],
        "ppv": np.max(np.abs(rec_v[..., 2]), axis=0) if len(rec_v) else np.zeros(0),
        "receiver_times": rec_t,
    }


def run_histories(record: Any) -> dict[str, np.ndarray]:
    """Histories of a co-simulated :class:`railcosim.master.record.RunRecord`."""
    ts, vs = [], []
    for st in record.steps:
        out = st.outputs.get("lower", {})
        if "receiver_velocity" in out:
            vs.append(np.asarray(out["receiver_velocity"]))
            ts.append(np.asarray(out["receiver_times"]))
    rec_t = np.concatenate(ts) if ts else np.zeros(0)
    rec_v = np.concatenate(vs) if vs else np.zeros((0, 0, 3))
    return histories(record.times, record.output, rec_t, rec_v)


def errors(run: Mapping[str, np.ndarray], ref: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Relative max errors of ``run`` against ``ref`` (dicts from :func:`histories`).

    The grids must nest: the coarser one's times must be on the finer one
    (within 1e-9 s); the comparison is on the coarser grid. ``ppv`` is the
    per-receiver relative error (array), the others floats.
    """
    ta, tb = np.asarray(run["time"]), np.asarray(ref["time"])
    if ta.size < 2 or tb.size < 2:
        raise InvalidArgument("time", "both histories need at least two output times")
    coarse, fine = (ta, tb) if ta[1] - ta[0] >= tb[1] - tb[0] else (tb, ta)
    idx = np.searchsorted(fine, coarse - 1e-9)
    idx = np.minimum(idx, fine.size - 1)
    if not np.allclose(fine[idx], coarse, rtol=0.0, atol=1e-9):
        raise InvalidArgument("time", "the two output grids do not nest (compare on a common "
                              "multiple of both macro steps)")
    pick_a = idx if coarse is tb else slice(None)
    pick_b = idx if coarse is ta else slice(None)
    out: dict[str, Any] = {}
    for q in ("ground velocity", "mid sleeper velocity", "ballast force", "wheel displacement",
              "contact force"):
        a, b = np.asarray(run[q])[pick_a], np.asarray(ref[q])[pick_b]
        scale = float(np.max(np.abs(b)))
        out[q] = float(np.max(np.abs(a - b))) / scale if scale > 0 else float(np.max(np.abs(a)))
    pa, pb = np.asarray(run["ppv"]), np.asarray(ref["ppv"])
    if pa.shape == pb.shape and pa.size:
        out["ppv"] = np.abs(pa - pb) / np.where(pb > 0, pb, 1.0)
    return out
