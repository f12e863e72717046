"""``run(scenario)``: the monolithic reference of a scenario, on the co-simulation's grid.

Outputs, with the co-simulation's names, units and signs (railcosim.protocol.variables,
vehicle_server and soil_server docstrings), at the macro grid
t_n = t0 + n H of the scenario (H = ``run.macro_step``):

* role "upper": ballast_force (n_c,) (dynamic part, on the soil, down +),
  sleeper_motion (n_c, 2), wheel_displacement, wheel_displacement_absolute,
  wheel_velocity, contact_force, rail_deflection_under_wheel,
  loss_of_contact (1 if f_c = 0 at any microstep of the step), wheel_position;
* role "lower": ground_motion (n_c, 2) [q_g, q_g'] of each rigid surface;
  soil_ballast_force (n_c,) — identical to the upper ballast_force here
  (one element, action = reaction), kept so X-X runs compare like for like;
* receivers: velocities (n_samples, n_rec, 3) at ``receiver_times``, sampled
  every ``receiver_every`` microsteps (the microstep ends).

The microstep h = H / ceil(H / microstep) divides H exactly.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .compare import discretisation_id
from .integrator import State, Trapezoidal
from .model import CoupledModel, from_scenario

__all__ = ["DEFAULT_MICROSTEP", "MonolithicResult", "integrate", "run"]

log = logging.getLogger(__name__)

#: Default microstep (s). Its time error is measured against h/2 by the tests and
#: bench/bench_monolithic.py (module docstring of :mod:`monolithic`).
DEFAULT_MICROSTEP = 2.5e-5

UPPER_OUTPUTS = (
    "ballast_force", "sleeper_motion", "wheel_displacement", "wheel_displacement_absolute",
    "wheel_velocity", "contact_force", "rail_deflection_under_wheel", "loss_of_contact",
    "wheel_position",
)
LOWER_OUTPUTS = ("ground_motion", "soil_ballast_force")


@dataclass
class MonolithicResult:
    """Time histories of a monolithic run (the co-simulation's :class:`RunRecord` API)."""

    times: np.ndarray
    outputs: dict[str, dict[str, np.ndarray]]
    receiver_times: np.ndarray
    receiver_velocity: np.ndarray
    receiver_names: tuple[str, ...]
    receiver_positions: np.ndarray
    point_positions: np.ndarray
    microstep: float
    stats: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def output(self, role: str, var: str) -> np.ndarray:
        return self.outputs[role][var]

    @property
    def n_done(self) -> int:
        return len(self.times) - 1


class _Recorder:
    """Collects outputs on the macro grid and receiver samples."""

    def __init__(self, cm: CoupledModel, n_steps: int, n_samples: int):
        self.cm = cm
        nc = cm.system.n_coupling
        shapes = {"ballast_force": (nc,), "sleeper_motion": (nc, 2), "ground_motion": (nc, 2),
                  "soil_ballast_force": (nc,)}
        self.out = {
            "upper": {k: np.zeros((n_steps + 1, *shapes.get(k, (1,)))) for k in UPPER_OUTPUTS},
            "lower": {k: np.zeros((n_steps + 1, *shapes[k])) for k in LOWER_OUTPUTS},
        }
        rd = cm.receiver_dofs
        self.rec_dofs = np.where(rd >= 0, rd, 0)
        self.rec_mask = rd >= 0
        self.rec_t = np.zeros(n_samples)
        self.rec_v = np.zeros((n_samples, *rd.shape))
        self.k = 0

    def sample(self, s: State) -> None:
        self.rec_t[self.k] = s.t
        self.rec_v[self.k] = np.where(self.rec_mask, s.w[self.rec_dofs], 0.0)
        self.k += 1

    def record(self, n: int, s: State, lost: bool) -> None:
        cm = self.cm
        vm, st = cm.vehicle, cm.static
        p = vm.params
        c, r = vm.dofs.coupling_dof, cm.system.lower.rigid
        dq = s.q[c] - st.q[c]
        bf = p.ballast.k * (s.u[r] - dq) + p.ballast.d * (s.w[r] - s.v[c])
        wheel = vm.dofs.wheel
        x = vm.wheel_position(s.t, cm.t0)
        up, lo = self.out["upper"], self.out["lower"]
        up["ballast_force"][n] = bf
        up["sleeper_motion"][n] = np.stack([dq, s.v[c]], axis=1)
        up["wheel_displacement"][n] = s.q[wheel] - st.q[wheel]
        up["wheel_displacement_absolute"][n] = s.q[wheel]
        up["wheel_velocity"][n] = s.v[wheel]
        up["contact_force"][n] = s.contact_force
        up["rail_deflection_under_wheel"][n] = vm.rail_deflection(s.q, x)
        up["loss_of_contact"][n] = 1.0 if lost else 0.0
        up["wheel_position"][n] = x
        lo["ground_motion"][n] = np.stack([s.u[r], s.w[r]], axis=1)
        lo["soil_ballast_force"][n] = bf


def integrate(
    cm: CoupledModel,
    H: float,
    n_steps: int,
    *,
    microstep: float = DEFAULT_MICROSTEP,
    receiver_every: int = 1,
    soil_solver: str = "auto",
    rtol: float = 1e-9,
    progress: Callable[[int], None] | None = None,
) -> MonolithicResult:
    """Integrate ``cm`` from its static state over ``n_steps`` steps of H (outputs at each).
    ``progress(n)``: called after each macro step with the steps done (a display)."""
    if not (H > 0.0 and microstep > 0.0):
        raise InvalidArgument("microstep", f"H and the microstep must be > 0 s, got {H}, "
                              f"{microstep}")
    if not (isinstance(receiver_every, int) and receiver_every >= 1):
        raise InvalidArgument("receiver_every", f"must be an integer >= 1, got {receiver_every!r}")
    sub = max(1, int(np.ceil(H / microstep * (1.0 - 1e-12))))
    h = H / sub
    wall0 = time.perf_counter()
    integ = Trapezoidal(cm.system, h, soil_solver=soil_solver, rtol=rtol)
    setup = time.perf_counter() - wall0
    nv, ns = cm.system.upper.n, cm.system.lower.n
    st = cm.static
    s = State(cm.t0, st.q.copy(), np.zeros(nv), np.zeros(nv), np.zeros(ns), np.zeros(ns),
              np.zeros(ns), contact_force=st.contact_force, compression=st.compression)
    total = n_steps * sub
    rec = _Recorder(cm, n_steps, total // receiver_every)
    rec.record(0, s, False)
    log.info("monolithic: %d upper + %d lower DOF, h = %.4g s (%d per macro step), soil %s",
             nv, ns, h, sub, integ.soil.kind)
    count = 0
    every = max(1, n_steps // 10)
    for n in range(n_steps):
        t_n = cm.t0 + n * H
        lost = False
        for _ in range(sub):
            integ.step(s)
            count += 1
            lost |= s.contact_force == 0.0
            if count % receiver_every == 0:
                rec.sample(s)
        s.t = t_n + H  # exact grid (no drift from summing h)
        rec.record(n + 1, s, lost)
        if progress is not None:
            progress(n + 1)
        if (n + 1) % every == 0:
            log.info("monolithic: t = %.4g s (%d/%d steps, %.1f s wall)", s.t, n + 1, n_steps,
                     time.perf_counter() - wall0)
    wall = time.perf_counter() - wall0
    times = cm.t0 + H * np.arange(n_steps + 1)
    recv = cm.soil.receivers
    return MonolithicResult(
        times=times,
        outputs=rec.out,
        receiver_times=rec.rec_t[: rec.k],
        receiver_velocity=rec.rec_v[: rec.k],
        receiver_names=tuple(recv.names),
        receiver_positions=recv.positions.copy(),
        point_positions=cm.vehicle.point_positions,
        microstep=h,
        stats={
            "microsteps": integ.microsteps,
            "newton_iterations": integ.newton_iterations,
            "soil_iterations": integ.soil_iterations,
            "setup_time": setup,
            "wall_time": wall,
        },
        info={
            "upper_dofs": nv,
            "lower_dofs": ns,
            "soil_solver": integ.soil.kind,
            "jacobi_bound": integ.soil.jacobi_bound,
            "z_nnz": int(integ.Z.nnz),
            "microsteps_per_macro_step": sub,
            "rtol": rtol,
        },
    )


def run(scenario: Any, **options: Any) -> MonolithicResult:
    """The monolithic reference of a parsed :class:`railcosim.railway.scenario.Scenario`.

    ``options``: microstep (s), receiver_every, soil_solver, rtol, progress (see
    :func:`integrate`).
    """
    r = scenario.run
    cm = from_scenario(scenario)
    res = integrate(cm, r.macro_step, r.n_steps, **options)
    res.info["scenario"] = scenario.name
    res.info["discretisation"] = discretisation_id(scenario)
    return res

