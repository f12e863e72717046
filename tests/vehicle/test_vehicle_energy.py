"""Energy conservation of the integrator with every damper removed and no external work.

Set-up: railpad and ballast dampers zero, gravity zero (so no weight does
work and the moving-force load m_v g is zero too), the wheel speed 1e-6 m/s
(the contact point moves 50 nm in the run: no traction work), rigid ground.
Energy E = v.M.v/2 + q.K.q/2 (+ (2/5) k_Hz delta^(5/2) for the Hertz spring).

* Linear (the track alone, released from its static deflection under
  gravity): the trapezoidal rule conserves E of a linear undamped system
  exactly, so only rounding is left: asserted to 1e-9 relative over > 5000
  microsteps (measured ~3e-12).
* Hertz (the wheel dropped onto the rail at 0.1 m/s, bouncing, with losses
  of contact): the trapezoidal work of the contact force, (f_n + f_n+1)/2
  * ddelta, differs from the exact work by O(f'' ddelta^3) per step, a local
  error of the order the controller bounds; so the drift is asserted to
  stay below 1e-4 relative at tol = 1e-8 m (measured ~1e-5) and to fall with
  the tolerance like the global error, tol^(2/3) (a factor ~21.5 over two
  decades; at least 7 asserted).
"""

from __future__ import annotations

import numpy as np
from railcosim.vehicle_server.integrator import S_LOST, S_MICRO, Newmark, Status
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.statics import static_equilibrium
from vehicle_helpers import SHORT, merged

FREE = merged(SHORT, {"railpad": {"d": 0.0}, "ballast": {"d": 0.0}, "gravity": 0.0,
                      "wheelset": {"speed": 1e-6, "x0": 0.0}})


def energy(m: VehicleModel, q: np.ndarray, v: np.ndarray, t: float) -> float:
    e = 0.5 * v @ (m.M @ v) + 0.5 * q @ (m.K @ q)
    if m.params.contact.model == "hertz":
        idx, val = m.contact_vector(t)
        delta = val @ q[idx] + m.rail_profile(m.wheel_position(t))
        if delta > 0:
            e += 0.4 * m.params.contact.k_hz * delta**2.5
    return float(e)


def _run(m: VehicleModel, q0, v0, n=50, H=1e-3):
    nm = Newmark(m.kernel_data, len(m.dofs.coupling))
    nm.set_state(q0, v0)
    e0 = energy(m, nm.q, nm.v, 0.0)
    t, micro, lost, drift = 0.0, 0, 0, 0.0
    for _ in range(n):
        code, st = nm.advance(t, H)
        assert code == Status.OK
        t += H
        micro += int(st[S_MICRO])
        lost += int(st[S_LOST])
        drift = max(drift, abs(energy(m, nm.q, nm.v, t) - e0) / e0)
    return drift, micro, lost


def test_linear_track_conserves_energy_to_rounding():
    loaded = VehicleModel.from_mapping(merged(FREE, {"gravity": 9.81}))
    q0 = static_equilibrium(loaded).q
    q0[loaded.dofs.wheel] = 0.0  # the wheel's own position carries no energy here
    m = VehicleModel.from_mapping(merged(FREE, {"contact": {"model": "moving_force"}}))
    drift, micro, _ = _run(m, q0, None)
    assert micro > 5000
    assert drift < 1e-9


def test_hertz_contact_energy_drift_is_bounded_by_the_tolerance():
    drifts = {}
    for tol in (1e-7, 1e-8, 1e-9):
        m = VehicleModel.from_mapping(merged(FREE, {"integrator": {"tolerance": tol}}))
        v0 = np.zeros(m.n_dof)
        v0[m.dofs.wheel] = -0.1
        drift, _, lost = _run(m, np.zeros(m.n_dof), v0)
        assert lost > 0  # the contact opened and closed: the nonlinearity was exercised
        drifts[tol] = drift
    assert drifts[1e-8] < 1e-4
    assert drifts[1e-7] / drifts[1e-9] > 7.0
