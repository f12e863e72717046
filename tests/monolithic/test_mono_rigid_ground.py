"""With the soil made rigid, the monolith is the vehicle server alone on rigid ground.

Reference: vehicle_server's VehicleSolver configured with no ground input
(rigid ground under every sleeper), integrated by its own adaptive Newmark at
tolerance 1e-10 m — an independent integrator of the same vehicle model.
Monolith: the same vehicle coupled to a soil box of E = 1e14 Pa (1e7 times
the soft soil; no stiffness damping, clamped far faces), so the rigid
surfaces move by < 1e-9 m under the ~1e5 N ballast forces where the ballast
itself compresses by ~4e-3 m.

The wheel runs at 300 km/h over the short track for 20 ms (onto the 5
coupling sleepers). Asserted over the 1 ms grid:

* wheel displacement within 2e-9 m (measured 6e-10 m: the soil's residual
  flexibility; the time errors are smaller);
* ballast forces of the coupling sleepers within 1e-4 of their peak;
* ground motion below 1e-8 m and 1e-5 m/s (the soil is all but rigid);
* contact force: the difference is the monolith's trapezoidal time error on
  the start-up transient (the static state of a standing wheel set moving at
  t = 0 rings the stiff contact at ~kHz), so it must converge at second
  order: halving the microstep (2.5e-5 -> 1.25e-5 s) divides it by more than
  3 (measured 3.4), and at 1.25e-5 s it is below 2e-3 of the force's range
  over the run (measured 1.2e-3).
"""

from __future__ import annotations

import numpy as np
from mono_cases import SHORT_VEHICLE, small_model, small_soil
from railcosim.monolithic.reference import integrate
from railcosim.protocol.solver import CouplingSpec
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver

H = 1e-3
STEPS = 20
VEHICLE = {**SHORT_VEHICLE, "wheelset": {"x0": -2.2}, "integrator": {"tolerance": 1e-10}}


def vehicle_alone():
    s = VehicleSolver()
    s.configure(VEHICLE, CouplingSpec("x-t", "upper", (), COUPLING_OUTPUTS, 0, None))
    s.initialize(0.0)
    out = {k: [] for k in ("wheel_displacement", "contact_force", "ballast_force")}
    for n in range(STEPS):
        r = s.step(n * H, H, {})
        for k in out:
            out[k].append(np.asarray(r.outputs[k]))
    return {k: np.array(v) for k, v in out.items()}


def test_rigid_soil_reproduces_the_vehicle_on_rigid_ground():
    soil = small_soil(material={"E": 1e14, "beta": 0.0}, boundary="fixed")
    cm = small_model(VEHICLE, soil)
    ref = vehicle_alone()
    assert np.max(np.abs(ref["ballast_force"])) > 1e4  # the wheel did load the coupling zone
    e_cf = []
    for h in (2.5e-5, 1.25e-5):
        res = integrate(cm, H, STEPS, microstep=h)
        wd = res.output("upper", "wheel_displacement")[1:, 0]
        cf = res.output("upper", "contact_force")[1:, 0]
        bf = res.output("upper", "ballast_force")[1:]
        gm = res.output("lower", "ground_motion")
        e_wd = np.max(np.abs(wd - ref["wheel_displacement"][:, 0]))
        e_cf.append(np.max(np.abs(cf - ref["contact_force"][:, 0])) / np.ptp(ref["contact_force"]))
        e_bf = np.max(np.abs(bf - ref["ballast_force"])) / np.max(np.abs(ref["ballast_force"]))
        print(f"rigid soil, h = {h:g}: wheel {e_wd:.2e} m, contact force {e_cf[-1]:.2e}, "
              f"ballast {e_bf:.2e}, ground {np.max(np.abs(gm[..., 0])):.2e} m, "
              f"{np.max(np.abs(gm[..., 1])):.2e} m/s")
        assert e_wd < 2e-9
        assert e_bf < 1e-4
        assert np.max(np.abs(gm[..., 0])) < 1e-8
        assert np.max(np.abs(gm[..., 1])) < 1e-5
    assert e_cf[0] / e_cf[1] > 3.0
    assert e_cf[1] < 2e-3


def test_integrate_reports_each_macro_step_to_a_progress_display():
    cm = small_model(VEHICLE, small_soil(material={"E": 1e14, "beta": 0.0}, boundary="fixed"))
    seen: list[int] = []
    quiet = integrate(cm, H, 5, microstep=2.5e-5)
    shown = integrate(cm, H, 5, microstep=2.5e-5, progress=seen.append)
    assert seen == [1, 2, 3, 4, 5]
    for var in ("wheel_displacement", "contact_force"):  # watching changes nothing
        assert np.array_equal(quiet.output("upper", var), shown.output("upper", var))
