"""A tiny exactly solvable Solver for the protocol tests: linear decay per point.

    dx_i/dt = -a x_i + u_i(t),    i = 0..n-1

with u_i the first component of the input variable (``ballast_force`` in
X-T, ``sleeper_motion[:, 0]`` in X-X). For a polynomial input
u(t+s) = c0 + c1 s + c2 s^2 on one macro step the exact solution is

    x(s) = P(s) + (x(0) - P(0)) e^{-a s},
    P(s) = p0 + p1 s + p2 s^2,  p2 = c2/a,  p1 = (c1 - 2 p2)/a,  p0 = (c0 - p1)/a,

(P is the polynomial particular solution: P' = -a P + u). Output
``ground_motion`` = [x, dx/dt] per point. Test hooks in the model:
``step_sleep`` (s) sleeps inside each step (deadlines, Jacobi overlap), in
microsteps of 10 ms between which it checks whether the server is stopping
(Solver rule 11), ``fail_at_step`` raises SolverFailure on that step (0-based). The model's JSON
Schema (:data:`DECAY_SCHEMA`) is published in hello and ``validate`` checks
exactly what configure checks, so the conformance kit's validate and schema
rules pass here and each broken variant (proto_broken.py) breaks one of them.

Run as a server: ``python proto_decay.py [--bind ...] [--ready-file ...]``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from railcosim.protocol import schema
from railcosim.protocol.errors import InvalidArgument, SolverFailure
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import (
    Capabilities,
    ConfigureResult,
    CouplingSpec,
    OutputInfo,
    Solver,
    StepResult,
)

CONFORMANCE_MODEL = {"n_points": 3, "rate": 2.0, "x0": 0.5}
MICROSTEP_SLEEP = 0.01  # s: the longest stretch of step_sleep between two interrupt checks
CONFORMANCE_COUPLING = CouplingSpec(
    type="x-t",
    role="lower",
    inputs=("ballast_force",),
    outputs=("ground_motion",),
    input_order=2,
)

DECAY_SCHEMA = schema.obj(
    {
        "n_points": schema.integer("coupling points", minimum=1, maximum=10**6, default=1),
        "rate": schema.number("decay rate a", unit="1/s", exclusive_minimum=0.0,
                              exclusive_maximum=1e6, default=1.0),
        "x0": schema.number("initial x of every point", unit="m", default=0.0),
        "step_sleep": schema.number("sleep inside every step (test hook)", unit="s",
                                    minimum=0.0, default=0.0),
        "fail_at_step": schema.integer("0-based step that fails (test hook)", minimum=0),
    },
    "dx/dt = -a x + u per point",
)
_MODEL_KEYS = set(DECAY_SCHEMA["properties"])


@dataclass(frozen=True)
class DecayModel:
    """The parsed model (every field checked as :data:`DECAY_SCHEMA` says)."""

    n: int
    a: float
    x0: float
    step_sleep: float
    fail_at_step: int | None


def _number(model: Mapping[str, Any], key: str, default: float) -> float:
    v = model.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InvalidArgument(f"model.{key}", f"must be a finite number, got {v!r}")
    return float(v)


def _integer(model: Mapping[str, Any], key: str, lo: int, hi: float) -> int | None:
    v = model.get(key)
    if v is None and key not in model:
        return None
    if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            and float(v).is_integer() and lo <= v <= hi):
        raise InvalidArgument(f"model.{key}", f"must be an integer in {lo}..{hi:g}, got {v!r}")
    return int(v)


def exact_decay(x0: np.ndarray, a: float, coeffs: np.ndarray, s: float) -> np.ndarray:
    """x(s) for dx/dt = -a x + sum_m coeffs[m] s^m (module docstring)."""
    c = np.zeros((3, *x0.shape))
    c[: coeffs.shape[0]] = coeffs
    p2 = c[2] / a
    p1 = (c[1] - 2.0 * p2) / a
    p0 = (c[0] - p1) / a
    return p0 + p1 * s + p2 * s * s + (x0 - p0) * math.exp(-a * s)


class DecaySolver(Solver):
    CAPABILITIES = Capabilities(
        name="decay",
        version="1.0",
        coupling={"x-t": ("lower",), "x-x": ("lower",)},
        input_orders=(0, 1, 2),
        rollback=True,
        checkpoint=True,
        description="dx/dt = -a x + u per point, exact (protocol test solver)",
        model_schema=DECAY_SCHEMA,
        extra={
            "conformance": {
                "model": CONFORMANCE_MODEL,
                "coupling": CONFORMANCE_COUPLING.to_wire(),
                "H": 0.01,
            }
        },
    )

    def _parse(self, model: Mapping[str, Any]) -> DecayModel:
        """Every model check (configure and validate share it), each naming its field."""
        unknown = set(model) - _MODEL_KEYS
        if unknown:
            raise InvalidArgument(
                f"model.{sorted(unknown)[0]}", f"unknown key; known {sorted(_MODEL_KEYS)}"
            )
        n = _integer(model, "n_points", 1, 10**6)
        a = _number(model, "rate", 1.0)
        if not self._rate_ok(a):
            raise InvalidArgument("model.rate", f"must be in (0, 1e6) 1/s, got {a!r}")
        sleep = _number(model, "step_sleep", 0.0)
        if sleep < 0.0:
            raise InvalidArgument("model.step_sleep", f"must be >= 0 s, got {sleep!r}")
        return DecayModel(1 if n is None else n, a, _number(model, "x0", 0.0), sleep,
                          _integer(model, "fail_at_step", 0, math.inf))

    @staticmethod
    def _rate_ok(a: float) -> bool:
        return 0.0 < a < 1e6

    def _result(self, m: DecayModel, coupling: CouplingSpec | None) -> ConfigureResult:
        # A lower solver builds its side from the upper's points: here, one x per point.
        iface = coupling.interface if coupling is not None else None
        if iface is not None and iface.n_points != m.n:
            raise InvalidArgument(
                "coupling.interface.coordinates",
                f"{iface.n_points} coupling points declared, the model has {m.n}",
            )
        n = m.n
        return ConfigureResult(
            n_points=n,
            outputs={
                "ground_motion": OutputInfo((n, 2), "m, m/s", "[x, dx/dt] per point"),
                "input_echo": OutputInfo((n,), "N", "the input u at t + H, echoed"),
            },
            point_positions=0.6 * np.arange(n),
            info={"rate": m.a},
        )

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        return self._result(self._parse(model), coupling)

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        m = self._parse(model)
        result = self._result(m, coupling)
        self.n = m.n
        self.a = m.a
        self.x0 = m.x0
        self.step_sleep = m.step_sleep
        self.fail_at_step = m.fail_at_step
        self.x = np.full(m.n, self.x0)
        self.steps_taken = 0
        return result

    def _u(self, inputs: Mapping[str, InputSignal]) -> np.ndarray:
        sig = next(iter(inputs.values()))
        c = sig.coefficients()
        return c if c.ndim == 2 else c[..., 0]

    def _outputs(self, u_end: np.ndarray) -> dict[str, np.ndarray]:
        gm = np.stack([self.x, -self.a * self.x + u_end], axis=1)
        return {"ground_motion": gm, "input_echo": u_end.copy()}

    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]:
        self.x = np.full(self.n, self.x0)
        return self._outputs(np.zeros(self.n))

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        if self.fail_at_step is not None and self.steps_taken == self.fail_at_step:
            raise SolverFailure("deliberate failure (model.fail_at_step)", t=t)
        self._sleep(self.step_sleep)
        c = self._u(inputs)
        self.x = exact_decay(self.x, self.a, c, H)
        u_end = c[0] + (c[1] * H if len(c) > 1 else 0.0) + (c[2] * H * H if len(c) > 2 else 0.0)
        self.steps_taken += 1
        return StepResult(self._outputs(np.asarray(u_end)), microsteps=1, stats={"note": "exact"})

    def _sleep(self, seconds: float) -> None:
        """``seconds`` of "work" in microsteps of at most 10 ms, checking between them."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.check_interrupted()
            time.sleep(min(MICROSTEP_SLEEP, left))

    def _save_impl(self) -> Any:
        return (self.x.copy(), self.steps_taken)

    def _restore_impl(self, state: Any) -> None:
        x, steps = state
        self.x = x.copy()
        self.steps_taken = steps

    def _finalize_impl(self) -> dict[str, Any]:
        return {"final_x_norm": float(np.linalg.norm(self.x))}


def main() -> None:
    from railcosim.protocol.serve_cli import make_serve_command

    make_serve_command("decay", DecaySolver, "Serve the protocol-test decay solver.")()


if __name__ == "__main__":
    main()
