"""The coupled system of a scenario, from the two servers' own public model APIs.

Upper block: :class:`railcosim.vehicle_server.model.VehicleModel` built from the same
configure map the vehicle server receives (its M, C, K, weights, coupling
sleepers, contact vector, Hertz law and static state). Lower block:
:class:`railcosim.soil_server.system.SoilSystem` built from the soil server's parameters
(its reduced M, C = beta K + dashpots, K and rigid-surface DOFs). Nothing is
re-derived here: the same discretisations the co-simulation runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.system import ReducedMatrices, SoilSystem
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.statics import StaticState

from .system import CoupledSystem, LowerBlock, UpperBlock

__all__ = ["CoupledModel", "VehicleContact", "build", "from_scenario"]


class VehicleContact:
    """The vehicle model's contact at time t: Hermite contact vector and rail profile."""

    def __init__(self, model: VehicleModel, t0: float):
        self.model = model
        self.t0 = t0
        p = model.params
        self.k_hz = float(p.contact.k_hz)
        self.load = float(p.static_wheel_load) if p.contact.model == "moving_force" else None

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        x = self.model.wheel_position(t, self.t0)
        idx, val = self.model.contact_vector(t, self.t0)
        return idx, val, self.model.rail_profile(x)


@dataclass
class CoupledModel:
    """A scenario's coupled system with what the outputs need (static state, maps)."""

    system: CoupledSystem
    vehicle: VehicleModel
    soil: SoilSystem
    reduced: ReducedMatrices
    static: StaticState
    t0: float

    @property
    def receiver_dofs(self) -> np.ndarray:
        """Reduced DOF of each receiver component (n_rec, 3); -1 where constrained (always 0)."""
        return self.reduced.red_index[self.soil.receivers.dofs]


def build(vehicle_model: Any, soil: SoilParameters, t0: float = 0.0) -> CoupledModel:
    """The coupled system of a vehicle configure map and soil parameters.

    The coupling sleepers and the rigid surfaces must be the same points (the
    master's coupling-point check): their x positions are compared.
    """
    vm = VehicleModel.from_mapping(vehicle_model)
    ss = SoilSystem(soil)
    xv = vm.point_positions
    xs = ss.rigid.positions
    if xv.shape != xs.shape or not np.allclose(xv, xs, rtol=0.0, atol=1e-9):
        raise InvalidArgument(
            "soil.track",
            f"the vehicle's {xv.size} coupling sleepers and the soil's {xs.size} rigid "
            "surfaces are not at the same x",
        )
    red = ss.reduced_matrices()
    st = vm.static_state()
    kb, db = float(vm.params.ballast.k), float(vm.params.ballast.d)
    upper = UpperBlock(vm.M, vm.C, vm.K, vm.f_gravity.copy(), vm.dofs.coupling_dof.copy())
    f_s = np.zeros(red.n)
    # Cancel the static ballast force k_b |q_s0| on the soil: it feels the dynamic part only.
    f_s[red.rigid_dofs] = -kb * st.q[vm.dofs.coupling_dof]
    lower = LowerBlock(
        m=red.M.diagonal().copy(),
        K=red.K,
        beta=float(red.beta),
        c=red.dashpot.copy(),
        rigid=red.rigid_dofs.copy(),
        f=f_s,
    )
    system = CoupledSystem(upper, lower, kb, db, VehicleContact(vm, t0), t0)
    return CoupledModel(system, vm, ss, red, st, t0)


def from_scenario(scenario: Any) -> CoupledModel:
    """The coupled system of a parsed :class:`railcosim.railway.scenario.Scenario`."""
    return build(_plain(scenario.vehicle_model), scenario.soil, t0=scenario.run.t0)


def _plain(obj: Any) -> Any:
    """Frozen scenario maps (MappingProxyType, tuples) back to dicts and lists."""
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return [_plain(v) for v in obj]
    return obj
