"""OpenSeesSoilSolver: the lower subsystem (the soil) computed by OpenSees, as a protocol Solver.

Written against the public SDK only (``railcosim.protocol.solver``, ``railcosim.protocol.signals``,
``railcosim.protocol.errors``, ``railcosim.protocol.schema``) and PROTOCOL.md, as a third party
would.

The model is this server's own (:mod:`examples.opensees_soil.parameters`), its
JSON Schema published in hello (``capabilities.model_schema``). The coupling
points are not in it: configure (and validate) receive the upper solver's
declared points as ``coupling.interface``, and the soil puts one rigid
footprint at each (:mod:`examples.opensees_soil.geometry`); point i of every
coupling variable is interface point i.

Coupling (role "lower", PROTOCOL.md §6):

* X-T (ABAQUS UAMP analogue): input ``ballast_force`` (n,), positive
  downward, applied as a vertical nodal load on each rigid surface's centre
  node, updated every microstep; output ``ground_motion`` (n, 2).
* X-X (UDISP analogue): input ``sleeper_motion`` (n, 2) [q_s, dq_s/dt]; the
  soil holds its own copy of the interface's coupling element k_b, d_b
  (``coupling.interface.element``: stiffness, damping) whose sleeper end
  follows the input; outputs ``ground_motion`` and ``soil_ballast_force`` =
  k_b (q_g - q_s) + d_b (dq_g/dt - dq_s/dt).

Every step also returns ``receiver_velocity`` (n_samples, n_receivers, 3) and
``receiver_times`` (n_samples,), sampled every ``receivers.sample_every``
microsteps at the microstep ends; configure's ``info.receiver_names`` says
which receiver is which (one per distance, then ``mid_sleeper``).

Time integration: HHT-alpha in OpenSees (``integrator HHT 1+alpha``,
Newmark's average acceleration for alpha = 0), a constant microstep
dt = H / ceil(H / dt_target). OpenSees' HHT evaluates the loads at
t_n + (1+alpha) dt; the force applied over microstep [t_n, t_n + dt] is the
input interpolated there, f = (1+alpha) f(t_n + dt) - alpha f(t_n), which is
HHT's (1+alpha) f_{n+1} - alpha f_n.

``validate`` makes every check configure makes (model, coupling, interface,
geometry, memory estimate) and answers what configure would, without loading
OpenSees: a master checks a scenario with it before any session starts.

Capabilities this server does not have, declared in hello: exact rollback
(OpenSees' ``database``/``commit`` write a state to disk but offer no exact
in-memory restore of the integrator's state), hence ``rollback = False``: save
and restore answer UNSUPPORTED, and the master does not ask for them.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from railcosim.protocol.errors import Divergence, InvalidArgument, SolverFailure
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

from .domain import OpenSeesDomain
from .geometry import (
    Box,
    achievable_frequency,
    ballast_element,
    build_box,
    check_cross_section,
)
from .memory import memory_estimate
from .parameters import MODEL_SCHEMA, OpenSeesSoilParameters

__all__ = ["CONFORMANCE_INTERFACE", "CONFORMANCE_MODEL", "OpenSeesSoilSolver"]

log = logging.getLogger(__name__)

_INPUTS = {"x-t": ("ballast_force",), "x-x": ("sleeper_motion",)}
_OUTPUTS = {"x-t": ("ground_motion",), "x-x": ("ground_motion", "soil_ballast_force")}

#: The small model advertised to the conformance kit (3 points: 9 x 5 x 5 nodes, 675 DOF),
#: every table written out so that the kit's counterexamples reach every key.
CONFORMANCE_MODEL: dict[str, Any] = {
    "material": "medium",
    "box": {"element_size": 0.6, "margin_x": 1.2, "half_width": 2.4, "depth": 2.4,
            "boundary": "absorbing"},
    "footprint": {"length_x": 0.3, "width_y": 1.3},
    "analysis": {"alpha": -0.05, "linear_solver": "auto", "max_velocity": 100.0},
    "receivers": {"distances": [0.0, 1.2, 2.4], "x": 0.0, "sample_every": 1},
}

#: The coupling points of the conformance payload: three sleepers 0.6 m apart with the
#: paper's ballast element (Table 2), as a vehicle server declares them.
CONFORMANCE_INTERFACE = Interface(
    np.array([[-0.6, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.0, 0.0]]),
    kind="sleeper",
    spacing=0.6,
    element={"stiffness": 25.5e6, "damping": 40e3},
)

STATIC_STATEMENT = (
    "soil starts at rest; inputs and outputs are the dynamic part relative to the "
    "static equilibrium of step 0"
)


@dataclass(frozen=True)
class _Plan:
    """What configure builds, decided before anything is built (validate stops here)."""

    params: OpenSeesSoilParameters
    box: Box
    ballast: tuple[float, float] | None  # X-X: (k_b, d_b) of the soil's own element
    memory: float
    dt_target: float


class OpenSeesSoilSolver(Solver):
    """The soil box (see :mod:`examples.opensees_soil.domain`) computed by OpenSees."""

    CAPABILITIES = Capabilities(
        name="opensees-soil",
        version="0.2.0",
        coupling={"x-t": ("lower",), "x-x": ("lower",)},
        input_orders=(0, 1, 2),
        rollback=False,
        description="3D soil half model in OpenSees (OpenSeesPy): stdBrick elements, "
        "Lysmer dashpots (zeroLength), rigid footprints at the declared coupling points "
        "(equalDOF), HHT-alpha; no exact save/restore",
        extra={
            "conformance": {
                "model": CONFORMANCE_MODEL,
                "coupling": CouplingSpec(
                    "x-t", "lower", ("ballast_force",), ("ground_motion",),
                    interface=CONFORMANCE_INTERFACE,
                ).to_wire(),
                "H": 1e-3,
                "t0": 0.0,
                "input_scale": {"ballast_force": 1e3},
            },
            "engine": "OpenSees",
        },
        model_schema=MODEL_SCHEMA,
    )

    def __init__(self) -> None:
        super().__init__()
        self.params: OpenSeesSoilParameters | None = None
        self.box: Box | None = None
        self.domain: OpenSeesDomain | None = None
        self._type = "x-t"
        self._ballast = (0.0, 0.0)
        self._dt_target = 0.0
        self._count = 0  # microsteps since initialize (receiver sampling phase)
        self._stepped = False
        self._broken: str | None = None  # why the session cannot go on (a failed step)
        self._factor_seconds = 0.0

    # ---- configure and validate ------------------------------------------------------

    def _plan(self, model: Mapping[str, Any], coupling: CouplingSpec) -> _Plan:
        """Every check configure makes, in order: coupling variables, model, coupling
        points, box, memory. Builds arrays of the box's size, nothing of OpenSees."""
        ctype = coupling.type
        check_role_variables(coupling, _INPUTS[ctype], _OUTPUTS[ctype], "the OpenSees soil (lower)")
        params = OpenSeesSoilParameters.from_mapping(model)
        box = build_box(params, coupling)
        ballast = ballast_element(coupling) if ctype == "x-x" else None
        need = memory_estimate(box)
        limit = params.memory_limit or 0.8 * _available_memory()
        if need > limit:
            raise InvalidArgument(
                "model.box",
                f"a box of {box.n_dofs} DOF needs about {need / 2**30:.3g} GiB in OpenSees, over "
                f"the limit of {limit / 2**30:.3g} GiB; coarsen the element size or shrink the box",
                estimate_bytes=need,
                limit_bytes=limit,
            )
        dt_target = params.analysis.dt or 0.5 * max(box.h) / params.material.c_s
        return _Plan(params, box, ballast, need, dt_target)

    def _validate_impl(self, model: Mapping[str, Any],
                       coupling: CouplingSpec | None) -> ConfigureResult:
        if coupling is None:  # the model alone: no points, hence no box along the track
            params = OpenSeesSoilParameters.from_mapping(model)
            check_cross_section(params)
            return ConfigureResult(n_points=0, outputs=_receiver_outputs(
                len(params.receivers.distances) + 1), info={"material": _material(params)})
        return self._result(self._plan(model, coupling), coupling.type, {})

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        plan = self._plan(model, coupling)
        self._release()
        t0 = time.perf_counter()
        domain = OpenSeesDomain(plan.params, plan.box, plan.ballast)
        build_seconds = time.perf_counter() - t0
        self.params, self.box, self.domain = plan.params, plan.box, domain
        self._type = coupling.type
        self._ballast = plan.ballast or (0.0, 0.0)
        self._dt_target = plan.dt_target
        self._stepped = False
        self._broken = None
        log.info("OpenSees soil configured: %d DOF, %d elements, built in %.2f s",
                 plan.box.n_dofs, plan.box.n_elements, build_seconds)
        return self._result(plan, coupling.type,
                            {**domain.info(), "build_seconds": build_seconds})

    def _result(self, plan: _Plan, ctype: str, built: Mapping[str, Any]) -> ConfigureResult:
        """What configure answers for ``plan`` (validate: the same, ``built`` empty)."""
        box, params = plan.box, plan.params
        n, fp = box.footprints.n, box.footprints
        outputs = {
            "ground_motion": OutputInfo(
                (n, 2), "m, m/s", "[q_g, dq_g/dt] of each rigid surface, positive upward"
            ),
            **_receiver_outputs(len(box.receivers.names)),
        }
        if ctype == "x-x":
            outputs["soil_ballast_force"] = OutputInfo(
                (n,), "N", "the soil's own ballast force on the soil, positive downward"
            )
        rigid_mass = box.lumped_mass(params.material.rho).ravel()
        info: dict[str, Any] = {
            **built,
            "n_nodes": box.n_nodes,
            "n_dofs": box.n_dofs,
            "mesh_nodes": list(box.n),
            "element_size": list(box.h),
            "box": box.extent,
            "faces": dict(box.faces),
            "footprint_nodes": [int(fp.ptr[r + 1] - fp.ptr[r]) for r in range(fp.n)],
            "rigid_mass": [float(rigid_mass[fp.nodes_of(r)].sum()) for r in range(fp.n)],
            "receiver_names": list(box.receivers.names),
            "receiver_positions": box.receivers.positions.tolist(),
            "microstep": plan.dt_target,
            "achievable_frequency": achievable_frequency(params.material, box.h),
            "memory_estimate_bytes": plan.memory,
            "material": _material(params),
            "static_equilibrium": STATIC_STATEMENT,
        }
        if plan.ballast is not None:
            info["ballast"] = {"k": plan.ballast[0], "d": plan.ballast[1], "owned": True,
                               "from": "coupling.interface.element"}
        return ConfigureResult(n_points=n, outputs=outputs,
                               point_positions=fp.positions.copy(), info=info)

    # ---- run -------------------------------------------------------------------------

    def _running(self) -> tuple[OpenSeesDomain, OpenSeesSoilParameters]:
        if self.domain is None or self.params is None:
            raise InvalidArgument("state", "the soil model was released; configure again")
        return self.domain, self.params

    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]:
        domain, params = self._running()
        if self._stepped:
            # A second initialize of the same configuration: OpenSees has no exact reset of
            # the integrator's state, so the domain is built again, at rest.
            ballast = domain.ballast
            domain.close()
            self.domain = domain = OpenSeesDomain(params, self.box, ballast)  # type: ignore[arg-type]
            self._stepped = False
        self._broken = None
        domain.set_time(t0)
        self._count = 0
        n, nrec = domain.box.footprints.n, len(domain.box.receivers.names)
        out = {
            "ground_motion": np.zeros((n, 2)),
            "receiver_velocity": np.zeros((0, nrec, 3)),
            "receiver_times": np.zeros(0),
        }
        if self._type == "x-x":
            out["soil_ballast_force"] = np.zeros(n)
        return out

    def _upward_force(self, sig: InputSignal, tau: float, out: np.ndarray,
                      buf: np.ndarray) -> None:
        """Upward force on each rigid surface at time tau (X-T: -ballast_force; X-X: the
        pull of the ballast element's moving end, k_b q_s + d_b dq_s/dt)."""
        if self._type == "x-t":
            sig.evaluate(tau, out)
            np.negative(out, out=out)
        else:
            k, d = self._ballast
            sig.evaluate(tau, buf)
            np.multiply(buf[:, 0], k, out=out)
            out += d * buf[:, 1]

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        domain, params = self._running()
        if self._broken is not None:
            raise SolverFailure(
                f"a previous step failed and OpenSees cannot go back to t = {t!r} (no rollback): "
                f"{self._broken}; finalize, then configure again",
                t=t,
            )
        try:
            return self._advance(domain, params, t, H, inputs)
        except SolverFailure as exc:
            # OpenSees has moved on from t: refuse every later step of this session.
            self._broken = str(exc)
            raise

    def _advance(self, domain: OpenSeesDomain, params: OpenSeesSoilParameters, t: float,
                 H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        sig = inputs["sleeper_motion" if self._type == "x-x" else "ballast_force"]
        n_micro = max(1, math.ceil(H / self._dt_target * (1.0 - 1e-12)))
        dt = H / n_micro
        alpha = params.analysis.alpha
        n = domain.box.footprints.n
        f0, f1, buf = np.empty(n), np.empty(n), np.empty((n, 2))
        every = params.receivers.sample_every
        n_samples = (self._count + n_micro) // every - self._count // every
        times = np.empty(n_samples)
        vel = np.empty((n_samples, len(domain.box.receivers.names), 3))
        vmax = params.analysis.max_velocity
        s = 0
        factor_s = 0.0
        for j in range(n_micro):
            tau = t + j * dt
            self._upward_force(sig, tau, f0, buf)
            self._upward_force(sig, tau + dt, f1, buf)
            domain.set_vertical_forces((1.0 + alpha) * f1 - alpha * f0)
            first = domain.dt is None or domain.dt != dt
            w0 = time.perf_counter()
            since = domain.log_size()
            ok = domain.advance(dt)
            if first:
                factor_s = time.perf_counter() - w0
            self._stepped = True
            if not ok:
                raise SolverFailure(
                    f"OpenSees analyze failed in the microstep [{tau:.9g}, {tau + dt:.9g}] s: "
                    f"{domain.log_tail(since)}",
                    t=tau,
                )
            self._count += 1
            if self._count % every == 0:
                vel[s] = domain.receiver_velocity()
                times[s] = tau + dt
                s += 1
        gm = domain.rigid_motion()
        worst = max(float(np.max(np.abs(gm[:, 1]))), float(np.max(np.abs(vel), initial=0.0)))
        if not worst <= vmax:
            raise Divergence(
                f"soil velocity {worst:.3g} m/s exceeds {vmax:g} m/s (or is not finite) at an "
                f"observed node in the macro step [{t:.9g}, {t + H:.9g}] s",
                t=t + H,
                bound=vmax,
            )
        outputs = {"ground_motion": gm, "receiver_velocity": vel, "receiver_times": times}
        if self._type == "x-x":
            qs = sig.evaluate(t + H)
            k, d = self._ballast
            outputs["soil_ballast_force"] = k * (gm[:, 0] - qs[:, 0]) + d * (gm[:, 1] - qs[:, 1])
        stats: dict[str, Any] = {"microstep": dt, "dofs": domain.box.n_dofs}
        if factor_s:
            self._factor_seconds = factor_s
            stats["factor_seconds"] = factor_s
        return StepResult(outputs, microsteps=n_micro, iterations=0, stats=stats)

    # ---- end -------------------------------------------------------------------------

    def _release(self) -> None:
        if self.domain is not None:
            self.domain.close()
        self.domain = None

    def _finalize_impl(self) -> dict[str, Any]:
        summary: dict[str, Any] = {"engine": "OpenSees"}
        if self.box is not None:
            summary["n_dofs"] = self.box.n_dofs
        if self.domain is not None:
            summary["system_size"] = self.domain.system_size
        summary["factor_seconds"] = self._factor_seconds
        # Release the OpenSees domain (Solver rule 9); configure builds it anew.
        self._release()
        return summary


def _available_memory() -> float:
    """MemAvailable (bytes); 8 GiB when /proc/meminfo cannot be read."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return 8.0 * 2**30


def _receiver_outputs(n_receivers: int) -> dict[str, OutputInfo]:
    return {
        "receiver_velocity": OutputInfo(
            (-1, n_receivers, 3), "m/s", "surface receiver velocities (vx, vy, vz) per sample"
        ),
        "receiver_times": OutputInfo((-1,), "s", "time of each receiver sample"),
    }


def _material(params: OpenSeesSoilParameters) -> dict[str, float]:
    m = params.material
    return {"E": m.E, "nu": m.nu, "rho": m.rho, "beta": m.beta, "c_s": m.c_s, "c_p": m.c_p}
