"""The paper's figures (Figs. 7-11) from results data: arrays and labels in, figures out.

Each function takes plain data (:class:`Curve` lists per panel), so it is
tested without a run; ``railcosim plot`` reads results files into curves and
calls them. Layouts follow the paper:

* Fig. 7 — soil surface velocity under the mid-track sleeper, q_g,mid-dot(t):
  columns X-T / X-X, rows soils (soft, medium, hard);
* Fig. 8 — force of the mid-track sleeper on the soil, f_s/g,mid(t), same
  grid; X-X panels carry both forces (the vehicle's and the soil's copy);
* Fig. 9 — vehicle vertical displacement q_v(t): X-T left, X-X right;
* Figs. 10-11 — PPV versus distance from the track, one panel per group;
  an unstable run is marked with a cross (x) in the legend (Fig. 11 caption)
  and drawn with x markers.

The reference run (the paper's GS X-T H = 1e-4, or the monolithic solution) is
drawn dotted with + markers, like the paper's "- + -" curves. Plotted units:
mm/s, kN, mm and mm/s for PPV (stated on the axes). matplotlib is an optional
extra (``pip install 'railcosim[plots]'``): it is imported on first use, and
its absence raises :class:`PlotsUnavailableError`. Figures are built on the Agg
canvas directly (no pyplot, no global state), and saved as PNG and PDF.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument

__all__ = [
    "COUPLING_TITLES",
    "Curve",
    "PlotsUnavailableError",
    "fig7_soil_velocity",
    "fig8_ballast_force",
    "fig9_vehicle_displacement",
    "fig_contact_force",
    "fig_ppv",
    "save_figure",
]

COUPLING_TITLES = {"x-t": "X–T", "x-x": "X–X"}
UNSTABLE_MARK = " ×"  # appended to the legend label of an unstable run (paper Fig. 11)


class PlotsUnavailableError(ImportError):
    """matplotlib is not installed (the optional extra 'plots')."""


def _mpl() -> tuple[Any, Any]:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise PlotsUnavailableError(
            "plotting needs matplotlib, the optional extra 'plots': "
            "pip install 'railcosim[plots]'"
        ) from exc
    return Figure, FigureCanvasAgg


@dataclass(frozen=True)
class Curve:
    """One line: ``x`` (time in s, or distance in m) and ``y`` (SI units).

    ``reference``: drawn dotted with + markers; ``unstable``: the legend label
    gets a cross and the line x markers.
    """

    label: str
    x: np.ndarray
    y: np.ndarray
    reference: bool = False
    unstable: bool = False

    def __post_init__(self) -> None:
        x = np.asarray(self.x, dtype=np.float64)
        y = np.asarray(self.y, dtype=np.float64)
        if x.ndim != 1 or x.shape != y.shape:
            raise InvalidArgument(
                f"curve {self.label!r}", f"x and y must be 1-D of one length, got {x.shape}, "
                f"{y.shape}"
            )
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)

    @property
    def legend(self) -> str:
        return self.label + (UNSTABLE_MARK if self.unstable else "")


def _draw(ax: Any, curves: Sequence[Curve], scale: float, *, markers: bool = False) -> None:
    if not curves:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    for c in curves:
        kw: dict[str, Any] = {"label": c.legend, "linewidth": 1.0}
        if c.reference:
            kw.update(linestyle=":", marker="+", markevery=max(1, c.x.size // 25), color="k")
        elif c.unstable:
            kw.update(marker="x", markevery=max(1, c.x.size // 25))
        elif markers:
            kw.update(marker="o", markersize=3)
        ax.plot(c.x, c.y * scale, **kw)
    ax.grid(True, linewidth=0.3)
    ax.legend(fontsize="small")


def _grid(
    panels: Mapping[tuple[str, str], Sequence[Curve]],
    rows: Sequence[str],
    cols: Sequence[str],
    *,
    ylabel: str,
    scale: float,
    title: str,
) -> Any:
    Figure, FigureCanvasAgg = _mpl()
    fig = Figure(figsize=(max(7.0, 5.0 * len(cols)), max(3.6, 2.8 * len(rows))),
                 layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), len(cols), squeeze=False, sharex=True)
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            ax = axes[i][j]
            _draw(ax, panels.get((r, c), ()), scale)
            ax.set_title(f"{COUPLING_TITLES.get(c, c)}, {r} soil")
            if j == 0:
                ax.set_ylabel(ylabel)
            if i == len(rows) - 1:
                ax.set_xlabel("time t (s)")
    _suptitle(fig, title)
    return fig


def _suptitle(fig: Any, title: str) -> None:
    """The figure's title; what follows a " — " (which run) goes on a line of its own so
    that a narrow figure does not cut it."""
    fig.suptitle(title.replace(" — ", "\n"), fontsize="medium")


def fig7_soil_velocity(
    panels: Mapping[tuple[str, str], Sequence[Curve]],
    rows: Sequence[str] = ("soft", "medium", "hard"),
    cols: Sequence[str] = ("x-t", "x-x"),
    title: str = "Soil surface velocity under the mid-track sleeper",
) -> Any:
    """Paper Fig. 7: velocity of the soil surface under the mid-track sleeper (m/s in,
    mm/s plotted); ``panels[(soil, coupling)]`` the curves of that panel."""
    return _grid(panels, rows, cols, ylabel="soil velocity (mm/s)",
                 scale=1e3, title=title)


def fig8_ballast_force(
    panels: Mapping[tuple[str, str], Sequence[Curve]],
    rows: Sequence[str] = ("soft", "medium", "hard"),
    cols: Sequence[str] = ("x-t", "x-x"),
    title: str = "Force of the mid-track sleeper on the soil",
) -> Any:
    """Paper Fig. 8: force of the mid-track sleeper on the soil (N in, kN plotted); X-X
    panels carry the vehicle's and the soil's ballast force."""
    return _grid(panels, rows, cols, ylabel="ballast force on soil (kN)", scale=1e-3,
                 title=title)


def fig9_vehicle_displacement(
    panels: Mapping[str, Sequence[Curve]], cols: Sequence[str] = ("x-t", "x-x"),
    title: str = "Vehicle vertical displacement",
) -> Any:
    """Paper Fig. 9: vehicle vertical displacement q_v (m in, mm plotted), X-T and X-X."""
    Figure, FigureCanvasAgg = _mpl()
    fig = Figure(figsize=(max(7.0, 5.0 * len(cols)), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(cols), squeeze=False, sharey=True)[0]
    for ax, c in zip(axes, cols, strict=True):
        _draw(ax, panels.get(c, ()), 1e3)
        ax.set_title(COUPLING_TITLES.get(c, c))
        ax.set_xlabel("time t (s)")
    axes[0].set_ylabel("vehicle displacement q_v (mm)")
    _suptitle(fig, title)
    return fig


def _plain(value: float, _pos: Any = None) -> str:
    """A tick label in plain numbers: 400, 0.5, 1000 (not 4x10^2)."""
    return f"{value:.10g}"


def plain_log_ticks(ax: Any) -> None:
    """Plain labels on a log y axis: the decades, and 2 and 5 times them when the axis
    spans less than two decades (where few decades would leave it nearly unlabelled)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lo, hi = ax.get_ylim()
    ax.yaxis.set_major_formatter(FuncFormatter(_plain))
    if lo > 0 and hi / lo < 100.0:
        ax.yaxis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))
        ax.yaxis.set_minor_formatter(FuncFormatter(_plain))
    else:
        ax.yaxis.set_minor_formatter(NullFormatter())


def fig_contact_force(curves: Sequence[Curve], title: str) -> Any:
    """The wheel/rail contact force (N in, kN plotted) against time, one curve per run:
    where it is 0 the wheel has lost contact."""
    Figure, FigureCanvasAgg = _mpl()
    fig = Figure(figsize=(7.0, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    _draw(ax, curves, 1e-3)
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("contact force (kN)")
    _suptitle(fig, title)
    return fig


def fig_ppv(
    panels: Sequence[tuple[str, Sequence[Curve]]], *, logy: bool = True, title: str | None = None
) -> Any:
    """Paper Figs. 10-11: PPV (m/s in, mm/s plotted) against distance from the track (m),
    one panel per (title, curves); unstable runs carry a cross in the legend."""
    Figure, FigureCanvasAgg = _mpl()
    fig = Figure(figsize=(max(7.0, 5.0 * len(panels)), 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, max(1, len(panels)), squeeze=False)[0]
    for ax, (name, curves) in zip(axes, panels, strict=False):
        _draw(ax, curves, 1e3, markers=True)
        ax.set_title(name)
        ax.set_xlabel("distance from the track (m)")
        if logy and any(np.all(c.y > 0) for c in curves):
            ax.set_yscale("log")
            plain_log_ticks(ax)
    axes[0].set_ylabel("PPV (mm/s)")
    _suptitle(fig, title or "Peak particle velocity vs distance")
    return fig


def save_figure(
    fig: Any, stem: str | Path, formats: Sequence[str] = ("png", "pdf"), *, dpi: int = 150
) -> list[Path]:
    """Write ``fig`` as ``stem.png`` and ``stem.pdf`` (parents created); returns the paths."""
    base = Path(stem)
    base.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fmt in formats:
        p = base.with_name(f"{base.name}.{fmt}")
        fig.savefig(p, format=fmt, dpi=dpi)
        out.append(p)
    return out
