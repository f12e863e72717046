"""The master against LocalEndpoint (same runtime and codec as a server, no sockets).

* the start-up iteration is what keeps order 2 at slope 3 (without it the
  one-off O(H) input error of the first step caps the global order at 2);
* a run through LocalEndpoints and the same run through real servers give
  bit-identical records (the master cannot tell them apart).
"""

from __future__ import annotations

import numpy as np
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.oscillator_demo import oscillator_errors

# the session fixture oscillator_servers (two servers shared by the socket tests)
pytest_plugins = ["master_servers"]

P = OscillatorParams()
MODELS = {"upper": P.to_mapping(), "lower": P.to_mapping()}


def local_pair():
    return {
        "upper": LocalEndpoint(OscillatorSolver(), "mass1"),
        "lower": LocalEndpoint(OscillatorSolver(), "mass2"),
    }


def run(endpoints, **kw):
    cfg = CosimConfig(**{"models": MODELS, **kw})
    return Cosimulation(cfg, endpoints, progress=False).run()


def test_startup_iteration_keeps_order_three():
    # X-T: the harder start (the upper's first ballast_force already carries
    # the O(H) error of its held ground motion); X-X behaves the same.
    coupling = "x-t"
    # Same H range and argument as test_master_convergence.py; the start-up
    # error is a one-off O(H^2) position error when the first step holds its
    # inputs, so "reduced" shows slope ~2 where "iterate" shows ~3.
    Hs = (4e-3, 2e-3, 1e-3)
    slopes = {}
    for startup in ("iterate", "reduced"):
        errs = [
            oscillator_errors(
                run(
                    local_pair(),
                    t_end=0.2,
                    H=H,
                    coupling=coupling,
                    scheme="gauss-seidel",
                    order=2,
                    startup=startup,
                ),
                P,
            ).position
            for H in Hs
        ]
        slopes[startup] = np.polyfit(np.log(Hs), np.log(errs), 1)[0]
    assert abs(slopes["iterate"] - 3.0) <= 0.15, slopes
    assert slopes["reduced"] < 2.6, slopes


def test_local_and_socket_runs_are_bit_identical(oscillator_servers):
    kw = {"t_end": 0.05, "H": 1e-3, "coupling": "x-x", "scheme": "jacobi", "order": 2}
    a = run(local_pair(), **kw).record
    b = run(oscillator_servers, **kw).record
    for role, var in (
        ("upper", "sleeper_motion"),
        ("upper", "ballast_force"),
        ("lower", "ground_motion"),
        ("lower", "soil_ballast_force"),
    ):
        assert a.output(role, var).tobytes() == b.output(role, var).tobytes()
    assert (
        a.input("lower", "sleeper_motion").tobytes() == b.input("lower", "sleeper_motion").tobytes()
    )
