"""A tiny exactly solvable Solver for the protocol tests: linear decay per point.

    dx_i/dt = -a x_i + u_i(t),    i = 0..n-1

with u_i the first component of the input variable (``ballast_force`` in
X-T, ``sleeper_motion[:, 0]`` in X-X). For a polynomial input
u(t+s) = c0 + c1 s + c2 s^2 on one macro step the exact solution is

    x(s) = P(s) + (x(0) - P(0)) e^{-a s},
    P(s) = p0 + p1 s + p2 s^2,  p2 = c2/a,  p1 = (c1 - 2 p2)/a,  p0 = (c0 - p1)/a,

(P is the polynomial particular solution: P' = -a P + u). Output
``ground_motion`` = [x, dx/dt] per point. Test hooks in the model:
``step_sleep`` (s) sleeps inside each step (deadlines, Jacobi overlap),
``fail_at_step`` raises SolverFailure on that step (0-based).

Run as a server: ``python proto_decay.py [--bind ...] [--ready-file ...]``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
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
CONFORMANCE_COUPLING = CouplingSpec(
    type="x-t",
    role="lower",
    inputs=("ballast_force",),
    outputs=("ground_motion",),
    input_order=2,
)

_MODEL_KEYS = {"n_points", "rate", "x0", "step_sleep", "fail_at_step"}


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
        description="dx/dt = -a x + u per point, exact (protocol test solver)",
        extra={
            "conformance": {
                "model": CONFORMANCE_MODEL,
                "coupling": CONFORMANCE_COUPLING.to_wire(),
                "H": 0.01,
            }
        },
    )

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        unknown = set(model) - _MODEL_KEYS
        if unknown:
            raise InvalidArgument(
                f"model.{sorted(unknown)[0]}", f"unknown key; known {sorted(_MODEL_KEYS)}"
            )
        n = model.get("n_points", 1)
        if not isinstance(n, int) or not 1 <= n <= 10**6:
            raise InvalidArgument("model.n_points", f"must be an integer in 1..1e6, got {n!r}")
        a = model.get("rate", 1.0)
        if not isinstance(a, int | float) or not 0.0 < a < 1e6:
            raise InvalidArgument("model.rate", f"must be in (0, 1e6) 1/s, got {a!r}")
        self.n = n
        self.a = float(a)
        self.x0 = float(model.get("x0", 0.0))
        self.step_sleep = float(model.get("step_sleep", 0.0))
        self.fail_at_step = model.get("fail_at_step")
        self.x = np.full(n, self.x0)
        self.steps_taken = 0
        return ConfigureResult(
            n_points=n,
            outputs={
                "ground_motion": OutputInfo((n, 2), "m, m/s", "[x, dx/dt] per point"),
                "input_echo": OutputInfo((n,), "N", "the input u at t + H, echoed"),
            },
            point_positions=0.6 * np.arange(n),
            info={"rate": self.a},
        )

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
        if self.step_sleep > 0:
            time.sleep(self.step_sleep)
        c = self._u(inputs)
        self.x = exact_decay(self.x, self.a, c, H)
        u_end = c[0] + (c[1] * H if len(c) > 1 else 0.0) + (c[2] * H * H if len(c) > 2 else 0.0)
        self.steps_taken += 1
        return StepResult(self._outputs(np.asarray(u_end)), microsteps=1, stats={"note": "exact"})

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
