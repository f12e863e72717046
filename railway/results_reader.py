"""Read a results file (:mod:`railcosim.master.results` layout) back into arrays.

``read_results(path)`` loads the whole file into a frozen :class:`Results`:
metadata (status, kind, config, scenario, summary, versions), the macro grid
and every output, input, step statistic and monitor, the receiver histories,
the instability verdict and the derived statistics. The figures
(:mod:`railcosim.railway.figures`), PPV (``railcosim ppv``) and study table
(:mod:`railcosim.railway.study_table`) are all computed from it, so they work the same on
a completed, an interrupted, an unstable or a monolithic (reference) file.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from railcosim.master.results import FORMAT
from railcosim.master.stability import Verdict
from railcosim.protocol.errors import InvalidArgument

__all__ = ["Receivers", "Results", "read_results", "verdict_from_mapping"]


@dataclass(frozen=True)
class Receivers:
    """Receiver histories: ``velocity`` (S, n_rec, 3) m/s at ``time`` (S,) s;
    ``positions`` (n_rec, 3) m; ``names`` (the last is ``mid_sleeper`` for the soil)."""

    names: tuple[str, ...]
    positions: np.ndarray
    time: np.ndarray
    velocity: np.ndarray

    @property
    def line(self) -> np.ndarray:
        """Indices of the receivers on the line perpendicular to the track (all but the
        point under the mid-track sleeper)."""
        return np.array([i for i, n in enumerate(self.names) if n != "mid_sleeper"], dtype=int)

    @property
    def distances(self) -> np.ndarray:
        """Distance from the track centre line (m) of each receiver of :attr:`line`."""
        return self.positions[self.line, 1].copy()


def verdict_from_mapping(d: Mapping[str, Any] | None) -> Verdict | None:
    """The :class:`Verdict` written by ``Verdict.to_mapping`` (None when absent)."""
    if not d:
        return None
    return Verdict(
        stable=bool(d.get("stable", True)),
        reason=d.get("reason"),
        variable=d.get("variable"),
        rate=d.get("rate"),
        t_detected=d.get("t_detected"),
        evidence=dict(d.get("evidence") or {}),
    )


def _json_attr(attrs: Any, key: str) -> Any:
    raw = attrs.get(key)
    if raw is None:
        return {}
    return json.loads(raw if isinstance(raw, str) else raw.decode())


def _group(f: h5py.File, name: str) -> dict[str, dict[str, np.ndarray]]:
    out: dict[str, dict[str, np.ndarray]] = {}
    if name not in f:
        return out
    for role, g in f[name].items():
        if isinstance(g, h5py.Group):
            out[role] = {k: ds[()] for k, ds in g.items() if isinstance(ds, h5py.Dataset)}
    return out


@dataclass(frozen=True, eq=False)  # identity: a file read twice is two objects
class Results:
    """One results file in memory. ``outputs[role][var]`` (N+1, *shape) on ``time``;
    ``inputs[role][var]`` (N, k+1, *shape); ``stats[role][field]`` and ``monitors[name]``
    (N,); ``units`` maps a dataset path (``outputs/lower/ground_motion``) to its unit."""

    path: Path
    status: str
    kind: str
    config: Mapping[str, Any]
    scenario: Mapping[str, Any]
    summary: Mapping[str, Any]
    versions: Mapping[str, Any]
    time: np.ndarray
    outputs: Mapping[str, Mapping[str, np.ndarray]]
    inputs: Mapping[str, Mapping[str, np.ndarray]]
    stats: Mapping[str, Mapping[str, np.ndarray]]
    monitors: Mapping[str, np.ndarray]
    receivers: Receivers | None
    solvers: Mapping[str, Mapping[str, Any]]
    statistics: Mapping[str, np.ndarray]
    units: Mapping[str, str] = field(default_factory=dict)

    # ---- what the run was ------------------------------------------------------------

    @property
    def coupling(self) -> str:
        return str(self.config.get("coupling", "?"))

    @property
    def scheme(self) -> str:
        return str(self.config.get("scheme", "?"))

    @property
    def macro_step(self) -> float:
        if "H" in self.config:
            return float(self.config["H"])
        return float(self.time[1] - self.time[0]) if self.time.size > 1 else float("nan")

    @property
    def order(self) -> int:
        return int(self.config.get("order", 0))

    @property
    def iteration(self) -> str:
        """The coupling iteration's acceleration ("iqn-ils", ...), "none" for explicit runs."""
        it = self.config.get("iteration")
        return str(it.get("acceleration", "?")) if isinstance(it, Mapping) else "none"

    @property
    def soil(self) -> str:
        """The soil preset ("soft", "medium", "hard") or "custom"."""
        m = (self.scenario.get("soil") or {}).get("material", "?")
        return m if isinstance(m, str) else "custom"

    @property
    def soil_integrator(self) -> str:
        """The soil's time integrator ("explicit", "hht"; the monolithic's own otherwise)."""
        integ = (self.scenario.get("soil") or {}).get("integrator") or {}
        return str(integ.get("kind", "explicit"))

    @property
    def verdict(self) -> Verdict | None:
        return verdict_from_mapping(self.summary.get("verdict"))

    @property
    def unstable(self) -> bool:
        v = self.verdict
        return v is not None and not v.stable

    @property
    def is_reference(self) -> bool:
        """The paper's reference: Gauss-Seidel, X-T, the study's reference macro step."""
        study = self.scenario.get("study") or {}
        ref = (study.get("reference_coupling", "x-t"), study.get("reference_scheme",
               "gauss-seidel"), float(study.get("reference_macro_step", 1e-4)))
        return self.kind == "cosimulation" and (self.coupling, self.scheme) == ref[:2] and (
            abs(self.macro_step - ref[2]) <= 1e-12 * ref[2])

    @property
    def label(self) -> str:
        """A short legend label: "GS 1e-3", "J 1e-4", "monolithic"."""
        if self.kind != "cosimulation":
            return self.kind
        short = {"gauss-seidel": "GS", "jacobi": "J"}.get(self.scheme, self.scheme)
        k = f" k={self.order}" if self.order else ""
        integ = "" if self.soil_integrator == "explicit" else f" ({self.soil_integrator.upper()})"
        return f"{short} {self.macro_step:.0e}".replace("e-0", "e-") + k + integ

    # ---- data ---------------------------------------------------------------------------

    def output(self, role: str, var: str) -> np.ndarray:
        try:
            return self.outputs[role][var]
        except KeyError:
            raise InvalidArgument(
                f"{self.path}", f"has no output {role}/{var}; it has "
                f"{ {r: sorted(v) for r, v in self.outputs.items()} }"
            ) from None

    def has(self, role: str, var: str) -> bool:
        return var in self.outputs.get(role, {})

    @property
    def mid_index(self) -> int:
        """Index of the mid-track (middle coupling-zone) sleeper among the coupling points."""
        gm = self.output("lower", "ground_motion")
        return (gm.shape[1] - 1) // 2

    @property
    def mid_soil_velocity(self) -> np.ndarray:
        """q_g,mid-dot(t) (m/s, up +) on :attr:`time`: the rigid surface under the mid sleeper
        (paper Fig. 7)."""
        return self.output("lower", "ground_motion")[:, self.mid_index, 1]

    @property
    def vehicle_displacement(self) -> np.ndarray:
        """q_v(t) (m, up +, relative to static equilibrium) on :attr:`time` (paper Fig. 9)."""
        return self.output("upper", "wheel_displacement")[:, 0]

    def solver_time(self, role: str) -> float:
        """The solver's reported compute time over the run (s): every pass of every step.

        The summary's figure when there is one (the per-step ``/stats`` hold the
        accepted pass only, which is all of it unless the run iterated); else the
        sum of ``/stats/<role>/wall_time`` (a run that did not finish).
        """
        total = (self.summary.get("solver_time") or {}).get(role)
        if isinstance(total, int | float):
            return float(total)
        w = self.stats.get(role, {}).get("wall_time")
        return float(np.sum(w)) if w is not None else 0.0


def _receivers(f: h5py.File) -> Receivers | None:
    """``/receivers`` (:mod:`railcosim.master.results`), or the flat sample stream
    ``/samples/lower/receiver_*`` with names and positions as JSON attributes of the
    velocity (the layout of ``railcosim.monolithic.results``)."""
    if "receivers/velocity" in f and "receivers/time" in f:
        g = f["receivers"]
        vel, t = g["velocity"], g["time"]
        names = tuple(_json_attr(g.attrs, "names") or ())
        pos = g["positions"][()] if "positions" in g else None
    elif "samples/lower/receiver_velocity" in f and "samples/lower/receiver_times" in f:
        vel, t = f["samples/lower/receiver_velocity"], f["samples/lower/receiver_times"]
        names = tuple(_json_attr(vel.attrs, "names") or ())
        raw = _json_attr(vel.attrs, "positions")
        pos = np.asarray(raw, dtype=np.float64).reshape(-1, 3) if raw else None
    else:
        return None
    n_rec = vel.shape[1]
    if pos is None or pos.shape != (n_rec, 3):
        pos = np.full((n_rec, 3), np.nan)
    if len(names) != n_rec:
        names = tuple(f"r{i}" for i in range(n_rec))
    return Receivers(names, pos, t[()], vel[()])


def read_results(path: str | Path) -> Results:
    """Load a results file; :class:`InvalidArgument` naming it if it is not one."""
    p = Path(path)
    try:
        f = h5py.File(p, "r", locking=False)
    except OSError as exc:
        raise InvalidArgument(str(p), f"cannot open results file: {exc}") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise InvalidArgument(str(p), f"not a {FORMAT} file (format = "
                                  f"{f.attrs.get('format')!r})")
        units: dict[str, str] = {}

        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset) and "units" in obj.attrs:
                u = obj.attrs["units"]  # one unit, or one per component: "m, m/s" here
                units[name] = (", ".join(str(x.decode() if isinstance(x, bytes) else x)
                                         for x in u) if isinstance(u, np.ndarray) else str(u))

        f.visititems(visit)
        receivers = _receivers(f)
        solvers: dict[str, dict[str, Any]] = {}
        for role, g in (f["solvers"].items() if "solvers" in f else ()):
            d: dict[str, Any] = {k: str(v) for k, v in g.attrs.items()
                                 if k in ("server", "address")}
            for k in ("hello", "configure", "summary"):
                if k in g.attrs:
                    d[k] = _json_attr(g.attrs, k)
            if "point_positions" in g:
                d["point_positions"] = g["point_positions"][()]
            solvers[role] = d
        monitors = ({k: ds[()] for k, ds in f["monitor"].items()} if "monitor" in f else {})
        statistics = ({k: ds[()] for k, ds in f["statistics"].items()}
                      if "statistics" in f else {})
        return Results(
            path=p,
            status=str(f.attrs.get("status", "unknown")),
            kind=str(f.attrs.get("kind", "cosimulation")),
            config=_json_attr(f.attrs, "config"),
            scenario=_json_attr(f.attrs, "scenario"),
            summary=_json_attr(f.attrs, "summary"),
            versions=_json_attr(f.attrs, "versions"),
            time=f["time"][()] if "time" in f else np.zeros(0),
            outputs=_group(f, "outputs"),
            inputs=_group(f, "inputs"),
            stats=_group(f, "stats"),
            monitors=monitors,
            receivers=receivers,
            solvers=solvers,
            statistics=statistics,
            units=units,
        )
