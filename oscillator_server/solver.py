"""One mass of the two-mass oscillator as a :class:`~railcosim.protocol.solver.Solver`.

Roles (railcosim.protocol.variables vocabulary, n_points = 1, x positive upward):

======  =====  ====================  =====================================
type    role   inputs                outputs
======  =====  ====================  =====================================
x-t     upper  ground_motion [x2,v2] ballast_force, sleeper_motion [x1,v1]
x-t     lower  ballast_force f       ground_motion [x2, v2]
x-x     upper  ground_motion [x2,v2] ballast_force, sleeper_motion [x1,v1]
x-x     lower  sleeper_motion        ground_motion, soil_ballast_force
======  =====  ====================  =====================================

``ballast_force`` is the coupling element's force on mass 2, positive
downward: f = kc (x2 - x1) + dc (v2 - v1). Equations of each side::

    upper:      m1 x1'' = -k1 x1 - d1 x1' + kc (x2(t) - x1) + dc (v2(t) - x1')
    lower x-t:  m2 x2'' = -k2 x2 - d2 x2' - f(t)
    lower x-x:  m2 x2'' = -k2 x2 - d2 x2' - kc (x2 - x1(t)) - dc (x2' - v1(t))

Exact integration over a macro step: every input channel is a polynomial
u(t + s) = sum_m c_m s^m (m <= k, :meth:`InputSignal.coefficients`), which
is the solution of the chain u' = u1, u1' = u2, ..., u_k' = 0 with
u_m(0) = m! c_m. Appending those chains to q = [x, v] gives an autonomous
linear system z' = M z, so z(H) = expm(M H) z(0) holds to rounding; the
matrix exponential is computed once per (H, k). A co-simulation of two such
solvers therefore carries the coupling error only.

As upper the solver declares its one coupling point (PROTOCOL.md §5.2): the mass,
at the origin, coupled through kc/dc; as lower it takes such an interface and
refuses one of more points. ``validate`` checks everything configure checks and
answers the same, leaving the solver as it was; the model's schema is
:data:`~railcosim.oscillator_server.params.MODEL_SCHEMA`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import (
    Capabilities,
    ConfigureResult,
    CouplingSpec,
    Interface,
    OutputInfo,
    Solver,
    StepResult,
    check_role_variables,
)
from railcosim.protocol.variables import VARIABLES
from scipy.linalg import expm

from .params import MODEL_SCHEMA, OscillatorParams

__all__ = ["ROLES", "OscillatorSolver", "example_configure"]


def _version() -> str:
    try:
        return metadata.version("railcosim")
    except metadata.PackageNotFoundError:  # running from a source tree
        return "0+unknown"


@dataclass(frozen=True)
class _Role:
    """Inputs and outputs of one (coupling type, role)."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


ROLES: dict[tuple[str, str], _Role] = {
    ("x-t", "upper"): _Role(("ground_motion",), ("ballast_force", "sleeper_motion")),
    ("x-t", "lower"): _Role(("ballast_force",), ("ground_motion",)),
    ("x-x", "upper"): _Role(("ground_motion",), ("ballast_force", "sleeper_motion")),
    ("x-x", "lower"): _Role(("sleeper_motion",), ("ground_motion", "soil_ballast_force")),
}


def example_configure(coupling: str = "x-t", role: str = "upper", order: int = 1) -> dict:
    """A valid configure payload (``{"model", "coupling"}`` in wire form)."""
    r = ROLES[(coupling, role)]
    spec = CouplingSpec(coupling, role, r.inputs, r.outputs, order, 1)
    return {"model": OscillatorParams().to_mapping(), "coupling": spec.to_wire()}


def _check_role(coupling: CouplingSpec) -> None:
    """The coupling's variables and interface for this solver (type/role: Solver checks)."""
    role = ROLES[(coupling.type, coupling.role)]
    check_role_variables(coupling, role.inputs, role.outputs, "the oscillator")
    iface = coupling.interface
    if iface is not None and iface.n_points != 1:
        raise InvalidArgument(
            "coupling.interface.coordinates",
            f"the oscillator has one coupling point (its mass); the interface declares "
            f"{iface.n_points}",
        )


_INTEGRATOR = "exact: expm of the input-augmented linear system"


def _result(p: OscillatorParams, coupling: CouplingSpec | None) -> ConfigureResult:
    """What configure answers; without a coupling (validate of the model alone) the role,
    hence the outputs and the interface, is not known yet."""
    if coupling is None:
        return ConfigureResult(n_points=1, outputs={}, point_positions=np.zeros(1),
                               info={"integrator": _INTEGRATOR, "params": p.to_mapping()})
    upper = coupling.role == "upper"
    outputs = {
        name: OutputInfo(
            (1, *VARIABLES[name].per_point), VARIABLES[name].unit, VARIABLES[name].description
        )
        for name in ROLES[(coupling.type, coupling.role)].outputs
    }
    # The upper mass is the one coupling point, at the origin, held by the coupling
    # spring-damper (the element a lower side that owns its copy, X-X, uses).
    interface = Interface(np.zeros((1, 3)), "mass", None,
                          {"stiffness": p.kc, "damping": p.dc}) if upper else None
    return ConfigureResult(
        n_points=1,
        outputs=outputs,
        point_positions=np.zeros(1),
        info={"mass": 1 if upper else 2, "integrator": _INTEGRATOR, "params": p.to_mapping()},
        interface=interface,
    )


class OscillatorSolver(Solver):
    """One mass of the two-mass oscillator, integrated exactly (see module doc)."""

    CAPABILITIES = Capabilities(
        name="oscillator",
        version=_version(),
        coupling={"x-t": ("upper", "lower"), "x-x": ("upper", "lower")},
        input_orders=(0, 1, 2),
        rollback=True,
        checkpoint=True,
        description="one mass of the two-mass oscillator, exact expm integration",
        model_schema=MODEL_SCHEMA,
        extra={"conformance": example_configure("x-t", "upper", 1)},
    )

    def __init__(self) -> None:
        super().__init__()
        self.params: OscillatorParams | None = None
        self._role: str = ""
        self._A = np.zeros((2, 2))
        self._B = np.zeros((2, 0))
        self._channels: tuple[tuple[str, int], ...] = ()  # (variable, component)
        self._q = np.zeros(2)  # [x, v] of the own mass
        self._u_end = np.zeros(0)  # input channel values at the end of the last step
        self._phi: dict[tuple[float, int], np.ndarray] = {}

    # ---- hooks -------------------------------------------------------------------

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        p = OscillatorParams.from_mapping(model)
        if coupling is not None:
            _check_role(coupling)
        return _result(p, coupling)

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        p = OscillatorParams.from_mapping(model)
        _check_role(coupling)
        result = _result(p, coupling)
        self.params = p
        self._role = coupling.role
        if coupling.role == "upper":
            self._A = np.array([[0.0, 1.0], [-(p.k1 + p.kc) / p.m1, -(p.d1 + p.dc) / p.m1]])
            self._B = np.array([[0.0, 0.0], [p.kc / p.m1, p.dc / p.m1]])
            self._channels = (("ground_motion", 0), ("ground_motion", 1))
        elif coupling.type == "x-t":
            self._A = np.array([[0.0, 1.0], [-p.k2 / p.m2, -p.d2 / p.m2]])
            self._B = np.array([[0.0], [-1.0 / p.m2]])
            self._channels = (("ballast_force", -1),)
        else:
            self._A = np.array([[0.0, 1.0], [-(p.k2 + p.kc) / p.m2, -(p.d2 + p.dc) / p.m2]])
            self._B = np.array([[0.0, 0.0], [p.kc / p.m2, p.dc / p.m2]])
            self._channels = (("sleeper_motion", 0), ("sleeper_motion", 1))
        self._phi = {}
        return result

    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]:
        p = self._p
        i = 0 if self._role == "upper" else 1
        self._q = np.array([p.x0[i], p.v0[i]])
        # Before the first step no input has arrived: the initial value of the
        # other mass comes from the scenario's initial conditions.
        if self._channels[0][0] == "ballast_force":
            self._u_end = np.array([p.kc * (p.x0[1] - p.x0[0]) + p.dc * (p.v0[1] - p.v0[0])])
        else:
            j = 1 - i
            self._u_end = np.array([p.x0[j], p.v0[j]])
        return self._outputs()

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        order = next(iter(inputs.values())).order
        phi = self._propagator(H, order)
        z0 = np.empty(phi.shape[0])
        z0[:2] = self._q
        fact = [math.factorial(m) for m in range(order + 1)]
        coeffs = {name: sig.coefficients() for name, sig in inputs.items()}
        for j, (name, comp) in enumerate(self._channels):
            c = coeffs[name]
            s = 2 + j * (order + 1)
            for m in range(order + 1):
                cm = c[m, 0] if comp < 0 else c[m, 0, comp]
                z0[s + m] = fact[m] * cm
        z1 = phi @ z0
        self._q = z1[:2].copy()
        self._u_end = np.array([z1[2 + j * (order + 1)] for j in range(len(self._channels))])
        return StepResult(outputs=self._outputs(), microsteps=1, iterations=0)

    def _save_impl(self) -> Any:
        return (self._q.copy(), self._u_end.copy())

    def _restore_impl(self, state: Any) -> None:
        q, u = state
        self._q = q.copy()
        self._u_end = u.copy()

    def _finalize_impl(self) -> dict[str, Any]:
        self._phi = {}
        return {"mass": 1 if self._role == "upper" else 2}

    # ---- helpers -----------------------------------------------------------------

    @property
    def _p(self) -> OscillatorParams:
        if self.params is None:  # the runtime's state machine makes this unreachable
            raise InvalidArgument("model", "solver is not configured")
        return self.params

    def _propagator(self, H: float, order: int) -> np.ndarray:
        """expm(M H) of the augmented system (module doc), cached per (H, order)."""
        key = (H, order)
        phi = self._phi.get(key)
        if phi is None:
            n_u = len(self._channels)
            n = 2 + n_u * (order + 1)
            M = np.zeros((n, n))
            M[:2, :2] = self._A
            for j in range(n_u):
                s = 2 + j * (order + 1)
                M[:2, s] = self._B[:, j]
                for m in range(order):
                    M[s + m, s + m + 1] = 1.0
            phi = expm(M * H)
            if len(self._phi) > 8:  # H is fixed in a run; bound the cache anyway
                self._phi.clear()
            self._phi[key] = phi
        return phi

    def _outputs(self) -> dict[str, np.ndarray]:
        """Outputs at the current time from the own state and the last input values."""
        p = self._p
        x, v = self._q
        out: dict[str, np.ndarray] = {}
        if self._role == "upper":
            x2, v2 = self._u_end
            out["sleeper_motion"] = np.array([[x, v]])
            out["ballast_force"] = np.array([p.kc * (x2 - x) + p.dc * (v2 - v)])
        else:
            out["ground_motion"] = np.array([[x, v]])
            if self._channels[0][0] == "sleeper_motion":
                x1, v1 = self._u_end
                out["soil_ballast_force"] = np.array([p.kc * (x - x1) + p.dc * (v - v1)])
        return out
