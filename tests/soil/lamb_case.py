"""The Lamb's-problem set-up shared by the validation tests (quarter model, point load).

Quarter model of the half-space: x = 0 and y = 0 symmetry planes, the load
P/4 on the corner node (0, 0, 0) — a rigid "surface" of one node, driven
through the same forcing path as the sleepers. Receivers on the surface at
(0, r, 0). Sizes are in units of the element size h so a case refines cleanly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from railcosim.soil_server.analytic import hann_ramp
from railcosim.soil_server.explicit import ExplicitIntegrator
from railcosim.soil_server.hht import HHTIntegrator
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.system import SoilSystem

E, NU, RHO = 155e6, 0.25, 1540.0
MU = E / (2 * (1 + NU))
C_S = math.sqrt(MU / RHO)
C_P = math.sqrt(3.0) * C_S
C_R = 0.919402 * C_S  # Rayleigh speed for nu = 1/4: gamma = c_s / c_R
P = 1.0e3


@dataclass(frozen=True)
class LambRun:
    times: np.ndarray
    uz: np.ndarray  # (n_times, n_receivers), upward
    distances: tuple[float, ...]
    system: SoilSystem
    integrator: object


def ricker_like(t: float, T: float) -> float:
    """Zero-impulse smooth pulse sin(2 pi t/T) sin^2(pi t/T) on [0, T] (C^2 at both ends)."""
    if t <= 0.0 or t >= T:
        return 0.0
    return math.sin(2 * math.pi * t / T) * math.sin(math.pi * t / T) ** 2


class _Load:
    def __init__(self, shape: str, T: float):
        self.f = hann_ramp if shape == "ramp" else ricker_like
        self.T = T

    def rigid_force(self, tau: float, out: np.ndarray) -> None:
        out[0] = -0.25 * P * self.f(tau, self.T)  # downward load: negative upward force


def run_lamb(
    kind: str,
    h: float,
    *,
    distances: tuple[float, ...],
    T_pulse: float,
    box: tuple[float, float, float],
    t_end: float,
    load: str = "ramp",
    boundary: str = "free",
    H: float = 1e-3,
    dt: float | None = None,
    rho: float = RHO,
) -> LambRun:
    """Run the quarter-model Lamb case; return the upward displacement at each macro-step end.
    ``rho``: the soil's density (a wrong one shows what the tests detect)."""
    Lx, Ly, Lz = box
    model = {
        "material": {"E": E, "nu": NU, "rho": rho, "beta": 0.0},
        "mesh": {
            "element_size": h,
            "margin_x": Lx,
            "half_width": Ly,
            "depth": Lz,
            "x_symmetry": True,
            "boundary": boundary,
        },
        "track": {"n_coupling": 1, "spacing": 1.0},
        "footprint": {"length_x": 1e-3 * h, "width_y": 1e-3 * h},
        "receivers": {"distances": list(distances), "sample_every": 1000000},
        "integrator": {"kind": kind, "dt": dt},
    }
    params = SoilParameters.from_mapping(model)
    system = SoilSystem(params)
    cls = ExplicitIntegrator if kind == "explicit" else HHTIntegrator
    integ = cls(system, params.integrator, np.zeros(1), np.zeros(1))
    forcing = _Load(load, T_pulse)
    nodes = system.receivers.nodes[: len(distances)]
    N = system.mesh.n_nodes
    n_steps = round(t_end / H)
    times = np.empty(n_steps)
    uz = np.empty((n_steps, len(distances)))
    t = 0.0
    for k in range(n_steps):
        integ.advance(t, H, forcing)
        t = (k + 1) * H
        times[k] = t
        uz[k] = integ.displacement().reshape(-1)[2 * N + nodes]
    return LambRun(times, uz, tuple(distances), system, integ)


def lamb_geometry(
    h: float,
    n_pulse: float = 16.0,
    r_over_h: tuple[float, ...] = (8.0, 16.0),
    *,
    r_scale: float | None = None,
) -> dict:
    """Pulse, receivers, window and a box whose reflections arrive after the window.

    Window end: the Rayleigh wave at the far receiver plus the pulse plus 2.6 h/c_s
    of plateau. Reflected P waves need a path 2L (bottom, x = L) or 2L - r
    (y = L) longer than c_p * t_end, with one element of margin.
    """
    s = r_scale if r_scale is not None else h
    T = n_pulse * s / C_S
    distances = tuple(r * s for r in r_over_h)
    r2 = max(distances)
    t_end = r2 / C_R + T + 2.6 * s / C_S
    path = C_P * t_end
    Lxz = 0.5 * path + s
    Ly = 0.5 * (path + r2) + s
    return {"T_pulse": T, "distances": distances, "t_end": t_end, "box": (Lxz, Ly, Lxz)}
