"""OpenSeesSoilSolver: the lower subsystem (the soil) computed by OpenSees, as a protocol Solver.

Written against the public SDK only (``railcosim.protocol.solver``, ``railcosim.protocol.signals``,
``railcosim.protocol.errors``) and PROTOCOL.md, as a third party would.

Coupling (role "lower", PROTOCOL.md §6):

* X-T (ABAQUS UAMP analogue): input ``ballast_force`` (n,), positive
  downward, applied as a vertical nodal load on each rigid surface's centre
  node, updated every microstep; output ``ground_motion`` (n, 2).
* X-X (UDISP analogue): input ``sleeper_motion`` (n, 2) [q_s, dq_s/dt]; the
  soil holds its own ballast element k_b, d_b (``model.ballast``) whose
  sleeper end follows the input; outputs ``ground_motion`` and
  ``soil_ballast_force`` = k_b (q_g - q_s) + d_b (dq_g/dt - dq_s/dt).

Every step also returns ``receiver_velocity`` (n_samples, n_receivers, 3) and
``receiver_times`` (n_samples,), sampled every ``receivers.sample_every``
microsteps at the microstep ends.

Time integration: HHT-alpha in OpenSees (``integrator HHT 1+alpha``,
Newmark's average acceleration for alpha = 0), a constant microstep
dt = H / ceil(H / dt_target). OpenSees' HHT evaluates the loads at
t_n + (1+alpha) dt; the force applied over microstep [t_n, t_n + dt] is the
input interpolated there, f = (1+alpha) f(t_n + dt) - alpha f(t_n), which is
HHT's (1+alpha) f_{n+1} - alpha f_n.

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
from typing import Any

import numpy as np
from railcosim.protocol.errors import Divergence, InvalidArgument, SolverFailure
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import (
    Capabilities,
    ConfigureResult,
    CouplingSpec,
    OutputInfo,
    Solver,
    StepResult,
)

from .domain import OpenSeesDomain
from .geometry import Box, achievable_frequency, build_box
from .memory import memory_estimate
from .parameters import OpenSeesSoilParameters

__all__ = ["CONFORMANCE_MODEL", "OpenSeesSoilSolver"]

log = logging.getLogger(__name__)

_INPUTS = {"x-t": ("ballast_force",), "x-x": ("sleeper_motion",)}
_OUTPUTS = {"x-t": ("ground_motion",), "x-x": ("ground_motion", "soil_ballast_force")}

#: The small model advertised to the conformance kit (3 sleepers, ~1.3k DOF).
CONFORMANCE_MODEL: dict[str, Any] = {
    "material": "medium",
    "mesh": {"element_size": 0.6, "margin_x": 1.2, "half_width": 2.4, "depth": 2.4},
    "track": {"n_coupling": 3, "spacing": 0.6, "footprint": {"length_x": 0.3, "width_y": 1.3}},
    "receivers": {"distances": [0.0, 1.2, 2.4]},
    "integrator": {"kind": "hht"},
}

STATIC_STATEMENT = (
    "soil starts at rest; inputs and outputs are the dynamic part relative to the "
    "static equilibrium of step 0"
)


class OpenSeesSoilSolver(Solver):
    """The soil box (see :mod:`examples.opensees_soil.domain`) computed by OpenSees."""

    CAPABILITIES = Capabilities(
        name="opensees-soil",
        version="0.1.0",
        coupling={"x-t": ("lower",), "x-x": ("lower",)},
        input_orders=(0, 1, 2),
        rollback=False,
        description="3D soil half model in OpenSees (OpenSeesPy): stdBrick elements, "
        "Lysmer dashpots (zeroLength), rigid sleeper footprints (equalDOF), HHT-alpha; "
        "no exact save/restore",
        extra={
            "conformance": {
                "model": CONFORMANCE_MODEL,
                "coupling": CouplingSpec(
                    "x-t", "lower", ("ballast_force",), ("ground_motion",)
                ).to_wire(),
                "H": 1e-3,
                "t0": 0.0,
                "input_scale": {"ballast_force": 1e3},
            },
            "engine": "OpenSees",
        },
    )

    def __init__(self, explicit: str = "hht") -> None:
        """``explicit``: "hht" runs ``integrator.kind = "explicit"`` as HHT-alpha with a
        warning, "refuse" answers it with UNSUPPORTED."""
        super().__init__()
        if explicit not in ("hht", "refuse"):
            raise ValueError(f"explicit must be 'hht' or 'refuse', got {explicit!r}")
        self.explicit = explicit
        self.params: OpenSeesSoilParameters | None = None
        self.box: Box | None = None
        self.domain: OpenSeesDomain | None = None
        self._type = "x-t"
        self._dt_target = 0.0
        self._count = 0  # microsteps since initialize (receiver sampling phase)
        self._stepped = False
        self._broken: str | None = None  # why the session cannot go on (a failed step)
        self._factor_seconds = 0.0

    # ---- configure -------------------------------------------------------------------

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        ctype = coupling.type
        if tuple(coupling.inputs) != _INPUTS[ctype]:
            raise InvalidArgument(
                "coupling.inputs",
                f"the soil (lower) in {ctype} takes inputs {list(_INPUTS[ctype])}, "
                f"got {list(coupling.inputs)}",
            )
        extra = set(coupling.outputs) - set(_OUTPUTS[ctype])
        if extra:
            raise InvalidArgument(
                "coupling.outputs",
                f"the soil (lower) in {ctype} provides {list(_OUTPUTS[ctype])}, not "
                f"{sorted(extra)}",
            )
        params = OpenSeesSoilParameters.from_mapping(model, explicit=self.explicit)
        warnings = params.warnings()
        for w in warnings:
            log.warning("%s", w)
        box = build_box(params)
        need = memory_estimate(box)
        limit = params.mesh.memory_limit or 0.8 * _available_memory()
        if need > limit:
            raise InvalidArgument(
                "model.mesh",
                f"a mesh of {box.n_dofs} DOF needs about {need / 2**30:.3g} GiB in OpenSees, over "
                f"the limit of {limit / 2**30:.3g} GiB; coarsen the element size or shrink the box",
                estimate_bytes=need,
                limit_bytes=limit,
            )
        self._release()
        ballast = (params.ballast.k, params.ballast.d) if ctype == "x-x" else None
        t0 = time.perf_counter()
        domain = OpenSeesDomain(params, box, ballast)
        build_seconds = time.perf_counter() - t0
        self.params, self.box, self.domain, self._type = params, box, domain, ctype
        self._stepped = False
        self._broken = None
        f_ach = achievable_frequency(params.material, box.h, params.mesh.elements_per_wavelength)
        self._dt_target = params.integrator.dt or 1.0 / (20.0 * f_ach)
        n, nrec = box.footprints.n, len(box.receivers.names)
        outputs = {
            "ground_motion": OutputInfo(
                (n, 2), "m, m/s", "[q_g, dq_g/dt] of each rigid surface, positive upward"
            ),
            "receiver_velocity": OutputInfo(
                (-1, nrec, 3), "m/s", "surface receiver velocities (vx, vy, vz) per sample"
            ),
            "receiver_times": OutputInfo((-1,), "s", "time of each receiver sample"),
        }
        if ctype == "x-x":
            outputs["soil_ballast_force"] = OutputInfo(
                (n,), "N", "the soil's own ballast force on the soil, positive downward"
            )
        fp = box.footprints
        rigid_mass = box.lumped_mass(params.material.rho).ravel()
        info: dict[str, Any] = {
            **domain.info(),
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
            "microstep": self._dt_target,
            "achievable_frequency": f_ach,
            "memory_estimate_bytes": need,
            "build_seconds": build_seconds,
            "material": {
                "E": params.material.E, "nu": params.material.nu, "rho": params.material.rho,
                "beta": params.material.beta, "c_s": params.material.c_s,
                "c_p": params.material.c_p,
            },
            "ballast": {"k": params.ballast.k, "d": params.ballast.d, "owned": ctype == "x-x"},
            "static_equilibrium": STATIC_STATEMENT,
            "warnings": warnings,
        }
        log.info("OpenSees soil configured: %d DOF, %d elements, built in %.2f s",
                 box.n_dofs, box.n_elements, build_seconds)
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
            p = self.params
            sig.evaluate(tau, buf)
            np.multiply(buf[:, 0], p.ballast.k, out=out)  # type: ignore[union-attr]
            out += p.ballast.d * buf[:, 1]  # type: ignore[union-attr]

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
        alpha = params.integrator.alpha
        n = domain.box.footprints.n
        f0, f1, buf = np.empty(n), np.empty(n), np.empty((n, 2))
        every = params.receivers.sample_every
        n_samples = (self._count + n_micro) // every - self._count // every
        times = np.empty(n_samples)
        vel = np.empty((n_samples, len(domain.box.receivers.names), 3))
        vmax = params.integrator.max_velocity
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
            outputs["soil_ballast_force"] = params.ballast.k * (gm[:, 0] - qs[:, 0]) + (
                params.ballast.d * (gm[:, 1] - qs[:, 1])
            )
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
