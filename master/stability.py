"""Instability alarm: an early, evidenced verdict that a co-simulation is blowing up.

A non-iterative (explicit) coupling is a discrete linear map per macro step
for a linear problem; when its spectral radius rho exceeds 1 a spurious mode
grows like rho^n = exp(sigma t), sigma = ln(rho)/H (the paper's Jacobi X-T
at H = 1e-3 s on soft soil, §5 Fig. 7a and §7 Fig. 10). The alarm is fed
once per macro step and looks for that signature in two places.

**Growth of the coupling variables.** For every named series the amplitude
a_n = max_points |value| at t_n is collected in blocks of ``B`` macro steps;
each block keeps its largest amplitude (the envelope) and the time it occurred.
Over the last ``blocks`` blocks (the window, ``window`` seconds or
``window_steps`` macro steps) the log-envelope is fitted by least squares::

    ln a_env(t) ~ c + sigma t                       (growth rate sigma, 1/s)
    ln a_env(t) ~ c' + b t + q t^2                  (curvature q)

and the window is flagged when *all* of the following hold:

* sigma > ``min_rate`` and the growth over the window, exp(sigma T), is at
  least ``growth_factor`` (a sustained, not a marginal, growth);
* the line fits: R^2 >= ``min_r2``;
* the rate is steady: |2 q T| <= ``max_curvature`` * sigma — the slope changes
  by at most that fraction across the window. An exponential has q = 0. A
  transient (a load approaching, a pulse's onset, a wave front) rises with a
  slope that changes: a Gaussian onset decelerates, an algebraic approach
  1/r(t) accelerates; neither passes;
* every envelope in the window is above the series' ``floors`` entry (absolute
  amplitude below which growth is noise; default 0) and non-zero;
* and all that in ``persistence`` consecutive windows (each shifted by one
  block). A transient rising out of a noise floor has an inflection where
  the convex start (noise, then rise) meets the concave top of the bump: one
  or two windows there can look straight. An instability stays straight.

A decaying or bounded oscillation has sigma <= 0 (up to the scatter of the
block maxima) and is never flagged; a block should span at least one period
of the slowest oscillation of interest for the envelope to be one. The
slowest growth flagged is ln(growth_factor)/window: 23 1/s for the default
0.2 s window at H = 1e-3 s (a longer window catches slower growth later).

Limit (tested): within one window nothing tells a genuine exponential from
the far tail of a bump whose rise time is comparable to the window — e.g.
a Gaussian burst seen at less than ~1e-7 of its peak out of a quieter
background. Series that start from exact rest and may see such onsets
should get a ``floors`` entry (a physically negligible amplitude).

**Interface energy.** Given the energy residual R (J; energy created by the
coupling, ``railcosim.master.energy``: R = W_upper - W_lower, the work of each jump of a
held displacement included, so what a zeroth-order hold creates) and the cumulative work
W through the interface as one side sees it, the alarm keeps the exchanged
energy E = sum_n |W_n - W_{n-1}| (the energy that crossed the interface, both
directions) and flags when, after the first window, R > ``energy_bound`` * E:
the coupling has created a sizeable fraction of all the energy it transmitted.
|R| is also tracked as the series ``"energy_residual"`` by the growth test.

A non-finite value in any series is flagged at once. The first verdict that
says unstable is kept (time first detected, variable, rate, evidence).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from railcosim.protocol.variables import VARIABLES

from .config_error import ConfigError
from .state import capture, restore

__all__ = ["AlarmCriteria", "InstabilityAlarm", "Verdict", "coupling_series", "fit_growth"]

#: Suffixes of the two components of a [value, rate] variable (e.g. ground_motion).
PAIR_SUFFIXES = ("q", "dq")


@dataclass(frozen=True)
class AlarmCriteria:
    """Thresholds of the alarm (see module doc); defaults suit the paper's runs.

    ``window`` (s) overrides ``window_steps`` when given. At the paper's
    H = 1e-3 s the default window is 0.2 s in 10 blocks of 20 ms.
    """

    window: float | None = None
    window_steps: int = 200
    blocks: int = 10
    growth_factor: float = 100.0
    min_rate: float = 0.0
    min_r2: float = 0.9
    max_curvature: float = 0.15
    persistence: int = 3
    energy_bound: float = 0.5
    floors: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        checks = (
            ("window", self.window is None or (_finite(self.window) and self.window > 0.0),
             "must be > 0 s"),
            ("blocks", _int(self.blocks) and self.blocks >= 4, "must be an integer >= 4"),
            ("window_steps", _int(self.window_steps) and self.window_steps >= self.blocks,
             f"must be an integer >= blocks = {self.blocks}"),
            ("growth_factor", _finite(self.growth_factor) and self.growth_factor > 1.0,
             "must be > 1"),
            ("min_rate", _finite(self.min_rate) and self.min_rate >= 0.0, "must be >= 0 1/s"),
            ("min_r2", _finite(self.min_r2) and 0.0 <= self.min_r2 <= 1.0, "must be in [0, 1]"),
            ("max_curvature", _finite(self.max_curvature) and self.max_curvature >= 0.0,
             "must be >= 0"),
            ("persistence", _int(self.persistence) and self.persistence >= 1,
             "must be an integer >= 1"),
            ("energy_bound", _finite(self.energy_bound) and self.energy_bound > 0.0,
             "must be > 0"),
        )
        for name, ok, rule in checks:
            if not ok:
                raise ConfigError(f"alarm.{name}: {rule}, got {getattr(self, name)!r}")
        if not isinstance(self.floors, Mapping):
            raise ConfigError(f"alarm.floors: must be a map name -> amplitude, got {self.floors!r}")
        for key, v in self.floors.items():
            if not (_finite(v) and v >= 0.0):
                raise ConfigError(f"alarm.floors.{key}: must be >= 0, got {v!r}")
        object.__setattr__(self, "floors", MappingProxyType(dict(self.floors)))

    def block_steps(self, H: float) -> int:
        """Macro steps per block for macro step ``H`` (at least 1)."""
        steps = self.window_steps if self.window is None else self.window / H
        return max(1, round(steps / self.blocks))


@dataclass(frozen=True)
class Verdict:
    """Stable, or unstable with the evidence.

    ``reason``: "growth" (a coupling variable or |R| grows exponentially),
    "energy" (R > energy_bound * exchanged energy) or "non-finite".
    ``variable``: the series that grows (for "energy": the coupling variable
    with the largest fitted rate, if any has a full window);
    ``rate``: growth rate sigma (1/s) of ``variable`` when measured;
    ``t_detected``: the time of the macro step that raised the alarm;
    ``evidence``: the numbers behind it (fit R^2, curvature, growth factor,
    window start/end, energy ratio).
    """

    stable: bool = True
    reason: str | None = None
    variable: str | None = None
    rate: float | None = None
    t_detected: float | None = None
    evidence: Mapping[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        if self.stable:
            return "stable"
        parts = [f"UNSTABLE ({self.reason}) at t = {self.t_detected:.6g} s"]
        if self.variable is not None:
            parts.append(f"in {self.variable}")
        if self.rate is not None:
            parts.append(f"growth rate {self.rate:.4g} 1/s")
        if "energy_ratio" in self.evidence:
            parts.append(f"energy residual {self.evidence['energy_ratio']:.3g} x exchanged")
        return ", ".join(parts)

    def to_mapping(self) -> dict[str, Any]:
        """Plain data for the results file."""
        return {
            "stable": self.stable,
            "reason": self.reason,
            "variable": self.variable,
            "rate": self.rate,
            "t_detected": self.t_detected,
            "evidence": dict(self.evidence),
            "description": self.describe(),
        }


@dataclass(frozen=True)
class GrowthFit:
    """Least-squares fit of the log-envelope over one window (see module doc)."""

    rate: float  # sigma, 1/s
    r2: float
    curvature: float  # |2 q T| / sigma (inf when sigma <= 0)
    growth: float  # exp(sigma T)
    t_start: float
    t_end: float


def fit_growth(times: np.ndarray, envelope: np.ndarray) -> GrowthFit:
    """Fit ln(envelope) ~ c + sigma t (and a parabola for the curvature)."""
    t = np.asarray(times, dtype=np.float64)
    y = np.log(np.asarray(envelope, dtype=np.float64))
    T = float(t[-1] - t[0])
    tc = (t - t.mean()) / (T if T > 0 else 1.0)  # centred, scaled: a well-conditioned fit
    A1 = np.column_stack([np.ones_like(tc), tc])
    c1, *_ = np.linalg.lstsq(A1, y, rcond=None)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    ss_res = float(np.sum((y - A1 @ c1) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else 0.0
    sigma = float(c1[1]) / (T if T > 0 else 1.0)
    A2 = np.column_stack([np.ones_like(tc), tc, tc * tc])
    c2, *_ = np.linalg.lstsq(A2, y, rcond=None)
    # ln a = ... + q' tc^2 with tc = (t - mean)/T: slope change across the window
    # is 2 q' (tc_end - tc_start) / T per second; relative to sigma:
    dslope = abs(2.0 * float(c2[2]) * float(tc[-1] - tc[0])) / (T if T > 0 else 1.0)
    curvature = dslope / sigma if sigma > 0.0 else math.inf
    growth = math.exp(min(sigma * T, 700.0))
    return GrowthFit(sigma, r2, curvature, growth, float(t[0]), float(t[-1]))


class _Series:
    """Block envelopes of one named amplitude series."""

    def __init__(self, blocks: int):
        self.env: deque[tuple[float, float]] = deque(maxlen=blocks)
        self.count = 0
        self.best = (math.nan, -1.0)  # (time, amplitude) of the current block's maximum
        self.last_fit: GrowthFit | None = None
        self.passed = 0  # consecutive windows that met every growth criterion

    def add(self, t: float, a: float, block_steps: int) -> bool:
        """Add amplitude ``a`` at ``t``; True when a block was completed."""
        if a > self.best[1]:
            self.best = (t, a)
        self.count += 1
        if self.count < block_steps:
            return False
        self.env.append(self.best)
        self.count = 0
        self.best = (math.nan, -1.0)
        return True


class InstabilityAlarm:
    """Fed every macro step; says stable or unstable with the evidence (module doc).

    ::

        alarm = InstabilityAlarm(AlarmCriteria())
        for each macro step:
            verdict = alarm.update(t_next, coupling_series(outputs),
                                   energy_residual=R, interface_work=W_lower)
            if not verdict.stable: stop (unless --keep-going)
    """

    def __init__(self, criteria: AlarmCriteria | None = None):
        self.criteria = criteria or AlarmCriteria()
        self._series: dict[str, _Series] = {}
        self._t_prev: float | None = None
        self._block_steps: int | None = None
        self._n = 0
        self._work_prev: float | None = None
        self.exchanged_energy = 0.0
        self.energy_residual = 0.0
        self._verdict = Verdict()

    def state_dict(self) -> dict[str, Any]:
        """Every attribute but the criteria (the run's configuration), captured generically
        (:mod:`railcosim.master.state`): block envelopes, counters, fits, the verdict."""
        return capture(self, exclude=("criteria",), classes=STATE_CLASSES)

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        restore(self, state, exclude=("criteria",), classes=STATE_CLASSES)

    @property
    def verdict(self) -> Verdict:
        return self._verdict

    @property
    def rates(self) -> dict[str, float]:
        """Latest fitted growth rate (1/s) of every series that has a full window."""
        return {k: s.last_fit.rate for k, s in self._series.items() if s.last_fit is not None}

    def indicator(self) -> str:
        """A short live status for a progress bar, in words: "UNSTABLE"; "checking
        stability" before a full window; "suspect growth (k of n windows)" while a
        variable's growth meets every criterion in k consecutive windows, fewer than the
        ``persistence`` n that make the verdict; else "stable so far". (A start-up
        transient fits large positive rates that fail the other criteria: a rate alone
        would alarm for nothing.)"""
        if not self._verdict.stable:
            return "UNSTABLE"
        if not self.rates:
            return "checking stability"
        passed = max((s.passed for s in self._series.values()), default=0)
        if passed:
            return f"suspect growth ({passed} of {self.criteria.persistence} windows)"
        return "stable so far"

    def update(
        self,
        t: float,
        variables: Mapping[str, Any],
        energy_residual: float | None = None,
        interface_work: float | None = None,
    ) -> Verdict:
        """Macro step ending at ``t`` (s): the coupling variables' values there
        (name -> array, one unit per array), the energy residual R (J) and the
        cumulative interface work W (J)."""
        if not self._verdict.stable:
            return self._verdict
        t = float(t)
        if self._t_prev is not None and not t > self._t_prev:
            raise ConfigError(f"alarm: times must increase, got {t!r} after {self._t_prev!r}")
        if self._block_steps is None and self._t_prev is not None:
            self._block_steps = self.criteria.block_steps(t - self._t_prev)
        self._n += 1
        amplitudes: dict[str, float] = {}
        for name, value in variables.items():
            a = np.asarray(value, dtype=np.float64)
            if not np.all(np.isfinite(a)):
                return self._set(Verdict(False, "non-finite", str(name), None, t))
            amplitudes[str(name)] = float(np.max(np.abs(a))) if a.size else 0.0
        if energy_residual is not None:
            R = float(energy_residual)
            if not math.isfinite(R):
                return self._set(Verdict(False, "non-finite", "energy_residual", None, t))
            self.energy_residual = R
            amplitudes["energy_residual"] = abs(R)
        if interface_work is not None:
            W = float(interface_work)
            if self._work_prev is not None and math.isfinite(W):
                self.exchanged_energy += abs(W - self._work_prev)
            self._work_prev = W
        if self._t_prev is None:  # the first call sets the time origin only
            self._t_prev = t
            return self._verdict
        self._t_prev = t
        verdict = self._growth(t, amplitudes)
        if verdict is None:
            verdict = self._energy(t)
        return self._verdict if verdict is None else self._set(verdict)

    # ---- the two tests ---------------------------------------------------------------

    def _growth(self, t: float, amplitudes: Mapping[str, float]) -> Verdict | None:
        c = self.criteria
        steps = self._block_steps or 1
        for name, a in amplitudes.items():
            s = self._series.get(name)
            if s is None:
                s = self._series[name] = _Series(c.blocks)
            if not s.add(t, a, steps) or len(s.env) < c.blocks:
                continue
            tt = np.array([e[0] for e in s.env])
            env = np.array([e[1] for e in s.env])
            floor = c.floors.get(name, 0.0)
            if np.any(env <= floor) or np.any(env <= 0.0):
                s.last_fit = None
                s.passed = 0
                continue
            fit = fit_growth(tt, env)
            s.last_fit = fit
            growing = (
                fit.rate > c.min_rate
                and fit.growth >= c.growth_factor
                and fit.r2 >= c.min_r2
                and fit.curvature <= c.max_curvature
            )
            s.passed = s.passed + 1 if growing else 0
            if s.passed >= c.persistence:
                return Verdict(
                    False,
                    "growth",
                    name,
                    fit.rate,
                    t,
                    {
                        "r2": fit.r2,
                        "curvature": fit.curvature,
                        "growth_factor": fit.growth,
                        "window_start": fit.t_start,
                        "window_end": fit.t_end,
                        "amplitude": float(env[-1]),
                        # |R| is quadratic in the amplitudes: it grows at twice their rate.
                        "amplitude_rate": fit.rate / 2 if name == "energy_residual" else fit.rate,
                    },
                )
        return None

    def _energy(self, t: float) -> Verdict | None:
        c = self.criteria
        steps = (self._block_steps or 1) * c.blocks
        if self._n <= steps or not self.exchanged_energy > 0.0:
            return None
        ratio = self.energy_residual / self.exchanged_energy
        if ratio <= c.energy_bound:
            return None
        # Name the fastest-growing coupling variable as the likely culprit.
        fits = {
            k: v.last_fit
            for k, v in self._series.items()
            if v.last_fit is not None and k != "energy_residual"
        }
        name = max(fits, key=lambda k: fits[k].rate) if fits else None  # type: ignore[union-attr]
        evidence = {
            "energy_ratio": ratio,
            "energy_residual": self.energy_residual,
            "exchanged_energy": self.exchanged_energy,
        }
        rate = None
        if name is not None:
            rate = fits[name].rate  # type: ignore[union-attr]
            evidence["amplitude_rate"] = rate
        return Verdict(False, "energy", name, rate, t, evidence)

    def _set(self, verdict: Verdict) -> Verdict:
        self._verdict = verdict
        return verdict


#: The classes an alarm's state holds besides plain data (a checkpoint rebuilds them).
STATE_CLASSES: tuple[type, ...] = (_Series, GrowthFit, Verdict)


def coupling_series(
    outputs: Mapping[str, Mapping[str, Any]], *, extra: tuple[str, ...] = ()
) -> dict[str, np.ndarray]:
    """Named amplitude series from one step's outputs ``role -> variable -> array``.

    Only the catalogue's coupling variables (railcosim.protocol.variables) are taken,
    plus any named in ``extra``: solver extras such as receiver histories or
    wheel positions are not coupling variables and some grow by design.
    Variables with a [value, rate] pair per point (e.g. ``ground_motion``
    (n, 2)) are split into ``role:var.q`` and ``role:var.dq`` so that one
    series never mixes units; others are ``role:var``.
    """
    out: dict[str, np.ndarray] = {}
    for role, arrays in outputs.items():
        for var, value in arrays.items():
            spec = VARIABLES.get(var)
            if spec is None and var not in extra:
                continue
            a = np.asarray(value)
            if spec is not None and spec.per_point == (2,) and a.ndim >= 1 and a.shape[-1] == 2:
                for i, suffix in enumerate(PAIR_SUFFIXES):
                    out[f"{role}:{var}.{suffix}"] = a[..., i]
            else:
                out[f"{role}:{var}"] = a
    return out


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)
