"""The full model on rigid ground: the paper's 0.7 s pass at 300 km/h.

Reference: the wheel's vertical momentum balance. Over the pass
int (f - m_v g) dt = m_v (zdot(T) - zdot(0)), so the mean contact force is
the static wheel load P = m_v g up to m_v zdot(T) / (P T), which is 5e-4
here (the wheel ends 0.67 m from the rail's free end, where the rail is
softer, still settling downward). Asserted: the mean within 0.2 % of P; the
impulse identity to 1e-4 P T with the trapezoidal rule on the macro-step
samples at H = 1e-3 (measured 1e-6 P T; the samples alias the 139 Hz
sleeper-passing ripple a little) and to 1e-5 P T at H = 1e-4; no loss of
contact on the smooth rail (the force stays within about +-4 % of P).
"""

from __future__ import annotations

import numpy as np
import pytest
from vehicle_helpers import make_solver, run

RECORD = ("contact_force", "loss_of_contact", "wheel_velocity", "wheel_position")


def _pass(H: float):
    s, _ = make_solver({})  # the paper's model, default start x0 = -29 m
    n = round(0.7 / H)
    out = run(s, n, H, None, record=RECORD)
    f = np.r_[s.static.contact_force, out["contact_force"][:, 0]]
    return s, out, f


def _check(s, out, f, H, impulse_tol):
    p = s.model.params
    P = p.static_wheel_load
    T = 0.7
    assert not out["loss_of_contact"].any()
    assert f.min() > 0.9 * P and f.max() < 1.1 * P
    t = np.arange(len(f)) * H
    impulse = np.trapezoid(f - P, t)
    assert impulse / T == pytest.approx(0.0, abs=2e-3 * P)  # the mean force is P
    momentum = p.wheelset.mass * out["wheel_velocity"][-1, 0]  # zdot(0) = 0 (static)
    assert abs(impulse - momentum) < impulse_tol * P * T
    assert out["wheel_position"][-1, 0] == pytest.approx(-29.0 + 300 / 3.6 * T)


def test_rigid_ground_pass_at_macro_step_1e_3():
    s, out, f = _pass(1e-3)
    _check(s, out, f, 1e-3, 1e-4)


@pytest.mark.slow
def test_rigid_ground_pass_at_macro_step_1e_4_agrees_with_1e_3():
    s, out, f = _pass(1e-4)
    _check(s, out, f, 1e-4, 1e-5)
    _, _, f3 = _pass(1e-3)
    # rigid ground: the macro step only moves the microstep grid; same answer to tolerance
    P = s.model.params.static_wheel_load
    assert np.max(abs(f[::10] - f3)) < 2e-3 * P
