"""The study table: one row per run, errors against both references (CSV + text).

For each run of the matrix (its results file) and each soil's references —
the paper's (Gauss-Seidel, X-T, H = 1e-4 s, the study's reference case)
and the monolithic solution of the same discretisation, when there is one —
the row holds (:mod:`railcosim.railway.compare` for the definitions, relative errors)::

    name, soil, coupling, scheme, macro_step_s, order, status, stable,
    growth_rate_per_s, t_detected_s,
    ppv_error_paper, ppv_error_monolithic          max over receivers of |dPPV|/PPV_ref
    mid_velocity_error_paper, ..._monolithic       soil velocity under the mid sleeper
    vehicle_error_paper, ..._monolithic            vehicle displacement q_v
    peak_mid_velocity_m_per_s, ppv_track_m_per_s (at the smallest distance),
    wall_time_s

A missing reference (or a failed run) leaves its cells empty ("").
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .compare import RunErrors, run_errors
from .indicators import ppv_of
from .results_reader import Results

__all__ = ["StudyRow", "format_table", "study_rows", "write_table"]


@dataclass(frozen=True)
class StudyRow:
    name: str
    soil: str
    coupling: str
    scheme: str
    macro_step_s: float
    order: int
    status: str
    stable: str  # "yes", "NO", or "" (no verdict)
    growth_rate_per_s: float
    t_detected_s: float
    ppv_error_paper: float
    ppv_error_monolithic: float
    mid_velocity_error_paper: float
    mid_velocity_error_monolithic: float
    vehicle_error_paper: float
    vehicle_error_monolithic: float
    peak_mid_velocity_m_per_s: float
    ppv_track_m_per_s: float
    wall_time_s: float


NAN = float("nan")


def _errors(run: Results, ref: Results | None) -> RunErrors | None:
    if ref is None:
        return None
    try:
        return run_errors(run, ref)
    except InvalidArgument:  # no receivers in a run stopped at once: the cells stay empty
        return None


def study_rows(
    runs: Mapping[str, Results | str],
    paper_refs: Mapping[str, Results],
    monolithic: Mapping[str, Results],
) -> list[StudyRow]:
    """One row per run (``name -> Results``, or the failure text); references per soil."""
    rows = []
    for name, res in runs.items():
        if isinstance(res, str):  # the failure text: the table says "failed", the log why
            rows.append(StudyRow(name, "", "", "", NAN, 0, "failed", "", *[NAN] * 11))
            continue
        ep = _errors(res, paper_refs.get(res.soil))
        em = _errors(res, monolithic.get(res.soil))
        v = res.verdict
        try:
            ppv_track = float(ppv_of(res).ppv_z[0])
        except InvalidArgument:  # no receiver samples
            ppv_track = NAN
        rows.append(StudyRow(
            name=name, soil=res.soil, coupling=res.coupling, scheme=res.scheme,
            macro_step_s=res.macro_step, order=res.order, status=res.status.split(":")[0],
            stable="" if v is None else ("yes" if v.stable else "NO"),
            growth_rate_per_s=NAN if v is None or v.rate is None else float(v.rate),
            t_detected_s=NAN if v is None or v.t_detected is None else float(v.t_detected),
            ppv_error_paper=NAN if ep is None else ep.ppv_max,
            ppv_error_monolithic=NAN if em is None else em.ppv_max,
            mid_velocity_error_paper=NAN if ep is None else ep.mid_velocity,
            mid_velocity_error_monolithic=NAN if em is None else em.mid_velocity,
            vehicle_error_paper=NAN if ep is None else ep.vehicle_displacement,
            vehicle_error_monolithic=NAN if em is None else em.vehicle_displacement,
            peak_mid_velocity_m_per_s=float(np.max(np.abs(res.mid_soil_velocity))),
            ppv_track_m_per_s=ppv_track,
            wall_time_s=float(res.summary.get("wall_time", NAN)),
        ))
    return rows


def _cell(v: object) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def write_table(path: str | Path, rows: Sequence[StudyRow]) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="", encoding="utf-8") as fh:
        fh.write("# railcosim study table; errors relative (1 = 100 %), see "
                 "railway/study_table.py; SI units\n")
        w = csv.writer(fh)
        w.writerow([f.name for f in fields(StudyRow)])
        for r in rows:
            w.writerow([_cell(getattr(r, f.name)) for f in fields(StudyRow)])
    return p


def _pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{100 * v:.3g}%"


def format_table(rows: Sequence[StudyRow]) -> str:
    """The table as text: errors in %, one line per run."""
    head = (f"{'run':<32} {'stable':>6} {'rate/s':>8} {'PPV err':>16} {'v_mid err':>16} "
            f"{'q_v err':>16} {'wall s':>7}")
    sub = f"{'':<32} {'':>6} {'':>8} {'paper  mono':>16} {'paper  mono':>16} " \
          f"{'paper  mono':>16} {'':>7}"
    lines = [head, sub]
    for r in rows:
        rate = "" if math.isnan(r.growth_rate_per_s) else f"{r.growth_rate_per_s:.3g}"
        stable = r.stable or r.status

        def pair(a: float, b: float) -> str:
            return f"{_pct(a):>7} {_pct(b):>8}"

        wall = "" if math.isnan(r.wall_time_s) else f"{r.wall_time_s:.1f}"
        lines.append(
            f"{r.name:<32} {stable:>6} {rate:>8} "
            f"{pair(r.ppv_error_paper, r.ppv_error_monolithic):>16} "
            f"{pair(r.mid_velocity_error_paper, r.mid_velocity_error_monolithic):>16} "
            f"{pair(r.vehicle_error_paper, r.vehicle_error_monolithic):>16} {wall:>7}")
    return "\n".join(lines)
