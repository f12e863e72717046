"""Iterative (implicit) coupling within a macro step (beyond the paper).

The paper's co-simulation is explicit: each solver steps once per macro step
with inputs held (ZOH) or extrapolated from outputs up to t_n. With an
``iteration`` in the run configuration every macro step is instead repeated,
with save/restore of both solvers' exact state, until the coupling outputs
at t_{n+1} agree with the ones the inputs were built from:

1. pass 0 is the explicit step (the scheme as usual, inputs extrapolated);
2. after each pass the *iterated* outputs at t_{n+1} -- those a solver
   reads before they are recomputed within the pass
   (:attr:`railcosim.master.schemes.Scheme.iterated_roles`: Jacobi both roles, Gauss-
   Seidel the second one) -- give the residual r = S(x) - x against the
   values x the inputs interpolated through;
3. converged when for every iterated variable |r|_2 <= atol + rtol |S(x)|_2;
   otherwise an acceleration (:mod:`railcosim.master.acceleration`) proposes the next
   x, which becomes the provisional t_{n+1} point of the output history, both
   solvers are restored to t_n and the step is repeated: every input now
   *interpolates* through x (order 0: holds x; 1: the line t_n -> t_{n+1};
   2: the parabola through t_{n-1}, t_n, t_{n+1}).

With order >= 1 the converged coupling is energy-consistent: both sides
see the same interface power at both ends of every step, so the energy
residual (:mod:`railcosim.master.energy`) falls to rounding (tested). Order 0 holds
the t_{n+1} value over the whole step (a backward-Euler interface): first
order and not energy-consistent; prefer order 1 or 2 when iterating.

The converged result is the implicitly coupled solution of the macro step:
the same for Jacobi and Gauss-Seidel (they are two ways to iterate to one
fixed point; tested), with a global error O(H^(k+1)) for input order k and
no coupling instability of the explicit schemes. The accepted outputs are
the last pass's (not the relaxed values), so the record holds what the
solvers computed.

Acceleration weighs each variable by 1 / its magnitude (:class:`InterfaceVector`:
the largest seen so far in the run), so forces in N and motions in m count
alike. A weighted residual that grows by :data:`DIVERGENCE` over the step's
first (both weighted alike, with the current weights: a variable that was
exactly zero at pass 0, as the soil's motion at the first step, is no
divergence when it moves), or turns non-finite, is a :class:`~railcosim.protocol.errors.RunError`
("coupling iteration diverged"); so is, by default, a step still
unconverged after ``max_iterations`` passes (``require_convergence = false``
accepts its last pass with a warning and counts it in the run summary:
accepting unconverged steps can let an unstable iteration run away, which
is why it is not the default). Both solvers must declare rollback (checked
at set-up).

Which acceleration. ``iqn-ils`` (default) suits both schemes. ``aitken``'s
single factor suits Gauss-Seidel; with Jacobi the interface map has
eigenvalues of both signs and one factor cannot damp both (measured on
the oscillator at H = 2 ms: up to 40 passes where iqn-ils needs 5, and it
diverged under an earlier weighting of the variables), so the run warns.
``constant`` with omega = 1 is the plain fixed-point iteration.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from railcosim.protocol.errors import RunError
from railcosim.protocol.solver import COUPLING_ROLES

from .acceleration import ACCELERATIONS, IQNILS
from .config_error import ConfigError, known_keys_only
from .state import StateCaptureError, capture, restore

__all__ = ["DIVERGENCE", "CouplingIteration", "InterfaceVector", "IterationConfig", "PassVerdict"]

log = logging.getLogger(__name__)

#: A residual this many times the macro step's first (relative) one means divergence.
DIVERGENCE = 1e4


@dataclass(frozen=True)
class IterationConfig:
    """How a macro step is iterated (module doc); values checked here, keys named."""

    acceleration: str = "iqn-ils"  # a key of railcosim.master.acceleration.ACCELERATIONS
    max_iterations: int = 20  # passes per macro step, the explicit first one included
    tolerance: float = 1e-8  # relative, per iterated variable
    absolute_tolerance: float = 1e-12  # in the variable's unit: the floor for values ~ 0
    omega: float = 0.5  # constant factor; first factor of aitken and iqn-ils
    require_convergence: bool = True
    reuse: int = 0  # iqn-ils: keep the difference columns of this many past macro steps

    def __post_init__(self) -> None:
        if self.acceleration not in ACCELERATIONS:
            raise ConfigError(
                f"iteration.acceleration: {self.acceleration!r} is not one of "
                f"{sorted(ACCELERATIONS)}"
            )
        m = self.max_iterations
        if isinstance(m, bool) or not isinstance(m, int) or not 2 <= m <= 1000:
            raise ConfigError(f"iteration.max_iterations: must be an integer in 2..1000, got {m!r}")
        for name, lo in (("tolerance", 0.0), ("absolute_tolerance", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                math.isfinite(v) and v > lo
            ):
                raise ConfigError(f"iteration.{name}: must be a finite number > 0, got {v!r}")
        if not self.tolerance < 1.0:
            raise ConfigError(f"iteration.tolerance: must be < 1 (relative), got {self.tolerance}")
        w = self.omega
        if isinstance(w, bool) or not isinstance(w, int | float) or not 0.0 < w <= 2.0:
            raise ConfigError(f"iteration.omega: must be in (0, 2], got {w!r}")
        q = self.reuse
        if isinstance(q, bool) or not isinstance(q, int) or not 0 <= q <= 100:
            raise ConfigError(f"iteration.reuse: must be an integer in 0..100, got {q!r}")
        if q and self.acceleration != "iqn-ils":
            raise ConfigError(
                f"iteration.reuse: only iqn-ils reuses past macro steps, not {self.acceleration!r}"
            )
        if not isinstance(self.require_convergence, bool):
            raise ConfigError(
                f"iteration.require_convergence: must be true or false, "
                f"got {self.require_convergence!r}"
            )

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], prefix: str = "iteration") -> IterationConfig:
        known_keys_only(d, cls, prefix)
        return cls(**dict(d))

    def to_mapping(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def acceleration_object(self) -> Any:
        """A fresh :class:`railcosim.master.acceleration.Acceleration` for this configuration."""
        if self.reuse:  # only iqn-ils has it (checked in __post_init__)
            return IQNILS(self.omega, reuse=self.reuse)
        return ACCELERATIONS[self.acceleration](self.omega)


@dataclass(frozen=True)
class PassVerdict:
    """After one pass: converged?, the relative residual, and the next provisional outputs."""

    converged: bool
    residual: float
    provisional: Mapping[str, Mapping[str, np.ndarray]]


class InterfaceVector:
    """The iterated variables ``(source role, variable)`` as one 1-D vector, with weights.

    A variable's weight is 1 / its magnitude: the largest max |value| seen so
    far in the run (at least the absolute tolerance), so weighted quantities
    stay comparable as the run goes and never blow up a variable that starts
    at zero.
    """

    def __init__(self, keys: tuple[tuple[str, str], ...]):
        self.keys = keys
        self._shapes: dict[tuple[str, str], tuple[int, ...]] = {}
        self._scale: dict[tuple[str, str], float] = {}

    def update_scales(self, values: Mapping[tuple[str, str], np.ndarray], floor: float) -> None:
        for k in self.keys:
            a = np.asarray(values[k], dtype=float)
            self._shapes[k] = a.shape
            size = float(np.max(np.abs(a), initial=0.0))
            self._scale[k] = max(self._scale.get(k, floor), size, floor)

    def pack(self, values: Mapping[tuple[str, str], np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(values[k], dtype=float).ravel() for k in self.keys])

    def weights(self) -> np.ndarray:
        return np.concatenate([np.full(int(np.prod(self._shapes[k])), 1.0 / self._scale[k])
                               for k in self.keys])

    def unpack(self, vec: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
        out, i = {}, 0
        for k in self.keys:
            n = int(np.prod(self._shapes[k]))
            out[k] = vec[i:i + n].reshape(self._shapes[k])
            i += n
        return out


STATE_CLASSES: tuple[type, ...] = (InterfaceVector, *ACCELERATIONS.values())


class CouplingIteration:
    """The per-macro-step iteration state: :meth:`begin`, then :meth:`judge` after each pass."""

    def __init__(self, config: IterationConfig, sources: Mapping[str, Mapping[str, str]],
                 iterated_roles: tuple[str, ...]):
        """``sources[target][var]`` = the role whose output ``var`` feeds ``target``."""
        self.config = config
        self.acceleration = config.acceleration_object()
        # (source, var) -> the target that reads it (first reader; a variable feeds one role)
        self._reader: dict[tuple[str, str], str] = {}
        for target in COUPLING_ROLES:
            for var, src in sources[target].items():
                if src in iterated_roles:
                    self._reader.setdefault((src, var), target)
        if not self._reader:
            raise ValueError("no coupling variable to iterate on")
        self.vector = InterfaceVector(tuple(self._reader))
        self.unconverged_steps = 0
        self.begin()

    def state_dict(self) -> dict[str, Any]:
        """What carries over between macro steps (the variables' scales, the unconverged
        count, the acceleration's kept columns), captured generically
        (:mod:`railcosim.master.state`); the configuration is the run's."""
        return capture(self, exclude=("config",), classes=STATE_CLASSES)

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        acc = state.get("acceleration")
        if type(acc) is not type(self.acceleration):
            raise StateCaptureError(
                f"CouplingIteration: the checkpoint's acceleration is "
                f"{type(acc).__name__}, this run's {type(self.acceleration).__name__}")
        restore(self, state, exclude=("config",), classes=STATE_CLASSES)

    def begin(self) -> None:
        """A new macro step: forget the last one's iterates."""
        self.acceleration.start()
        self._x: dict[tuple[str, str], np.ndarray] | None = None
        self._r0: np.ndarray | None = None  # the step's first residual, in units
        self.passes = 0

    def judge(self, n: int, inputs_sent: Mapping[str, Mapping[str, np.ndarray]],
              outputs: Mapping[str, Mapping[str, np.ndarray]]) -> PassVerdict:
        """Residual of the pass just done; the relaxed provisional outputs if not converged.

        ``inputs_sent[role][var]``: the samples built for each solver, on the points
        of the solver that produced them (what it received, before any mapping onto its
        own points: :attr:`railcosim.master.macro_step.MacroStep.inputs_built`; their last
        sample is the value at t_{n+1} the pass used); ``outputs[role]``: the pass's
        outputs at t_{n+1}. Raises RunError when the iteration diverges.
        """
        cfg = self.config
        self.passes += 1
        if self._x is None:  # pass 0: the values the explicit step's inputs reached at t+H
            x = {k: np.asarray(inputs_sent[reader][k[1]])[-1] for k, reader in self._reader.items()}
        else:
            x = self._x
        s = {k: np.asarray(outputs[k[0]][k[1]], dtype=float) for k in self._reader}
        converged, worst = True, 0.0
        for k in self._reader:
            r = float(np.linalg.norm(s[k] - x[k]))
            size = float(np.linalg.norm(s[k]))
            converged &= r <= cfg.absolute_tolerance + cfg.tolerance * size
            worst = max(worst, r / max(size, cfg.absolute_tolerance))
        xs, ss = self.vector.pack(x), self.vector.pack(s)
        if not (math.isfinite(worst) and np.all(np.isfinite(ss))):
            raise RunError(
                f"coupling iteration diverged: non-finite residual after pass {self.passes}",
                op="step", macro_step=n,
            )
        self.vector.update_scales(s, cfg.absolute_tolerance)
        w = self.vector.weights()
        if self._r0 is None:
            self._r0 = ss - xs
        growth = float(np.linalg.norm((ss - xs) * w))  # in units of the variables' magnitudes
        first = max(float(np.linalg.norm(self._r0 * w)), cfg.tolerance)
        if growth > DIVERGENCE * first:
            factor = growth / first
            raise RunError(
                f"coupling iteration diverged: residual {factor:.3g}x the first pass's after "
                f"pass {self.passes} (relative residual {worst:.3g}; "
                f"{cfg.acceleration}, omega = {cfg.omega:g})",
                op="step", macro_step=n,
            )
        if converged:
            return PassVerdict(True, worst, {})
        nxt = self.vector.unpack(self.acceleration.next(xs, ss, w))
        self._x = nxt
        provisional: dict[str, dict[str, np.ndarray]] = {}
        for (src, var), value in nxt.items():
            provisional.setdefault(src, dict(outputs[src]))[var] = value
        return PassVerdict(False, worst, provisional)

    def give_up(self, n: int, verdict: PassVerdict) -> None:
        """``max_iterations`` passes without convergence: warn (or raise, if required)."""
        cfg = self.config
        msg = (f"coupling iteration did not converge in {cfg.max_iterations} passes: relative "
               f"residual {verdict.residual:.3g} > tolerance {cfg.tolerance:g}")
        if cfg.require_convergence:
            raise RunError(msg + " (iteration.require_convergence)", op="step", macro_step=n)
        self.unconverged_steps += 1
        if self.unconverged_steps == 1:
            log.warning("macro step %d: %s; accepting the last pass (further such steps are "
                        "counted in the run summary)", n, msg)
