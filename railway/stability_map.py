"""The stability map of a scenario before any run: rho of the linearised co-simulation map.

For every combination of macro step H, scheme, coupling type and soil integrator,
:class:`railcosim.monolithic.cosim_map.CosimMap` builds the non-iterative,
zeroth-order-hold co-simulation of the scenario's own vehicle and soil models as one
linear map per macro step, z_{n+1} = T z_n, and
:func:`railcosim.monolithic.cosim_map.growth_spectrum` finds its dominant eigenvalues
matrix-free. A row of the map gives::

    rho        the spectral radius of T (largest |lambda|), leaving out the neutral
               drift modes (below)
    sigma      ln(rho) / H (1/s): an unstable mode grows like exp(sigma t), the rate
               the instability alarm of ``railcosim run`` (railcosim.master.stability)
               measures
    frequency  of that mode, |arg lambda| / (2 pi H) (Hz)
    verdict    "unstable" when sigma > ``resolution`` (default 0.5 1/s), "stable" when
               not, "unresolved" when ARPACK did not converge within ``max_steps``

A soil box held only by absorbing dashpots has neutral static modes (lambda = 1 at
0 Hz: no stiffness holds its rigid drift), several of them; such a multiple eigenvalue
of a non-normal map is found only to about the square root of ARPACK's tolerance
(1e-2 on T^m over 10 ms: |sigma| up to 1 1/s). Modes under :data:`DRIFT_FREQUENCY` with
|sigma| <= :data:`DRIFT` are therefore counted neutral and left out of rho (when all
found are neutral, rho is theirs: 1 to that accuracy). The ``resolution`` is far below
the slowest growth the alarm flags (ln(growth_factor) / window: 23 1/s with its defaults
at H = 1e-3 s), and above the accuracy of an isolated mode's sigma (about tol / span =
0.01 1/s).

::

    from railcosim.railway.stability_map import stability_map
    table = stability_map("scenarios/ci.toml", macro_steps=[1e-3, 1e-4])
    print(table.format())
    table.write_csv("map.csv"); table.figure("map.png")   # the figure: the 'plots' extra

What the map is of: the bundled vehicle server's model linearised at its static state
(Hertz contact replaced by its tangent stiffness) and the bundled soil server's own
integrator objects, on the scenario's mesh; order 0 only (:data:`ORDERS`); the
scenario's Gauss-Seidel ``first``; explicit coupling (an ``[iteration]`` section is
not part of the map: ``iterated`` says the scenario has one). The cost is that of the
macro steps ARPACK applies (``steps``, ``seconds`` per row): a few thousand for a
stable map at H = 1e-3 s, ten times more at 1e-4 s, a few hundred for an unstable one.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .scenario import Scenario, load_scenario

__all__ = [
    "COUPLINGS",
    "INTEGRATORS",
    "ORDERS",
    "SCHEMES",
    "StabilityCase",
    "StabilityMap",
    "StabilityMapError",
    "StabilityRow",
    "default_macro_steps",
    "format_header",
    "format_row",
    "stability_map",
]

SCHEMES = ("jacobi", "gauss-seidel")
COUPLINGS = ("x-t", "x-x")
#: The bundled soil's integrators (railcosim.soil_server.solver.INTEGRATORS).
INTEGRATORS = ("explicit", "hht")
#: Input orders the map is of: zeroth-order hold only (railcosim.monolithic.cosim_map).
ORDERS = (0,)
#: Growth rate (1/s) at or below which a mode is neutral (module doc).
RESOLUTION = 0.5
#: Neutral drift modes: growth rate within DRIFT (1/s) of 0 at under DRIFT_FREQUENCY (Hz).
DRIFT = 2.0
DRIFT_FREQUENCY = 0.5
#: The macro steps of a map by default: the scenario's H times these.
DEFAULT_FACTORS = (0.5, 1.0, 2.0)
VERDICTS = ("stable", "unstable", "unresolved")
CSV_FIELDS = ("macro_step", "scheme", "coupling", "integrator", "rho", "sigma", "frequency",
              "verdict", "steps", "seconds")


class StabilityMapError(InvalidArgument):
    """A bad option of the map; ``field`` names it: macro_step, scheme, coupling,
    integrator, order, max_steps, resolution, or the scenario's soil."""


@dataclass(frozen=True)
class StabilityCase:
    """One combination: macro step (s), scheme, coupling type, soil integrator."""

    macro_step: float
    scheme: str
    coupling: str
    integrator: str


@dataclass(frozen=True)
class StabilityRow:
    """One row of the map (module doc); ``steps`` macro steps applied in ``seconds``."""

    case: StabilityCase
    rho: float
    sigma: float
    frequency: float
    verdict: str
    steps: int
    seconds: float

    @property
    def stable(self) -> bool:
        return self.verdict == "stable"

    def as_dict(self) -> dict[str, Any]:
        c = self.case
        return {"macro_step": c.macro_step, "scheme": c.scheme, "coupling": c.coupling,
                "integrator": c.integrator, "rho": self.rho, "sigma": self.sigma,
                "frequency": self.frequency, "verdict": self.verdict, "steps": self.steps,
                "seconds": self.seconds}


@dataclass(frozen=True)
class StabilityMap:
    """The rows of one scenario's map, in the order computed."""

    scenario: str
    rows: tuple[StabilityRow, ...]
    resolution: float = RESOLUTION
    iterated: bool = False

    def row(self, macro_step: float, scheme: str, coupling: str, integrator: str
            ) -> StabilityRow:
        for r in self.rows:
            c = r.case
            if (c.scheme, c.coupling, c.integrator) == (scheme, coupling, integrator) and (
                    math.isclose(c.macro_step, macro_step, rel_tol=1e-9)):
                return r
        raise KeyError((macro_step, scheme, coupling, integrator))

    def format(self) -> str:
        """The table as text: a header, one line per row."""
        return "\n".join([format_header(), *(format_row(r) for r in self.rows)])

    def write_csv(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
            w.writeheader()
            for r in self.rows:
                w.writerow(r.as_dict())
        return p

    def figure(self, path: str | Path) -> Path:
        """sigma against H, one line per scheme, coupling and integrator, the stability
        limit sigma = 0 marked; needs matplotlib (the 'plots' extra:
        :class:`railcosim.railway.plots.PlotsUnavailableError` without it)."""
        from .plots import _mpl

        Figure, Canvas = _mpl()
        fig = Figure(figsize=(7.0, 4.5))
        Canvas(fig)
        ax = fig.add_subplot(1, 1, 1)
        groups: dict[tuple[str, str, str], list[StabilityRow]] = {}
        for r in self.rows:
            groups.setdefault((r.case.scheme, r.case.coupling, r.case.integrator), []).append(r)
        for (scheme, coupling, integ), rows in groups.items():
            rows = sorted(rows, key=lambda r: r.case.macro_step)
            ls = "-" if coupling == "x-t" else "--"
            mk = "o" if integ == "hht" else "s"
            ax.plot([r.case.macro_step for r in rows], [r.sigma for r in rows], ls,
                    marker=mk, label=f"{scheme} {coupling.upper()} {integ}")
            for r in rows:
                if not r.stable:
                    ax.plot(r.case.macro_step, r.sigma, "x", color="red", markersize=10)
        ax.axhline(self.resolution, color="red", lw=0.8, ls=":",
                   label=f"stability limit (sigma = {self.resolution:g} 1/s)")
        ax.set_xscale("log")
        ax.set_xlabel("macro step H (s)")
        ax.set_ylabel("growth rate sigma = ln(rho)/H (1/s)")
        ax.set_title(f"{self.scenario}: linearised co-simulation map (x: unstable)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=120)
        return p


def format_header() -> str:
    """The header line of :meth:`StabilityMap.format`."""
    return (f"{'H (s)':>9}  {'scheme':<12}  {'coupling':<8}  {'integrator':<10}  "
            f"{'rho':>10}  {'sigma (1/s)':>11}  {'f (Hz)':>7}  verdict")


def format_row(r: StabilityRow) -> str:
    """One row of :meth:`StabilityMap.format`."""
    c = r.case
    return (f"{c.macro_step:>9.3g}  {c.scheme:<12}  {c.coupling:<8}  {c.integrator:<10}  "
            f"{r.rho:>10.6f}  {r.sigma:>+11.2f}  {r.frequency:>7.1f}  {r.verdict}")


def default_macro_steps(H: float) -> tuple[float, ...]:
    """The scenario's macro step and a few around it (:data:`DEFAULT_FACTORS`)."""
    return tuple(f * H for f in DEFAULT_FACTORS)


def _choices(field: str, given: Iterable[str] | None, allowed: Sequence[str]
             ) -> tuple[str, ...]:
    if isinstance(given, str):
        given = (given,)
    values = tuple(allowed) if given is None else tuple(dict.fromkeys(given))
    if not values:
        raise StabilityMapError(field, f"at least one of {list(allowed)}")
    for v in values:
        if v not in allowed:
            raise StabilityMapError(field, f"must be one of {list(allowed)}, got {v!r}")
    return values


def _macro_steps(given: Iterable[float] | None, H: float) -> tuple[float, ...]:
    if isinstance(given, int | float):
        given = (given,)
    values = default_macro_steps(H) if given is None else tuple(given)
    if not values:
        raise StabilityMapError("macro_step", "at least one macro step")
    for h in values:
        if isinstance(h, bool) or not isinstance(h, int | float) or not (
                math.isfinite(h) and h > 0.0):
            raise StabilityMapError("macro_step", f"must be > 0 s, got {h!r}")
    return tuple(float(h) for h in dict.fromkeys(values))


def _soil(sc: Scenario, integrator: str) -> Any:
    soil = sc.with_overrides(soil_integrator=integrator).soil
    if soil is None:
        raise StabilityMapError(
            "soil", "the map is of the bundled soil server's model; this scenario's soil is "
            "a remote or third-party solver ([endpoints] soil, or another soil solver)")
    return soil


def stability_map(
    scenario: str | Path | Scenario,
    *,
    macro_steps: Iterable[float] | None = None,
    schemes: Iterable[str] | None = None,
    couplings: Iterable[str] | None = None,
    integrators: Iterable[str] | None = None,
    order: int | None = None,
    resolution: float = RESOLUTION,
    max_steps: int = 200_000,
    on_row: Callable[[StabilityRow], None] | None = None,
) -> StabilityMap:
    """The stability map of ``scenario`` (module doc) over every combination of
    ``macro_steps`` (s; default :func:`default_macro_steps` of the scenario's),
    ``schemes``, ``couplings`` and soil ``integrators`` (default: all of each).
    ``order``: the input order (default the scenario's), 0 only (:data:`ORDERS`);
    ``max_steps``: the macro steps one row may apply; ``on_row`` is called with each
    row as it is done. Raises :class:`StabilityMapError` naming a bad option, and the
    scenario's :class:`~.scenario.ScenarioError` for a bad file."""
    from railcosim.monolithic.cosim_map import CosimMap

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    order = sc.run.order if order is None else order
    if isinstance(order, bool) or order not in ORDERS:
        raise StabilityMapError(
            "order", f"the map is of zeroth-order hold only (order {list(ORDERS)}): a higher "
            f"order extrapolates from outputs its state does not hold; got {order!r}")
    if not (isinstance(resolution, int | float) and math.isfinite(resolution)
            and resolution > 0.0):
        raise StabilityMapError("resolution", f"must be > 0 1/s, got {resolution!r}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise StabilityMapError("max_steps", f"must be an integer >= 1, got {max_steps!r}")
    hs = _macro_steps(macro_steps, sc.run.macro_step)
    schemes_ = _choices("scheme", schemes, SCHEMES)
    couplings_ = _choices("coupling", couplings, COUPLINGS)
    integrators_ = _choices("integrator", integrators, INTEGRATORS)
    first = "upper" if sc.run.first == "vehicle" else "lower"
    rows = []
    for integ in integrators_:
        soil = _soil(sc, integ)
        for h in hs:
            for scheme in schemes_:
                for coupling in couplings_:
                    t0 = time.perf_counter()
                    cmap = CosimMap(sc.vehicle_model, soil, coupling, scheme, h, first=first)
                    g = cmap.growth(max_steps=max_steps)
                    rows.append(_row(StabilityCase(h, scheme, coupling, integ), g,
                                     resolution, t0))
                    if on_row is not None:
                        on_row(rows[-1])
    return StabilityMap(sc.name, tuple(rows), resolution, sc.iteration is not None)


def _row(case: StabilityCase, g: Any, resolution: float, t0: float) -> StabilityRow:
    """The row of one growth spectrum: its leading mode that is not a neutral drift mode
    (:data:`DRIFT`), or, when all found are, the largest of those."""
    spec = g.spectrum
    if len(spec.eigenvalues) == 0:  # ARPACK gave up before any eigenvalue converged
        return StabilityRow(case, math.nan, math.nan, math.nan, "unresolved", g.steps,
                            time.perf_counter() - t0)
    rates, freqs = spec.rates, spec.frequencies
    neutral = (freqs < DRIFT_FREQUENCY) & (np.abs(rates) <= DRIFT)
    i = int(np.argmin(neutral)) if not neutral.all() else 0  # sorted by modulus
    sigma = float(rates[i])
    # A converged eigenvalue outside is unstable whether the rest converged or not.
    verdict = ("unstable" if sigma > resolution and not neutral[i]
               else "stable" if g.converged else "unresolved")
    return StabilityRow(case, float(abs(spec.eigenvalues[i])), sigma, float(freqs[i]),
                        verdict, g.steps, time.perf_counter() - t0)
