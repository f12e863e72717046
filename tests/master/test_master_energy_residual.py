"""The interface energy residual goes to zero as H -> 0, at the coupling's rate.

R(t) = W_upper(t) - W_lower(t), the work through the coupling element as
seen by each side (railcosim.master.energy). Measured on the convergence sweeps of
test_master_convergence.py (same servers, same runs, cached): max_t |R| for
H = 4, 2, 1 ms. Monolithically R = 0; co-simulated, each side's power
differs by the coupling error of its inputs, O(H^(k+1)), and the trapezoidal
sums over the same macro grid add no difference of their own, so the
expected rate is k+1. Asserted: slope >= k+1 - 0.25 (measured 0.98..3.0;
the 0.25 margin covers the X-X order-1 cases whose pre-asymptotic slope is
2.05..2.15 from above and GS X-T order 1 at 1.91..1.96) and R(1 ms) below
R(4 ms) / 2^(k+1).
"""

from __future__ import annotations

import pytest
from test_master_convergence import CASES, slope, sweep

# the session fixture oscillator_servers (two servers shared by the socket tests)
pytest_plugins = ["master_servers"]


@pytest.mark.parametrize("scheme, coupling, order", CASES)
def test_energy_residual_vanishes_with_h(oscillator_servers, scheme, coupling, order):
    res = [r for _, r in sweep(oscillator_servers, scheme, coupling, order)]
    s = slope(res)
    assert s >= order + 1 - 0.25, f"residual slope {s:.3f}: {res}"
    assert res[-1] < res[0] / 2 ** (order + 1)
