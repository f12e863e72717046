"""SoilSolver: the lower subsystem (paper §2 Eq. 2, Fig. 3; §3 Eqs. 3b, 5b) as a Solver.

Coupling (role "lower" in both types):

* X-T (ABAQUS UAMP analogue): input ``ballast_force`` (n,) — the force of each
  coupling ballast element on its rigid surface, positive downward — applied
  on the rigid surface's vertical DOF; output ``ground_motion`` (n, 2).
* X-X (UDISP analogue): input ``sleeper_motion`` (n, 2) [q_s, dq_s/dt]; the
  soil holds its own ballast spring-damper (``model.ballast`` k_b, d_b) between
  an "unconnected" node moved as the input says and the rigid surface;
  outputs ``ground_motion`` and ``soil_ballast_force`` =
  k_b (q_g - q_s) + d_b (dq_g/dt - dq_s/dt) (on the soil, positive downward).

Every step also returns ``receiver_velocity`` (n_samples, n_receivers, 3) and
``receiver_times`` (n_samples,) (see :mod:`railcosim.soil_server.receivers`); receiver
names and positions are in configure's ``info``. The soil starts at rest: all
quantities are the dynamic part relative to the static equilibrium of step 0.

The coupling points: when the master passes the upper solver's ``coupling.interface``
(configure and validate), the coupling-zone sleepers are its points and, in X-X, the
soil's ballast copy its element (:mod:`railcosim.soil_server.parameters`); otherwise
``model.track`` and ``model.ballast`` say them. In X-T a model may set ``track`` beside
an interface: the soil then keeps its own points and the master maps between them and
the sleepers (refused in X-X: the soil's ballast copy belongs to the sleepers, see
:mod:`railcosim.soil_server.parameters`). Either way configure and validate declare the
points built, the rigid surfaces' centres (x_i, 0, 0), as the reply's ``interface``
(kind "rigid_surface"; in X-X with the ballast copy as its element). ``validate``
checks a model as configure does, its geometry included (mesh, memory, footprints,
receivers on surface nodes), and assembles nothing.

Resources are bounded before they are taken: the box's node count and memory are
estimated in closed form from the parameters and refused (naming the key that makes
the box large, the estimate against the limit) before any grid exists; the limit is
the server's ``memory_cap`` (``railcosim serve soil --memory-cap``) or 80 % of the
available memory, which a model's ``mesh.memory_limit`` can only lower. A step is
refused before it starts (:func:`check_step`, INVALID_ARGUMENT naming ``H``) when it
would need more than ``integrator.max_microsteps`` microsteps, ends past the largest
double or does not move the time; between microsteps the integrators check the
server's stop request (``Solver.check_interrupted``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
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
    check_step_time,
)

from .confined_path import snapshot_directory
from .explicit import ExplicitIntegrator
from .hht import HHTIntegrator
from .integrator import Integrator
from .mesh import achievable_frequency
from .parameters import SoilParameters, own_points
from .receivers import check_on_nodes
from .schema import MODEL_SCHEMA
from .snapshots import Snapshots
from .system import SoilGeometry, SoilSystem, build_geometry

__all__ = ["INTEGRATORS", "SoilSolver", "check_step"]

log = logging.getLogger(__name__)

#: Registry of the soil's time integrators (``model.integrator.kind``).
INTEGRATORS: dict[str, type[Integrator]] = {"explicit": ExplicitIntegrator, "hht": HHTIntegrator}

#: Input variable of each coupling type (the lower subsystem's side).
_INPUTS = {"x-t": ("ballast_force",), "x-x": ("sleeper_motion",)}
_OUTPUTS = {"x-t": ("ground_motion",), "x-x": ("ground_motion", "soil_ballast_force")}

#: A small, quick model the conformance kit can configure (3 sleepers, ~1.3k DOF), every
#: key written out (defaults but the box) so the kit's schema check reaches every constraint.
CONFORMANCE_MODEL: dict[str, Any] = {
    "material": "medium",
    "mesh": {"element_size": 0.6, "f_max": None, "elements_per_wavelength": 10.0,
             "margin_x": 1.2, "half_width": 2.4, "depth": 2.4, "x_symmetry": False,
             "boundary": "absorbing", "memory_limit": None, "grade_below": None},
    "track": {"n_coupling": 3, "spacing": 0.6},
    "footprint": {"length_x": 0.3, "width_y": 1.3},
    "ballast": {"k": 25.5e6, "d": 40e3},
    "receivers": {"distances": [0.0, 1.2, 2.4], "x": 0.0, "sample_every": 1},
    "integrator": {"kind": "explicit", "safety": 0.9, "alpha": -0.05, "dt": None,
                   "linear_solver": "auto", "max_velocity": 100.0, "max_microsteps": 1000},
    "snapshots": {"every": 0, "directory": "soil_snapshots", "volume": False},
}

STATIC_STATEMENT = (
    "soil starts at rest; inputs and outputs are the dynamic part relative to the "
    "static equilibrium of step 0 (vehicle and track in equilibrium on fixed soil)"
)


class _BallastForceInput:
    """X-T: upward force on each rigid DOF = -ballast_force (which is positive downward)."""

    def __init__(self, signal: InputSignal):
        self.signal = signal

    def rigid_force(self, tau: float, out: np.ndarray) -> None:
        self.signal.evaluate(tau, out)
        np.negative(out, out=out)


class _SleeperMotionInput:
    """X-X: the imposed end of the ballast element pulls with k_b q_s + d_b dq_s/dt (upward)."""

    def __init__(self, signal: InputSignal, k: float, d: float):
        self.signal = signal
        self.k = k
        self.d = d
        self.buf = np.empty(signal.shape)

    def rigid_force(self, tau: float, out: np.ndarray) -> None:
        self.signal.evaluate(tau, self.buf)
        np.multiply(self.buf[:, 0], self.k, out=out)
        out += self.d * self.buf[:, 1]


def _parse(model: Mapping[str, Any], coupling: CouplingSpec | None) -> SoilParameters:
    """The coupling's variables checked, then the model parsed with the coupling's
    interface (the upper's points), when there is one."""
    if coupling is None:
        return SoilParameters.from_mapping(model)
    ctype = coupling.type
    check_role_variables(coupling, _INPUTS[ctype], _OUTPUTS[ctype], "the soil (lower)")
    if ctype == "x-x" and own_points(model, coupling.interface):
        raise InvalidArgument(
            "model.track",
            "x-x: the soil holds a copy of the ballast element per coupling point, and the "
            "element belongs to the sleepers of coupling.interface; on points of its own it "
            "would be another ballast, so the soil's own points are for x-t only: drop "
            "model.track to build on the interface's sleepers, or couple x-t")
    return SoilParameters.from_mapping(model, coupling.interface, owns_ballast=ctype == "x-x")


def _declared(params: SoilParameters, positions: np.ndarray, ctype: str | None) -> Interface:
    """The coupling points this soil built, as its reply's ``interface``: the rigid
    surfaces' centre points (x_i, 0, 0); in X-X with its ballast copy as the element."""
    x = np.asarray(positions, dtype=np.float64)
    element = ({"stiffness": params.ballast.k, "damping": params.ballast.d}
               if ctype == "x-x" else {})
    return Interface(np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]),
                     "rigid_surface", params.track.spacing, element)


def _geometry(params: SoilParameters, memory_cap: float | None,
              interface_points: bool) -> SoilGeometry:
    """Size and memory, mesh, footprints and receivers, every receiver on a surface node
    (the check that configure and validate share)."""
    geometry = build_geometry(params, memory_cap=memory_cap, interface_points=interface_points)
    check_on_nodes(geometry.receivers, params.receivers, geometry.mesh)
    return geometry


def _interface_points(model: Mapping[str, Any], coupling: CouplingSpec | None) -> bool:
    """True when the coupling points are the upper's interface's, not the model's own."""
    return (coupling is not None and coupling.interface is not None
            and not own_points(model, coupling.interface))


def check_step(integrator: Integrator, t: float, H: float, max_microsteps: int) -> None:
    """Refuse, before anything is computed, a step from ``t`` of ``H`` this soil cannot take
    as asked (INVALID_ARGUMENT naming ``H``: each reason is known from the request and
    the configured model alone, so the master may ask again with another H): a step whose
    end overflows or does not move the time, a subnormal H, and one that would need more
    than ``max_microsteps`` microsteps (``model.integrator.max_microsteps``), which would
    hold the server, and the receiver buffers, in proportion to H."""
    check_step_time(t, H)
    dt = integrator.dt
    if not H / dt * (1.0 - 1e-12) <= max_microsteps:  # what Integrator.microsteps counts
        raise InvalidArgument(
            "H", f"a macro step of {H!r} s needs {H / dt:.6g} {integrator.kind} microsteps of "
            f"{dt:.6g} s, more than model.integrator.max_microsteps = {max_microsteps}; take "
            "shorter macro steps (or raise the limit)",
            microsteps=H / dt, max_microsteps=max_microsteps, microstep=dt)


def _outputs(n: int, n_receivers: int, ctype: str | None) -> dict[str, OutputInfo]:
    outputs = {
        "ground_motion": OutputInfo(
            (n, 2), "m, m/s", "[q_g, dq_g/dt] of each rigid surface, positive upward"
        ),
        "receiver_velocity": OutputInfo(
            (-1, n_receivers, 3), "m/s", "surface receiver velocities (vx, vy, vz) per sample"
        ),
        "receiver_times": OutputInfo((-1,), "s", "time of each receiver sample"),
    }
    if ctype == "x-x":
        outputs["soil_ballast_force"] = OutputInfo(
            (n,), "N", "the soil's own ballast force on the soil, positive downward"
        )
    return outputs


def _info(params: SoilParameters, geometry: SoilGeometry, ctype: str | None) -> dict[str, Any]:
    """The facts of configure's ``info`` beyond the geometry's that need no assembly."""
    mat = params.material
    return {
        "dofs": geometry.mesh.n_dofs,
        "achievable_frequency": achievable_frequency(
            mat, geometry.mesh.h, params.mesh.elements_per_wavelength
        ),
        "elements_per_wavelength": params.mesh.elements_per_wavelength,
        "material": {"E": mat.E, "nu": mat.nu, "rho": mat.rho, "beta": mat.beta,
                     "c_s": mat.c_s, "c_p": mat.c_p},
        "ballast": {"k": params.ballast.k, "d": params.ballast.d, "owned": ctype == "x-x"},
        "static_equilibrium": STATIC_STATEMENT,
        **geometry.rigid.info(),
        "warnings": _resolution_warnings(params) + geometry.rigid.warnings(),
    }


def _resolution_warnings(params: SoilParameters) -> list[str]:
    mp = params.mesh
    if mp.f_max is None or mp.element_size is None:
        return []
    f_ach = achievable_frequency(
        params.material,
        mp.element_size,  # type: ignore[arg-type]
        mp.elements_per_wavelength,
    )
    if f_ach >= mp.f_max:
        return []
    return [
        f"model.mesh.element_size {max(mp.element_size):g} m cannot resolve "  # type: ignore[arg-type]
        f"f_max = {mp.f_max:g} Hz with {mp.elements_per_wavelength:g} elements per shear "
        f"wavelength (c_s = {params.material.c_s:.4g} m/s): achievable frequency "
        f"{f_ach:.4g} Hz"
    ]


class SoilSolver(Solver):
    """3D FE soil (structured hexahedra, absorbing boundary, rigid surfaces, receivers)."""

    CAPABILITIES = Capabilities(
        name="soil",
        version="0.1.0",
        coupling={"x-t": ("lower",), "x-x": ("lower",)},
        input_orders=(0, 1, 2),
        rollback=True,
        checkpoint=True,
        description="3D finite-element soil half model: 8-node hexahedra, Lysmer-Kuhlemeyer "
        "dashpots, rigid sleeper footprints; explicit (matrix-free) or HHT-alpha",
        extra={
            "conformance": {
                "model": CONFORMANCE_MODEL,
                "coupling": CouplingSpec(
                    "x-t", "lower", ("ballast_force",), ("ground_motion",)
                ).to_wire(),
                "H": 1e-3,
                "t0": 0.0,
                "input_scale": {"ballast_force": 1e3},
            }
        },
        model_schema=MODEL_SCHEMA,
    )

    def __init__(self, memory_cap: float | None = None,
                 snapshot_root: str | Path | None = None) -> None:
        """``memory_cap`` (bytes): the most memory any model may take on this server
        (``railcosim serve soil --memory-cap``); None: 80 % of the memory available at
        each configure or validate. A model's ``mesh.memory_limit`` can only lower it.
        ``snapshot_root``: the directory every model's ``snapshots.directory`` lies in
        (``--snapshot-root``; None: the working directory), which no peer can leave
        (:mod:`railcosim.soil_server.snapshots`)."""
        super().__init__()
        self.snapshot_root = Path.cwd() if snapshot_root is None else Path(snapshot_root)
        if memory_cap is not None and not (math.isfinite(memory_cap) and memory_cap > 0):
            raise ValueError(f"memory_cap must be a number of bytes > 0, got {memory_cap!r}")
        self.memory_cap = memory_cap
        self.params: SoilParameters | None = None
        self.system: SoilSystem | None = None
        self.integrator: Integrator | None = None
        self.snapshots: Snapshots | None = None
        self._type = "x-t"
        self._steps = 0

    # ---- configure -----------------------------------------------------------------

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        params = _parse(model, coupling)
        # Drop the previous session's buffers before allocating the new ones.
        self.system = self.integrator = self.snapshots = None
        geometry = _geometry(params, self.memory_cap, _interface_points(model, coupling))
        system = SoilSystem(params, geometry)
        n = system.rigid.n
        ctype = coupling.type
        if ctype == "x-x":
            k_x, d_x = np.full(n, params.ballast.k), np.full(n, params.ballast.d)
        else:
            k_x, d_x = np.zeros(n), np.zeros(n)
        integrator = INTEGRATORS[params.integrator.kind](system, params.integrator, k_x, d_x)
        if params.snapshots.every > 0:
            self.snapshots = Snapshots(
                system.mesh, snapshot_directory(self.snapshot_root, params.snapshots.directory),
                params.snapshots.every, volume=params.snapshots.volume)
        self.params, self.system, self.integrator, self._type = params, system, integrator, ctype
        info = _info(params, geometry, ctype)
        for msg in info["warnings"]:
            log.warning(msg)
        log.info(
            "soil configured: %d DOF, %s microstep %.3g s",
            system.mesh.n_dofs,
            params.integrator.kind,
            integrator.dt,
        )
        return ConfigureResult(
            n_points=n,
            outputs=_outputs(n, system.receivers.n, ctype),
            point_positions=system.rigid.positions.copy(),
            info={**system.info(), **integrator.info(), **info},
            interface=_declared(params, system.rigid.positions, ctype),
        )

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        """What configure would answer for ``model`` (and ``coupling``, its interface
        included), refused with the same errors: the model parsed and its geometry built
        (mesh grid, memory estimate, footprints, receivers), nothing assembled or
        allocated, the solver and any session it holds left as they were. The ``info``
        is configure's but what needs the assembled system (rigid-surface masses,
        microstep and stability bounds, threads); ``dofs`` is the DOF count."""
        params = _parse(model, coupling)
        geometry = _geometry(params, self.memory_cap, _interface_points(model, coupling))
        ctype = None if coupling is None else coupling.type
        n = geometry.rigid.n
        return ConfigureResult(
            n_points=n,
            outputs=_outputs(n, geometry.receivers.n, ctype),
            point_positions=geometry.rigid.positions.copy(),
            info={**geometry.info(), **_info(params, geometry, ctype)},
            interface=_declared(params, geometry.rigid.positions, ctype),
        )

    # ---- run -----------------------------------------------------------------------------

    def _running(self) -> tuple[SoilSystem, Integrator, SoilParameters]:
        if self.system is None or self.integrator is None or self.params is None:
            raise InvalidArgument("state", "the soil model was released; configure again")
        return self.system, self.integrator, self.params

    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]:
        system, integ, _ = self._running()
        integ.reset()
        self._steps = 0
        n = system.rigid.n
        out = {
            "ground_motion": np.zeros((n, 2)),
            "receiver_velocity": np.zeros((0, system.receivers.n, 3)),
            "receiver_times": np.zeros(0),
        }
        if self._type == "x-x":
            out["soil_ballast_force"] = np.zeros(n)
        return out

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        system, integ, params = self._running()
        check_step(integ, t, H, params.integrator.max_microsteps)
        if self._type == "x-x":
            sig = inputs["sleeper_motion"]
            forcing: Any = _SleeperMotionInput(sig, params.ballast.k, params.ballast.d)
        else:
            sig = inputs["ballast_force"]
            forcing = _BallastForceInput(sig)
        record = integ.advance(t, H, forcing, self.check_interrupted)
        t_end = t + H
        gm = integ.ground_motion(t_end, forcing)
        outputs = {
            "ground_motion": gm,
            "receiver_velocity": record.receiver_velocity,
            "receiver_times": record.receiver_times,
        }
        if self._type == "x-x":
            qs = sig.evaluate(t_end)
            outputs["soil_ballast_force"] = params.ballast.k * (
                gm[:, 0] - qs[:, 0]
            ) + params.ballast.d * (gm[:, 1] - qs[:, 1])
        self._steps += 1
        if self.snapshots is not None:
            self.snapshots.maybe_write(self._steps, t_end, integ.displacement(),
                                       integ.velocity())
        return StepResult(
            outputs,
            microsteps=record.microsteps,
            iterations=0,
            stats={"microstep": H / record.microsteps, "dofs": system.mesh.n_dofs},
        )

    def _save_impl(self) -> Any:
        _, integ, _ = self._running()
        return (integ.save(), self._steps, self._written())

    def _save_into(self, previous: Any) -> Any:
        _, integ, _ = self._running()
        return (integ.save(reuse=previous[0]), self._steps, self._written())

    def _restore_impl(self, state: Any) -> None:
        # The integrator's state (its microstep count is the receivers' sampling phase),
        # the macro-step count (the snapshots' phase) and the snapshots written so far (the
        # .pvd collection lists them): a restored or imported run samples and writes on.
        _, integ, _ = self._running()
        inner, steps, written = state
        integ.restore(inner)
        self._steps = steps
        if self.snapshots is not None:
            self.snapshots.written = {"surface": [], "volume": []}
            for kind, t, name in written:
                self.snapshots.written[str(kind)].append((float(t), str(name)))

    def _written(self) -> list[tuple[str, float, str]]:
        """(collection, time, file) of every snapshot written so far."""
        if self.snapshots is None:
            return []
        return [(kind, t, name) for kind, rows in self.snapshots.written.items()
                for t, name in rows]

    def _finalize_impl(self) -> dict[str, Any]:
        summary: dict[str, Any] = {}
        if self.system is not None:
            summary["n_dofs"] = self.system.mesh.n_dofs
        if self.integrator is not None:
            summary["integrator"] = self.integrator.kind
        # Release the large buffers (Solver rule 9); configure builds them anew.
        self.system = self.integrator = self.snapshots = None
        return summary
