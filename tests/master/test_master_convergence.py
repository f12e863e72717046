"""Every scheme x coupling type x extrapolation order converges to the exact
two-mass oscillator solution with the expected order — over real sockets.

Servers: two ``python -m railcosim.oscillator_server`` processes on ephemeral loopback
ports (shared session fixture); the master reaches them through SolverClient.
Each oscillator subsystem is integrated exactly (matrix exponential), so the
error against the monolithic exact solution is the coupling error alone and
its order is the extrapolation's: global error O(H^(k+1)).

Measured: e(H) = max over the macro grid of |x - x_exact| of both masses, for
H = 4, 2, 1 ms over t_end = 0.2 s; the slope of log e vs log H (least squares)
must be k+1 within +-0.15. Why this range:

* asymptotic regime: the fastest mode has omega ~ sqrt(k2 + kc) ~ 33 rad/s,
  so omega*H = 0.03..0.13 << 1; the next error term is smaller by a factor
  ~omega*H, which moves the slope by < 0.05 (measured slopes 0.98..3.00);
  Jacobi X-T with ZOH is also stable there;
* rounding floor: the smallest error (order 2, H = 1 ms) is ~7e-6 m on
  amplitudes of ~3 m, eight orders above rounding;
* t_end = 0.2 s is one period of the fast mode and a sixth of the slow one,
  long enough for the accumulated error to dominate the one-off start-up
  error (the start-up iteration, railcosim.master.cosimulation, keeps that at
  O(H^(k+1)) — without it order 2 would show slope 2, see
  tests/master/test_master_local_endpoint.py,
  test_startup_iteration_keeps_order_three) and short enough for the CI budget
  (12 cases x 350 macro steps).

The interface energy residual is measured in the same runs
(test_master_energy_residual.py reads the cached results).
"""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.extrapolation import EXTRAPOLATIONS
from railcosim.master.schemes import SCHEMES
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.railway.oscillator_demo import oscillator_errors

# the session fixture oscillator_servers (two servers shared by the socket tests)
pytest_plugins = ["master_servers"]

HS = (4e-3, 2e-3, 1e-3)
T_END = 0.2
SLOPE_TOL = 0.15

CASES = [
    (s, c, k)
    for s in sorted(SCHEMES)
    for c in sorted(COUPLING_TYPES)
    for k in sorted(EXTRAPOLATIONS)
]
_cache: dict[tuple, list[tuple[float, float]]] = {}


def sweep(endpoints, scheme, coupling, order):
    """[(max position error, max |energy residual|) for H in HS], cached per case."""
    key = (scheme, coupling, order)
    if key not in _cache:
        p = OscillatorParams()
        out = []
        for H in HS:
            cfg = CosimConfig(
                t_end=T_END,
                H=H,
                coupling=coupling,
                scheme=scheme,
                order=order,
                models={"upper": p.to_mapping(), "lower": p.to_mapping()},
            )
            res = Cosimulation(cfg, endpoints, progress=False).run()
            assert res.record.n_done == round(T_END / H)
            out.append(
                (
                    oscillator_errors(res, p).position,
                    float(np.max(np.abs(res.record.monitor("residual")))),
                )
            )
        _cache[key] = out
    return _cache[key]


def slope(values):
    return float(np.polyfit(np.log(HS), np.log(values), 1)[0])


@pytest.mark.parametrize("scheme, coupling, order", CASES)
def test_converges_with_order_k_plus_one(oscillator_servers, scheme, coupling, order):
    errs = [e for e, _ in sweep(oscillator_servers, scheme, coupling, order)]
    s = slope(errs)
    assert abs(s - (order + 1)) <= SLOPE_TOL, f"slope {s:.3f}, errors {errs}"
    assert errs[-1] < errs[0]
