"""Small models shared by the monolithic tests (imported by name: no conftest here)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from railcosim.monolithic.integrator import State, Trapezoidal
from railcosim.monolithic.model import build
from railcosim.soil_server.parameters import SoilParameters

#: A short track: 2 + 5 + 2 sleepers (rail from x = -2.4 m to 2.4 m).
SHORT_VEHICLE = {"sleeper": {"n_start": 2, "n_coupling": 5, "n_end": 2}}


def small_soil(material="soft", h=0.6, boundary="absorbing", integrator=None, **mesh):
    """A small soil box under the 5 coupling sleepers of SHORT_VEHICLE."""
    m = {"element_size": h, "margin_x": 1.2, "half_width": 2.4, "depth": 2.4,
         "boundary": boundary, **mesh}
    return SoilParameters.from_mapping({
        "material": material,
        "mesh": m,
        "track": {"n_coupling": 5, "spacing": 0.6},
        "receivers": {"distances": [0.0, 1.2, 2.4]},
        **({"integrator": integrator} if integrator else {}),
    })


def small_model(vehicle=None, soil=None):
    return build(vehicle or SHORT_VEHICLE, soil or small_soil())


def rest_state(system, t=0.0) -> State:
    nv, ns = system.upper.n, system.lower.n
    z = np.zeros
    return State(t, z(nv), z(nv), z(nv), z(ns), z(ns), z(ns))


def consistent_acceleration(system, s: State) -> None:
    """a, b from the equations of motion at (x, v) (no contact): M a = F - C v - K x."""
    K, C, M = system.global_K(), system.global_C(), system.global_M()
    x = np.concatenate([s.q, s.u])
    v = np.concatenate([s.v, s.w])
    acc = sp.linalg.spsolve(M.tocsc(), system.global_f() - C @ v - K @ x)
    nv = system.upper.n
    s.a[:] = acc[:nv]
    s.b[:] = acc[nv:]


class Energy:
    """E = 1/2 v'Mv + 1/2 x'Kx - F'x and the power v'Cv (constant load F, no contact)."""

    def __init__(self, system):
        self.K, self.C, self.M = system.global_K(), system.global_C(), system.global_M()
        self.F = system.global_f()

    def __call__(self, s: State) -> float:
        x = np.concatenate([s.q, s.u])
        v = np.concatenate([s.v, s.w])
        return float(0.5 * v @ (self.M @ v) + 0.5 * x @ (self.K @ x) - self.F @ x)

    def power(self, s: State) -> float:
        v = np.concatenate([s.v, s.w])
        return float(v @ (self.C @ v))


__all__ = ["SHORT_VEHICLE", "Energy", "State", "Trapezoidal", "consistent_acceleration",
           "rest_state", "small_model", "small_soil"]
