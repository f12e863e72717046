"""The paper's figures from results files: which runs go in which panel (Figs. 7-11).

:func:`build_figures` takes any set of :class:`~railcosim.railway.results_reader.Results`
(one file, a study's directory, a monolithic reference among them) and
returns ``name -> figure`` via :mod:`railcosim.railway.plots`:

* ``fig7_soil_velocity``: q_g,mid-dot(t) under the mid-track sleeper, rows =
  soils, columns = couplings; every run of that soil and coupling, plus in
  every panel of a soil the paper's reference of that soil (GS, X-T, H =
  1e-4, dotted +) and its monolithic solution.
* ``fig8_ballast_force``: force of the mid-track sleeper on the soil, same
  grid; the paper shows Gauss-Seidel runs, so Jacobi ones are left out when
  a Gauss-Seidel run is there; X-X runs carry both forces (vehicle's, soil's).
* ``fig9_vehicle_displacement``: q_v(t), X-T / X-X, soft soil (the paper's
  choice; else the first soil present).
* ``fig10_ppv``: PPV vs distance, X-T runs of the soft soil: (a) all of them,
  (b) the finest macro step; unstable runs crossed.
* ``fig11_ppv``: PPV vs distance of the soft soil at the coarsest macro step,
  X-T and X-X side by side with the reference.
* ``contact_force``: the wheel/rail contact force against time on that soil, every
  run (0 where the wheel lost contact).

A figure or panel that would only repeat another is left out: with one results file,
fig10 has one panel and fig11 is not drawn. A figure of one run says in its title
which run it is ("Gauss-Seidel X-T, H = 0.001 s").

A run the alarm stopped early is drawn up to where it stopped and marked
unstable (a cross in the legend).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .indicators import ppv_of
from .plots import (
    Curve,
    fig7_soil_velocity,
    fig8_ballast_force,
    fig9_vehicle_displacement,
    fig_contact_force,
    fig_ppv,
)
from .results_reader import Results

__all__ = ["FIGURES", "build_figures"]

SOIL_ORDER = ("soft", "medium", "hard")
COUPLING_ORDER = ("x-t", "x-x")
#: Figure names, in the paper's order.
FIGURES = ("fig7_soil_velocity", "fig8_ballast_force", "fig9_vehicle_displacement",
           "fig10_ppv", "fig11_ppv", "contact_force")


def _ordered(values: set[str], order: Sequence[str]) -> list[str]:
    return [v for v in order if v in values] + sorted(values - set(order))


def _coupling_label(r: Results) -> str:
    return f"{r.label} {r.coupling.upper()}" if r.kind == "cosimulation" else r.label


def _refs(runs: Sequence[Results], soil: str) -> list[Results]:
    """The paper's reference and the monolithic solution of ``soil``."""
    return [r for r in runs if r.soil == soil and (r.is_reference or r.kind != "cosimulation")]


def _time_curve(r: Results, y: np.ndarray, label: str) -> Curve:
    return Curve(label, r.time, y, reference=r.is_reference, unstable=r.unstable)


def _grid_panels(runs: Sequence[Results], soils: list[str], couplings: list[str],
                 series: Any) -> dict[tuple[str, str], list[Curve]]:
    panels: dict[tuple[str, str], list[Curve]] = {}
    for soil in soils:
        refs = _refs(runs, soil)
        for c in couplings:
            own = [r for r in runs if r.soil == soil and r.coupling == c and r not in refs
                   and r.kind == "cosimulation"]
            panels[(soil, c)] = [cv for r in own + refs for cv in series(r)]
    return panels


def _mid_velocity(r: Results) -> list[Curve]:
    return [_time_curve(r, r.mid_soil_velocity, _coupling_label(r))]


def _mid_force(r: Results) -> list[Curve]:
    i = r.mid_index
    out = [_time_curve(r, r.output("upper", "ballast_force")[:, i],
                       _coupling_label(r) + (" vehicle" if r.coupling == "x-x" else ""))]
    if r.coupling == "x-x" and r.kind == "cosimulation" and r.has("lower", "soil_ballast_force"):
        out.append(_time_curve(r, r.output("lower", "soil_ballast_force")[:, i],
                               _coupling_label(r) + " soil"))
    return out


def _ppv_curve(r: Results) -> Curve:
    t = ppv_of(r)
    return Curve(_coupling_label(r), t.distance, t.ppv_z, reference=r.is_reference,
                 unstable=r.unstable)


def _one_run(runs: Sequence[Results]) -> str:
    """" — <which run>" when ``runs`` hold one co-simulation (and references), else ""."""
    cosim = [r for r in runs if r.kind == "cosimulation"]
    if len(cosim) != 1:
        return ""
    r = cosim[0]
    scheme = {"gauss-seidel": "Gauss-Seidel", "jacobi": "Jacobi"}.get(r.scheme, r.scheme)
    order = f", order {r.order}" if r.order else ""
    return f" — {scheme} {r.coupling.upper()}, H = {r.macro_step:g} s{order}"


def build_figures(runs: Sequence[Results]) -> dict[str, Any]:
    """``name -> matplotlib Figure`` for the figures of :data:`FIGURES` that ``runs``
    give without repeating one another (module doc)."""
    if not runs:
        raise ValueError("no results to plot")
    soils = _ordered({r.soil for r in runs}, SOIL_ORDER)
    couplings = _ordered({r.coupling for r in runs if r.kind == "cosimulation"} or {"x-t"},
                         COUPLING_ORDER)
    which = _one_run(runs)
    figs: dict[str, Any] = {}
    figs["fig7_soil_velocity"] = fig7_soil_velocity(
        _grid_panels(runs, soils, couplings, _mid_velocity), rows=soils, cols=couplings,
        title="Soil surface velocity under the mid-track sleeper" + which)
    gs = [r for r in runs if r.scheme == "gauss-seidel" or r.kind != "cosimulation"]
    figs["fig8_ballast_force"] = fig8_ballast_force(
        _grid_panels(gs if any(r.kind == "cosimulation" for r in gs) else runs, soils,
                     couplings, _mid_force), rows=soils, cols=couplings,
        title="Force of the mid-track sleeper on the soil" + which)
    soil = "soft" if "soft" in soils else soils[0]
    on_soil = [r for r in runs if r.soil == soil]
    refs = _refs(runs, soil)
    fig9: dict[str, list[Curve]] = {}
    for c in couplings:
        own = [r for r in on_soil if r.coupling == c and r not in refs
               and r.kind == "cosimulation"]
        fig9[c] = [_time_curve(r, r.vehicle_displacement, _coupling_label(r))
                   for r in own + refs]
    figs["fig9_vehicle_displacement"] = fig9_vehicle_displacement(
        fig9, cols=couplings, title=f"Vehicle vertical displacement, {soil} soil{which}")
    with_rec = [r for r in on_soil if r.receivers is not None and r.receivers.time.size]
    xt = [r for r in with_rec if r.coupling == "x-t" or r.kind != "cosimulation"]
    steps = sorted({r.macro_step for r in with_rec if r.kind == "cosimulation"})
    fine = [r for r in xt if r.kind != "cosimulation" or (steps and r.macro_step == steps[0])]
    ppv_title = f"Peak particle velocity vs distance, {soil} soil"
    if [id(r) for r in fine] == [id(r) for r in xt]:  # (b) would repeat (a)
        figs["fig10_ppv"] = fig_ppv([(f"{soil} soil, X–T", [_ppv_curve(r) for r in xt])],
                                    title=ppv_title + (which or " (paper Fig. 10)"))
    else:
        figs["fig10_ppv"] = fig_ppv(
            [(f"(a) {soil} soil, X–T, every H", [_ppv_curve(r) for r in xt]),
             (f"(b) {soil} soil, X–T, H = {steps[0]:g} s", [_ppv_curve(r) for r in fine])],
            title=ppv_title + " (paper Fig. 10)")
    coarse = steps[-1] if steps else float("nan")
    panels11 = []
    shown: set[int] = set()
    for c in couplings:
        sel = [r for r in with_rec if r.kind == "cosimulation" and r.coupling == c
               and r.macro_step == coarse and not r.is_reference]
        sel += [r for r in with_rec if r.is_reference or r.kind != "cosimulation"]
        shown |= {id(r) for r in sel}
        panels11.append((f"{soil} soil, {c.upper()}, H = {coarse:g} s",
                         [_ppv_curve(r) for r in sel]))
    if len(couplings) > 1 or not shown <= {id(r) for r in xt}:  # else fig10 shows it all
        figs["fig11_ppv"] = fig_ppv(
            panels11, title="Peak particle velocity, X–T vs X–X (paper Fig. 11)")
    contact = [_time_curve(r, r.output("upper", "contact_force")[:, 0], _coupling_label(r))
               for r in on_soil if r.has("upper", "contact_force")]
    if contact:
        figs["contact_force"] = fig_contact_force(
            contact, f"Wheel/rail contact force, {soil} soil{which}")
    return figs
