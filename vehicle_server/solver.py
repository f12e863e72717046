"""The upper (vehicle/track) subsystem as a :class:`~railcosim.protocol.solver.Solver`.

Coupling (railcosim.protocol.variables vocabulary; n = number of coupling sleepers):

======  =====  ========================  ==========================================
type    role   inputs                    outputs (always all of them)
======  =====  ========================  ==========================================
x-t     upper  ground_motion (n, 2)      ballast_force (n,), sleeper_motion (n, 2)
x-x     upper  ground_motion (n, 2)      ballast_force (n,), sleeper_motion (n, 2)
======  =====  ========================  ==========================================

plus the monitored outputs of :data:`MONITORED` every step. The master uses
ballast_force in X-T and sleeper_motion in X-X, and records both. With no
input declared (``coupling.inputs = []``) the ground is rigid.

Coupling outputs are the **dynamic parts relative to the static equilibrium
of step 0** (vehicle and track under gravity, soil held fixed; paper §4):
sleeper_motion = [q_s - q_s,static, q_s'], ballast_force (on the soil, down
+) = k_b (q_g - (q_s - q_s,static)) + d_b (q_g' - q_s'), with q_g, q_g' the
ground motion input at the same time. So the soil never feels the static
weight.
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Mapping
from importlib import metadata
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument, SolverFailure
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
    check_step_time,
)
from railcosim.protocol.variables import VARIABLES

from .integrator import (
    F_T0,
    S_ERRMAX,
    S_FORCE,
    S_HMAX,
    S_HMIN,
    S_ITER,
    S_LOST,
    S_MICRO,
    S_REJ,
    S_TFAIL,
    S_XC,
    STATUS_MESSAGES,
    Newmark,
    Status,
)
from .model import VehicleModel
from .parameters import (
    IntegratorParams,
    SleeperParams,
    VehicleParams,
    WheelsetParams,
    memory_estimate,
)
from .schema import MODEL_SCHEMA
from .statics import StaticState, static_equilibrium

__all__ = ["COUPLING_OUTPUTS", "MONITORED", "STATIC_STATEMENT", "VehicleSolver",
           "check_macro_step", "example_configure"]

log = logging.getLogger(__name__)

STATIC_STATEMENT = (
    "coupling outputs (ballast_force, sleeper_motion) are dynamic parts relative to the "
    "static equilibrium of step 0 (vehicle and track under gravity, soil held fixed); "
    "ground_motion inputs are read relative to that state too"
)

COUPLING_OUTPUTS = ("ballast_force", "sleeper_motion")

#: Monitored outputs: name -> (unit, description); each of shape (1,).
MONITORED: dict[str, tuple[str, str]] = {
    "wheel_displacement": ("m", "wheel vertical displacement q_v, up +, relative to static"),
    "wheel_displacement_absolute": ("m", "wheel vertical displacement, up +, from unloaded"),
    "wheel_velocity": ("m/s", "wheel vertical velocity, up +"),
    "contact_force": ("N", "wheel/rail Hertz contact force, compression +"),
    "rail_deflection_under_wheel": ("m", "rail deflection w(x_c), up +, from unloaded"),
    "loss_of_contact": ("1", "1 if the contact force was zero at any microstep of the step"),
    "wheel_position": ("m", "x of the contact point"),
    "rail_profile_under_wheel": ("m", "rail profile r(x_c) under the wheel, up + (explicit "
                                 "profile + unevenness + defects; 0 on a smooth rail)"),
}


def _version() -> str:
    try:
        return metadata.version("railcosim")
    except metadata.PackageNotFoundError:  # running from a source tree
        return "0+unknown"


def example_configure(coupling: str = "x-t", order: int = 1) -> dict[str, Any]:
    """A small valid configure payload (wire form) for the conformance kit.

    A short track (2 + 5 + 2 sleepers), the wheel starting near the first
    sleeper: a few hundred macro steps of 1e-3 s fit on the rail. Every key of the
    model schema is written out (paper defaults elsewhere, a flat rail profile with a
    mild ISO 8608 class A unevenness and a 10 micrometre joint dip), so
    that the kit's schema check reaches every constraint the schema states.
    """
    params = VehicleParams(
        wheelset=WheelsetParams(speed=1.0, x0=-2.1),
        sleeper=SleeperParams(n_start=2, n_coupling=5, n_end=2),
        integrator=IntegratorParams(tolerance=1e-7),
    )
    model = {**params.to_mapping(), "profile": {"x": [-3.0, 3.0], "r": [0.0, 0.0]},
             "unevenness": {"spectrum": "iso8608", "class": "A", "seed": 1,
                            "wavelength_min": 1.0, "wavelength_max": 4.0, "dx": 0.125},
             "defects": [{"kind": "joint_dip", "x": 0.0, "depth": 1e-5, "length": 0.5}]}
    spec = CouplingSpec(coupling, "upper", ("ground_motion",), COUPLING_OUTPUTS, order, 5)
    return {"model": model, "coupling": spec.to_wire()}


def _check_coupling(coupling: CouplingSpec, n: int) -> None:
    """What the vehicle takes and gives, and the number of points the master expects."""
    # Without inputs the vehicle runs on rigid ground (the monolithic tests use that).
    check_role_variables(coupling, ("ground_motion",), (*COUPLING_OUTPUTS, *MONITORED),
                         "the vehicle", needs_every_input=False)
    if coupling.n_points is not None and coupling.n_points != n:
        # checked here too, so a refused configure leaves the previous session intact
        raise InvalidArgument(
            "coupling.n_points",
            f"master expects {coupling.n_points} coupling points, the model has "
            f"sleeper.n_coupling = {n}",
        )


def check_macro_step(params: VehicleParams, t: float, H: float) -> None:
    """Refuse, before stepping, a step from ``t`` of ``H`` this vehicle cannot take
    (INVALID_ARGUMENT naming ``H``; the same check a scenario can make in advance): a step
    whose end overflows or does not move the time, and an H whose finest microstep
    H / 2^max_halvings has no 4 / h^2 in double precision (the Newmark effective
    matrix's M term: H = 1e-300 s divides by zero). How many microsteps a step needs is
    the adaptive stepping's to find, bounded by ``integrator.max_microsteps``."""
    check_step_time(t, H)
    m = params.integrator.max_halvings
    h = H / (1 << m)
    if not (h * h > 0.0 and math.isfinite(4.0 / (h * h))):
        smallest = math.sqrt(4.0 / sys.float_info.max) * (1 << m)
        raise InvalidArgument(
            "H", f"{H!r} s is too short: its finest microstep H / 2^{m} = {h!r} s has no "
            f"4 / h^2 in double precision; H must be at least {smallest:.3g} s with "
            f"integrator.max_halvings = {m}", smallest=smallest)


def _outputs(n: int) -> dict[str, OutputInfo]:
    outputs = {
        name: OutputInfo((n, *VARIABLES[name].per_point), VARIABLES[name].unit,
                         VARIABLES[name].sign)
        for name in COUPLING_OUTPUTS
    }
    outputs.update({k: OutputInfo((1,), u, d) for k, (u, d) in MONITORED.items()})
    return outputs


def _interface(params: VehicleParams, positions: np.ndarray) -> Interface:
    """The coupling points declared to the lower solver: the coupling-zone sleepers at
    (x_i, 0, 0) (``positions``, the very floats of ``point_positions``), equally spaced
    by the sleeper spacing, each on its ballast spring-damper."""
    coordinates = np.zeros((positions.shape[0], 3))
    coordinates[:, 0] = positions
    return Interface(
        coordinates,
        kind="sleeper",
        spacing=float(params.sleeper.spacing),
        element={"stiffness": float(params.ballast.k), "damping": float(params.ballast.d)},
    )


def _info(params: VehicleParams) -> dict[str, Any]:
    """The facts of configure's ``info`` that need no assembled model."""
    s, integ = params.sleeper, params.integrator
    return {
        "dof": params.n_dof,
        "static_state": STATIC_STATEMENT,
        "rail_elements": params.rail.elements_per_bay * (s.count - 1),
        "rail_end_conditions": "free ends at the first and the last sleeper",
        "sleepers": int(s.count),
        "wheel_start": float(params.start_position),
        "speed": float(params.wheelset.speed),
        "rail_extent": list(params.rail_extent),
        "integrator": "Newmark beta=1/4 gamma=1/2, adaptive h = H/2^m, "
        f"local displacement error <= {integ.tolerance:g} m "
        f"(m in [{integ.min_halvings}, {integ.max_halvings}], adaptive={integ.adaptive}, "
        f"at most {integ.max_microsteps} microsteps a step)",
        "contact": params.contact.model,
        "memory_estimate_bytes": memory_estimate(params),
        "rail_profile": _profile_info(params),
    }


def _profile_info(params: VehicleParams) -> dict[str, Any]:
    """What the rail profile is made of (the unevenness's rms is added at configure)."""
    out: dict[str, Any] = {"explicit": params.profile is not None,
                           "defects": [d.to_mapping() for d in params.defects]}
    if params.unevenness is not None:
        out["unevenness"] = params.unevenness.to_mapping()
    return out


class VehicleSolver(Solver):
    """Wheelset + Hertz contact + rail + railpads + sleepers + ballast (paper §2, Fig. 2)."""

    CAPABILITIES = Capabilities(
        name="vehicle",
        version=_version(),
        coupling={"x-t": ("upper",), "x-x": ("upper",)},
        input_orders=(0, 1, 2),
        rollback=True,
        checkpoint=True,
        description="2D vehicle/track (upper) subsystem: Newmark trapezoidal, adaptive "
        "microstep, Hertz contact; " + STATIC_STATEMENT,
        extra={"conformance": example_configure("x-t", 1), "static": STATIC_STATEMENT},
        model_schema=MODEL_SCHEMA,
    )

    def __init__(self) -> None:
        super().__init__()
        self.model: VehicleModel | None = None
        self.static: StaticState | None = None
        self._has_ground = False
        self.integrator: Newmark | None = None
        self._totals = {"rejected": 0, "lost_contact_steps": 0,
                        "contact_force_min": np.inf, "contact_force_max": -np.inf}
        self._rigid_ground = np.zeros((0, 2))

    # ---- hooks ------------------------------------------------------------------

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        params = VehicleParams.from_mapping(model)
        _check_coupling(coupling, params.sleeper.n_coupling)
        model_ = VehicleModel(params)
        n = len(model_.dofs.coupling)
        # allocates the hot loop's buffers now (Solver rule 2); nothing is kept before
        # every check has passed
        integrator = Newmark(model_.kernel_data, n)
        self.model, self.integrator = model_, integrator
        self._has_ground = "ground_motion" in coupling.inputs
        self._rigid_ground = np.zeros((n, 2))
        info = {**_info(params), "dof": model_.n_dof, "rail_elements": model_.dofs.n_elements,
                "half_bandwidth": int(model_.track.kd)}
        if model_.unevenness is not None:
            info["rail_profile"]["unevenness"] = model_.unevenness.info(params.rail_extent[1])
        log.info("vehicle configured: %d DOF, %d coupling sleepers", model_.n_dof, n)
        positions = model_.point_positions
        return ConfigureResult(
            n_points=n,
            outputs=_outputs(n),
            point_positions=positions,
            info=info,
            interface=_interface(params, positions),
        )

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        """What configure would answer for ``model`` (and ``coupling``), from the
        parameters alone: nothing is assembled, no buffer allocated, the solver (and any
        session it holds) left as it was. The answer is configure's, except
        ``info.half_bandwidth``, which is measured on the assembled matrices."""
        params = VehicleParams.from_mapping(model)
        n = params.sleeper.n_coupling
        if coupling is not None:
            _check_coupling(coupling, n)
        positions = params.coupling_positions
        return ConfigureResult(
            n_points=n,
            outputs=_outputs(n),
            point_positions=positions,
            info=_info(params),
            interface=_interface(params, positions),
        )

    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]:
        model = self._model()
        self.static = static_equilibrium(model)
        model.kernel_data.fpar[F_T0] = t0
        self._integrator().set_state(self.static.q, level=model.params.integrator.min_halvings)
        self._totals = {"rejected": 0, "lost_contact_steps": 0,
                        "contact_force_min": self.static.contact_force,
                        "contact_force_max": self.static.contact_force}
        log.info(
            "static equilibrium: contact force %.6g N, compression %.6g m, %d Newton iterations",
            self.static.contact_force, self.static.compression, self.static.iterations,
        )
        ground = np.zeros((len(model.dofs.coupling), 2))
        return self._outputs(t0, ground, self.static.contact_force, lost=False)

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        integ = self._integrator()
        signal = inputs.get("ground_motion") if self._has_ground else None
        # The kernel evaluates the input polynomial at each microstep from its
        # monomial coefficients (the same polynomial as signal.evaluate).
        check_macro_step(self._model().params, t, H)
        gcoef = signal.coefficients() if signal is not None else None
        try:
            code, stats = integ.advance(t, H, gcoef, self.check_interrupted)
        except ArithmeticError as exc:  # the compiled kernel divides by zero, say
            raise SolverFailure(
                f"vehicle step failed: {type(exc).__name__} in the integrator (the model's "
                "scales are beyond double precision)", t=t, reason=str(exc), H=H) from exc
        if code != Status.OK:
            self._fail(code, stats, t, H)  # raises; the state is as before the step
        force = float(stats[S_FORCE])
        lost = stats[S_LOST] != 0.0
        tot = self._totals
        tot["rejected"] += int(stats[S_REJ])
        tot["lost_contact_steps"] += int(lost)
        tot["contact_force_min"] = min(tot["contact_force_min"], force)
        tot["contact_force_max"] = max(tot["contact_force_max"], force)
        t_new = t + H
        ground = signal.evaluate(t_new) if signal is not None else self._rigid_ground
        outputs = self._outputs(t_new, ground, force, lost)
        return StepResult(
            outputs=outputs,
            microsteps=int(stats[S_MICRO]),
            iterations=int(stats[S_ITER]),
            stats={
                "rejected": int(stats[S_REJ]),
                "h_min": float(stats[S_HMIN]),
                "h_max": float(stats[S_HMAX]),
                "error_max": float(stats[S_ERRMAX]),
                "level": int(integ.level[0]),
            },
        )

    def _fail(self, code: int, stats: np.ndarray, t: float, H: float) -> None:
        p = self._model().params
        reason = STATUS_MESSAGES.get(code, f"status {code}")
        details: dict[str, Any] = {"reason": reason, "step_start": t, "H": H}
        if code == Status.OFF_RAIL:
            x_lo, x_hi = p.rail_extent
            details["wheel_position"] = float(stats[S_XC])
            reason += f" (x = {stats[S_XC]:.6g} m, rail on [{x_lo:g}, {x_hi:g}] m)"
        elif code == Status.BUDGET:
            details["max_microsteps"] = p.integrator.max_microsteps
            reason += (f" ({p.integrator.max_microsteps} tried, accepted and rejected; take "
                       "shorter macro steps or raise it)")
        elif code == Status.TOLERANCE:
            details["error_ratio"] = float(stats[S_ERRMAX])
            reason += (
                f" (h = H/2^{p.integrator.max_halvings}, estimated local error "
                f"{stats[S_ERRMAX]:.3g} x tolerance {p.integrator.tolerance:g} m)"
            )
        raise SolverFailure(f"vehicle step failed: {reason}", t=float(stats[S_TFAIL]), **details)

    def _save_impl(self) -> Any:
        return (self._integrator().save(), dict(self._totals))

    def _restore_impl(self, state: Any) -> None:
        inner, totals = state
        self._integrator().restore(inner)
        self._totals = dict(totals)

    def _finalize_impl(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: (float(v) if isinstance(v, float) else v)
                               for k, v in self._totals.items()}
        if self.model is not None:
            out["dof"] = self.model.n_dof
        # release the model and the kernel buffers (Solver rule 9); configure rebuilds them
        self.model = None
        self.integrator = None
        return out

    # ---- helpers ----------------------------------------------------------------

    def _integrator(self) -> Newmark:
        if self.integrator is None:  # the base class checks the state; this is a bug guard
            raise SolverFailure("vehicle solver used before configure")
        return self.integrator

    def _model(self) -> VehicleModel:
        if self.model is None:  # the base class checks the state; this is a bug guard
            raise SolverFailure("vehicle solver used before configure")
        return self.model

    def _outputs(self, t: float, ground: np.ndarray, force: float, lost: bool
                 ) -> dict[str, np.ndarray]:
        """Fresh output arrays at time t (never mutated after being returned)."""
        model = self._model()
        p = model.params
        st = self.static
        if st is None:
            raise SolverFailure("vehicle outputs before initialize")
        q, v = self._integrator().q, self._integrator().v
        cd = model.dofs.coupling_dof
        dq = q[cd] - st.q[cd]
        vs = v[cd]
        ballast = p.ballast.k * (ground[:, 0] - dq) + p.ballast.d * (ground[:, 1] - vs)
        wheel = model.dofs.wheel
        t0 = float(model.kernel_data.fpar[F_T0])
        x = model.wheel_position(t, t0)
        return {
            "ballast_force": ballast,
            "sleeper_motion": np.stack([dq, vs], axis=1),
            "wheel_displacement": np.array([q[wheel] - st.q[wheel]]),
            "wheel_displacement_absolute": np.array([q[wheel]]),
            "wheel_velocity": np.array([v[wheel]]),
            "contact_force": np.array([force]),
            "rail_deflection_under_wheel": np.array([model.rail_deflection(q, x)]),
            "loss_of_contact": np.array([1.0 if lost else 0.0]),
            "wheel_position": np.array([x]),
            "rail_profile_under_wheel": np.array([model.rail_profile(x)]),
        }

    @property
    def state_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, a) now: absolute displacement, velocity, acceleration (copies).

        ``a`` is the acceleration of the last microstep; each macro step
        re-evaluates it from the equation of motion with its new inputs.
        """
        i = self._integrator()
        return i.q.copy(), i.v.copy(), i.a.copy()
