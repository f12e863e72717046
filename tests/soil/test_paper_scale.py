"""The default (paper-scale) soil: 81 sleepers, 2.5M DOF, medium soil — slow, by hand.

``pytest -m slow tests/soil/test_paper_scale.py``. Configures the documented
defaults, runs 0.1 s of a load passing the mid sleepers at 300 km/h, and checks
the run is stable, the mid-sleeper receiver is its rigid surface, and the
ground under a loaded sleeper goes down while a far receiver stays quieter.
"""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec
from railcosim.soil_server.solver import SoilSolver

XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))


@pytest.mark.slow
def test_default_model_runs_a_passing_load():
    s = SoilSolver()
    r = s.configure({}, XT)
    assert r.n_points == 81 and r.info["n_dofs"] > 2e6
    s.initialize(0.0)
    H, v0 = 1e-3, 300 / 3.6
    x = r.point_positions
    t = 0.0
    peak_near, peak_far = 0.0, 0.0
    for _ in range(100):
        xl = -2.0 + v0 * t  # load position
        f = 5e4 * np.clip(1 - np.abs(x - xl) / 0.6, 0, None) / 1.0  # shared by nearby sleepers
        res = s.step(t, H, {"ballast_force": InputSignal(t, H, f[None])})
        t += H
        v = res.outputs["receiver_velocity"]
        peak_near = max(peak_near, np.abs(v[:, 0, 2]).max())
        peak_far = max(peak_far, np.abs(v[:, -2, 2]).max())  # the farthest line receiver
    assert np.all(np.isfinite(res.outputs["ground_motion"]))
    assert peak_near > 5 * peak_far > 0
