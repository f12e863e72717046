"""Shared helpers of the vehicle tests: configure a VehicleSolver, drive it, read it."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from railcosim.protocol.signals import InputSignal, sample_nodes
from railcosim.protocol.solver import CouplingSpec
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver

#: A short track for fast tests: 3 + 11 + 3 sleepers (rail from x = -4.8 to 4.8 m).
SHORT = {"sleeper": {"n_start": 3, "n_coupling": 11, "n_end": 3}}


def merged(*models: Mapping[str, Any]) -> dict[str, Any]:
    """Merge nested model maps (later ones win, section by section)."""
    out: dict[str, Any] = {}
    for m in models:
        for k, v in m.items():
            if isinstance(v, Mapping) and isinstance(out.get(k), dict):
                out[k] = {**out[k], **v}
            else:
                out[k] = dict(v) if isinstance(v, Mapping) else v
    return out


def make_solver(
    model: Mapping[str, Any] | None = None,
    coupling: str = "x-t",
    ground: bool = True,
    order: int = 0,
    t0: float = 0.0,
):
    """A configured and initialized solver; returns (solver, ConfigureResult)."""
    s = VehicleSolver()
    inputs = ("ground_motion",) if ground else ()
    res = s.configure(dict(model or {}), CouplingSpec(coupling, "upper", inputs,
                                                      COUPLING_OUTPUTS, order, None))
    s.initialize(t0)
    return s, res


GroundFn = Callable[[float], np.ndarray]  # t -> (n, 2) ground motion [q_g, q_g']


def step(s: VehicleSolver, t: float, H: float, ground: GroundFn | None = None,
         order: int = 0):
    """One macro step; ``ground(t)`` sampled at the protocol's nodes (None: rigid)."""
    if s.coupling is not None and "ground_motion" in s.coupling.inputs:
        n = s.config.n_points
        if ground is None:
            samples = np.zeros((order + 1, n, 2))
        else:
            samples = np.stack([ground(tau) for tau in sample_nodes(t, H, order)])
        return s.step(t, H, {"ground_motion": InputSignal(t, H, samples)})
    return s.step(t, H, {})


def run(s: VehicleSolver, n_steps: int, H: float, ground: GroundFn | None = None,
        order: int = 0, record: tuple[str, ...] = ()):
    """n_steps macro steps from the solver's time; returns {name: stacked outputs} + stats."""
    t = float(s.time)
    hist: dict[str, list[np.ndarray]] = {k: [] for k in record}
    micro = 0
    for _ in range(n_steps):
        r = step(s, t, H, ground, order)
        t += H
        micro += r.microsteps
        for k in record:
            hist[k].append(r.outputs[k].copy())
    out = {k: np.array(v) for k, v in hist.items()}
    out["microsteps"] = micro
    return out
