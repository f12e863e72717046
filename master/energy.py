"""Interface energy residual: the work each side takes through the coupling, jumps included.

What each side integrates. A solver receives its inputs as a polynomial over [t, t+H]
(:class:`railcosim.protocol.signals.InputSignal`) and integrates its own equations
against it; the energy its equations see coming in through the interface is the work
of the interface force on the motion *that side* uses. With the catalogue's signs
(force f on the lower subsystem, down +; motion q up +) the power of f on a motion q is
f q'. Per side (:attr:`railcosim.master.couplings.CouplingType.POWER`):

* X-T and X-X upper: it owns the coupling element (stiffness k, damping d, declared in
  its configure ``interface``) between its own point (sleeper_motion [q_s, v_s]) and the
  received ground motion u = [q_g, w]:

      f = f_k + f_d,   f_k = k (q_g - q_s),   f_d = d (w - v_s),
      dE_upper/dt = f_k dq_g/dt + f_d w          (E_upper holds the element's k (q_g - q_s)^2 / 2)

  The spring end moves as the displacement channel q_g(tau) of the signal, whose rate
  is the polynomial's derivative, not the velocity channel w: with a zeroth-order hold
  q_g is constant over the step (no work inside it) and jumps at the step start from
  the previous step's end value q_g^- to the new sample q_g^+. Over the jump the solver's
  state does not move, f_k is linear in q_g, and the jump's work is exact:

      J = (f_k(q_g^-) + f_k(q_g^+)) / 2 * (q_g^+ - q_g^-)
        = f_k(q_g^-) dq + k dq^2 / 2,             dq = q_g^+ - q_g^-

  The damper sees the velocity channel, which has no delta: it does no jump work.
  (The ``k dq^2 / 2`` term is always >= 0: energy a hold creates at every step.)
* X-T lower: it receives f(tau) and applies it to its own motion q (ground_motion):
  dE_lower/dt = -f dq/dt. Its motion is continuous, so a jump of f does no work.
* X-X lower: it owns a copy of the element between its own point q and the received
  sleeper motion; its copy's force f = k (q - q_s) + d (v - v_s) acts on it, and its
  account is the soil's own energy (not its copy's): dE_lower/dt = -f dq/dt.

So the total E = E_upper + E_lower (in X-X with the element counted once, in the upper)
changes by

    dE = W_upper - W_lower,    W_upper = sum_n (J_n + int f_k dq_g + f_d w dtau),
                               W_lower = sum_n int f dq,

the residual R = W_upper - W_lower (J) reported: the energy the coupling created (> 0) or
destroyed; 0 monolithically. Both works carry the sign of the energy flowing from the
lower side to the upper one.

Reconstruction inside the step. The master has, of each side, the input polynomial
(exact) and the outputs at both ends. A received motion or force is its polynomial. An
own motion is the cubic Hermite interpolant of its [q, dq/dt] outputs at t and t+H
(its velocity is that cubic's derivative), which is the side's trajectory to
O(H^4). Every integrand is then a polynomial of degree <= 5 in tau, integrated exactly
by 3-point Gauss-Legendre. The residual is therefore exact where the own motions enter
only through their end values, which is the zeroth-order hold of both coupling types
without damping (an X-T lower with a held force: int f dq = f (q(t+H) - q(t)); an upper
with a held q_g: only its jump; damping of the upper: int f_d w = d w (w H - dq_s)), up
to how well the solvers' own integrators conserve energy; and accurate to O(H^4) per
unit time otherwise (the Hermite error of the own motions), which is at least one order
above the coupling error it measures (O(H^(k+1)) for order k). The first step's jump is
measured from the inputs at t0 as each side knows them, the other side's outputs at t0
(:func:`initial_inputs`).

Without a declared element (or without the own motion among the outputs) the side's
force is taken as it is: its input polynomial, or the line between its outputs at t and
t+H, with the jump work f(q_g^-) dq; that misses the k dq^2 / 2 of each jump.

What the master cannot see: how a solver's own integrator applies a jump of its input.
The residual is the work of the signals as sent, so it is the energy change of
subsystems that integrate them as sent. A solver whose microstep dt resolves the step
(dt << H) errs by O(dt) per jump (a trapezoidal or HHT microstep spreads a jump of its
held input over its first microstep: measured 6e-4 of the energy at dt = 6.25 us on
tests/master/test_master_energy_exact.py's vehicle and soil); one that takes a single
microstep of H (the soft soil of the CI mesh at H = 1 ms, explicit or HHT) applies a
held force as something else than a hold, and its energy then differs from R by the
order of R (that test's case with its soil in one HHT microstep per step: by 56 to 64 %).

``power_*`` is the power at t+H as each side exchanges it (force times the velocity
channel); ``exchanged`` is the energy that crossed the interface, both directions,
sum_n |W_lower,n - W_lower,n-1|, and R / exchanged the fraction of it the coupling
created (the run's summary; the instability alarm's energy criterion).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from railcosim.protocol.signals import MAX_ORDER
from railcosim.protocol.solver import COUPLING_ROLES

from .config_error import ConfigError
from .couplings import CouplingType
from .mappings import CouplingMap

__all__ = ["EnergyMonitor", "initial_inputs"]

#: 3-point Gauss-Legendre on [0, 1]: exact for polynomials of degree <= 5.
_GAUSS_S = np.array([0.5 - math.sqrt(15.0) / 10.0, 0.5, 0.5 + math.sqrt(15.0) / 10.0])
_GAUSS_W = np.array([5.0, 8.0, 5.0]) / 18.0


def _hermite(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite basis on [0, 1] for (q0, H v0, q1, H v1): values and d/ds, (len(s), 4)."""
    s2, s3 = s * s, s * s * s
    val = np.column_stack([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2])
    der = np.column_stack([6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s])
    return val, der


def _lagrange(order: int, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange basis on the protocol's nodes j/order (order 0: one constant): values and
    d/ds at ``s`` (in units of H), (len(s), order+1)."""
    if order == 0:
        return np.ones((s.size, 1)), np.zeros((s.size, 1))
    nodes = np.arange(order + 1) / order
    val = np.ones((s.size, order + 1))
    der = np.zeros((s.size, order + 1))
    for i, si in enumerate(nodes):
        others = [m for m in nodes if m != si]
        for m in others:
            val[:, i] *= (s - m) / (si - m)
        for m in others:  # product rule: drop one factor at a time
            term = np.full(s.size, 1.0 / (si - m))
            for mm in others:
                if mm != m:
                    term *= (s - mm) / (si - mm)
            der[:, i] += term
    return val, der


_HERMITE = _hermite(_GAUSS_S)
_LAGRANGE = {k: _lagrange(k, _GAUSS_S) for k in range(MAX_ORDER + 1)}


class _Motion:
    """One motion over the step at the Gauss nodes: displacement ``q``, its rate ``rate``,
    the velocity channel ``v`` (3, n); ``start`` q at t+ (n,), ``end`` q at t+H (n,)."""

    __slots__ = ("end", "q", "rate", "start", "v")

    def __init__(self, q: np.ndarray, rate: np.ndarray, v: np.ndarray, start: np.ndarray,
                 end: np.ndarray):
        self.q, self.rate, self.v, self.start, self.end = q, rate, v, start, end


def _received(samples: np.ndarray, H: float) -> _Motion:
    """A received [q, v] signal: its polynomial (exact)."""
    y = np.asarray(samples, dtype=np.float64)
    k = y.shape[0] - 1
    val, der = _LAGRANGE[k]
    flat = y.reshape(k + 1, -1, 2)
    q = val @ flat[:, :, 0]
    rate = (der @ flat[:, :, 0]) / H
    v = val @ flat[:, :, 1]
    end = flat[-1, :, 0]  # node k is t+H (k >= 1); order 0 holds its one sample
    return _Motion(q, rate, v, flat[0, :, 0], end)


def _own(start: np.ndarray, end: np.ndarray, H: float) -> _Motion:
    """An own [q, dq/dt] output at t and t+H: the cubic Hermite interpolant."""
    a = np.asarray(start, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(end, dtype=np.float64).reshape(-1, 2)
    val, der = _HERMITE
    ends = np.concatenate((a, b), axis=1).T  # (4, n): q0, v0, q1, v1
    scale = np.array([1.0, H, 1.0, H])
    q = (val * scale) @ ends
    rate = (der * (scale / H)) @ ends
    return _Motion(q, rate, rate, a[:, 0], b[:, 0])


def initial_inputs(
    coupling: CouplingType,
    initial: Mapping[str, Mapping[str, np.ndarray]],
    mapping: CouplingMap | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """The inputs at t0 as each side knows them: the other side's outputs at t0, mapped
    onto its points (the value the first step's jump is measured from)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for role in COUPLING_ROLES:
        out[role] = {}
        for var, source in coupling.sources(role).items():
            value = np.asarray(initial[source][var], dtype=np.float64)
            if mapping is not None:
                value = mapping.apply(source, var, value, axis=0)
            out[role][var] = value
    return out


class EnergyMonitor:
    """The interface works and the residual R (module doc), one macro step at a time.

    ``elements``: role -> the coupling element its configure ``interface`` declared
    (``{"stiffness": N/m, "damping": N s/m}``); a role whose power term computes the
    element's force uses its own, else the upper's. ``initial``: :func:`initial_inputs`
    (None: the first step's inputs start where the sides were). The state
    (:meth:`state_dict`) is plain data.
    """

    def __init__(
        self,
        coupling: CouplingType,
        elements: Mapping[str, Mapping[str, float]] | None = None,
        initial: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    ):
        self.coupling = coupling
        declared = {r: dict(e) for r, e in (elements or {}).items() if e}
        self.elements: dict[str, dict[str, float]] = {}
        for role in COUPLING_ROLES:
            element = declared.get(role) or declared.get("upper")
            if element is not None:
                self.elements[role] = _checked_element(role, element)
        self.work = dict.fromkeys(COUPLING_ROLES, 0.0)
        self.jump_work = dict.fromkeys(COUPLING_ROLES, 0.0)
        self.exchanged = 0.0
        #: role -> the displacement its received motion ended the last step with
        self.previous: dict[str, np.ndarray] = {}
        for role in COUPLING_ROLES:
            var, source = coupling.POWER[role].velocity
            if source == "input" and initial is not None and var in initial.get(role, {}):
                self.previous[role] = np.asarray(initial[role][var], dtype=np.float64
                                                 ).reshape(-1, 2)[:, 0].copy()

    @property
    def residual(self) -> float:
        return self.work["upper"] - self.work["lower"]

    @property
    def created_fraction(self) -> float:
        """R / exchanged energy (NaN before any energy crossed)."""
        return self.residual / self.exchanged if self.exchanged > 0.0 else math.nan

    def state_dict(self) -> dict[str, Any]:
        """The running state, plain data (a checkpoint)."""
        return {"work": dict(self.work), "jump_work": dict(self.jump_work),
                "exchanged": self.exchanged,
                "previous": {r: v.copy() for r, v in self.previous.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.work = {r: float(state["work"][r]) for r in COUPLING_ROLES}
        self.jump_work = {r: float(state["jump_work"][r]) for r in COUPLING_ROLES}
        self.exchanged = float(state["exchanged"])
        self.previous = {r: np.array(v, dtype=np.float64) for r, v in state["previous"].items()}

    def update(
        self,
        t: float,
        H: float,
        inputs: Mapping[str, Mapping[str, np.ndarray]],
        outputs_start: Mapping[str, Mapping[str, np.ndarray]],
        outputs_end: Mapping[str, Mapping[str, np.ndarray]],
    ) -> dict[str, float]:
        """Add macro step [t, t+H]; returns the step's end powers and the running works."""
        rec: dict[str, float] = {}
        for role in COUPLING_ROLES:
            at_end = {v: s[-1] for v, s in inputs[role].items()}
            p1 = self.coupling.interface_power(role, at_end, outputs_end[role])
            w = self._step_work(role, H, inputs[role], outputs_start[role], outputs_end[role])
            if role == "lower":
                self.exchanged += abs(w)
            self.work[role] += w
            rec[f"power_{role}"] = p1
            rec[f"work_{role}"] = self.work[role]
        rec["residual"] = self.residual
        return rec

    # ---- one side, one step -------------------------------------------------------------

    def _motion(self, ref: tuple[str, str], H: float, inputs: Mapping[str, np.ndarray],
                start: Mapping[str, np.ndarray], end: Mapping[str, np.ndarray]) -> _Motion:
        var, source = ref
        if source == "input":
            return _received(inputs[var], H)
        return _own(start[var], end[var], H)

    def _step_work(self, role: str, H: float, inputs: Mapping[str, np.ndarray],
                   start: Mapping[str, np.ndarray], end: Mapping[str, np.ndarray]) -> float:
        """The work ``role`` took (upper) or gave (lower) over [t, t+H], jump included."""
        term = self.coupling.POWER[role]
        m = self._motion(term.velocity, H, inputs, start, end)
        jump = None
        if term.velocity[1] == "input":
            prev = self.previous.get(role)
            jump = None if prev is None else m.start - prev
            self.previous[role] = m.end.copy()
        element = self.elements.get(role)
        law = term.element
        if law is not None and element is not None and all(
                _present(ref, inputs, start, end) for ref in law):
            lower = m if law[0] == term.velocity else self._motion(law[0], H, inputs, start, end)
            upper = m if law[1] == term.velocity else self._motion(law[1], H, inputs, start, end)
            k, d = element["stiffness"], element["damping"]
            # spring on the displacement's rate, damper on the velocity channel
            w = H * k * float(np.einsum("j,jn,jn->", _GAUSS_W, lower.q - upper.q, m.rate))
            if d != 0.0:
                w += H * d * float(np.einsum("j,jn,jn->", _GAUSS_W, lower.v - upper.v, m.v))
            if jump is not None and np.any(jump):
                # f_k at the jump's midpoint: the moving end halfway, the other one still
                mid = m.start - 0.5 * jump
                if law[0] == term.velocity:
                    fk_mid = k * (mid - upper.start)
                else:
                    fk_mid = k * (lower.start - mid)
                w += self._jump(role, fk_mid, jump)
            return w
        var, source = term.force
        if source == "input":
            samples = np.asarray(inputs[var], dtype=np.float64)
            val, _ = _LAGRANGE[samples.shape[0] - 1]
            f = val @ samples.reshape(samples.shape[0], -1)
            f_before = samples[0].reshape(-1)
        else:
            f0 = np.asarray(start[var], dtype=np.float64).reshape(-1)
            f1 = np.asarray(end[var], dtype=np.float64).reshape(-1)
            f = np.outer(1.0 - _GAUSS_S, f0) + np.outer(_GAUSS_S, f1)
            f_before = f0  # computed with the previous step's input
        w = H * float(np.einsum("j,jn,jn->", _GAUSS_W, f, m.rate))
        if jump is not None and np.any(jump):
            w += self._jump(role, f_before, jump)
        return w

    def _jump(self, role: str, force: np.ndarray, jump: np.ndarray) -> float:
        j = float(force @ jump)
        self.jump_work[role] += j
        return j


def _present(ref: tuple[str, str], inputs: Mapping[str, np.ndarray],
             start: Mapping[str, np.ndarray], end: Mapping[str, np.ndarray]) -> bool:
    var, source = ref
    return var in inputs if source == "input" else (var in start and var in end)


def _checked_element(role: str, element: Mapping[str, float]) -> dict[str, float]:
    """The element's stiffness and damping (absent: 0) as floats; ConfigError naming a
    bad one."""
    out = {}
    for key in ("stiffness", "damping"):
        v = element.get(key, 0.0)
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                and v >= 0.0):
            raise ConfigError(f"energy monitor: elements.{role}.{key}: the coupling element's "
                              f"{key} must be a finite number >= 0, got {v!r}")
        out[key] = float(v)
    return out
