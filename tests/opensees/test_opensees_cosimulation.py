"""The OpenSees soil in co-simulations with the vehicle, through the unchanged master.

A wheelset (10 t, the paper's track, 3 + 5 + 3 sleepers) passes at 40 m/s
over the small soft-soil box of :mod:`opensees_cases`; X-T, Gauss-Seidel,
H = 1 ms, 0.08 s (the wheel passes the mid sleeper at 0.06 s). Each soil gets
the model in its own schema; the coupling points are the vehicle's, passed on
by the master as ``coupling.interface``.

* The same run with the built-in soil integrated by HHT-alpha at the same
  microstep must give the same co-simulation to 1e-5: the soils agree to
  ~2e-7 (test_opensees_side_by_side) and the vehicle's feedback may amplify
  a difference, not create one.
* The run with the built-in's default explicit integrator must give the
  same PPV at every receiver and the same peak velocity under the mid
  sleeper within 5 % (the integrators' difference, see the side-by-side test).

Capabilities: the server declares rollback = false, so the master's
order-2 start-up iteration (which repeats steps with save/restore) must fall
back to the reduced start with a warning and never ask for a save; and a
role it does not declare is refused before configure, naming the server.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from opensees_cases import (
    builtin_model,
    client,
    needs_opensees,
    ppv,
    relative_error,
    small_model,
    spawn_opensees,
)
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.protocol.errors import CapabilityMismatch
from railcosim.protocol.local import LocalEndpoint
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

pytestmark = needs_opensees

VEHICLE = {"sleeper": {"n_start": 3, "n_coupling": 5, "n_end": 3},
           "wheelset": {"speed": 40.0, "x0": -2.4}}
MID = 2


def _config(soil_model: dict, **kw) -> CosimConfig:
    args = {"t_end": 0.08, "H": 1e-3, "coupling": "x-t", "scheme": "gauss-seidel", "order": 0,
            "models": {"upper": VEHICLE, "lower": soil_model}, **kw}
    return CosimConfig(**args)


def _run(cfg: CosimConfig, soil) -> tuple:
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"), "lower": soil}
    res = Cosimulation(cfg, eps, progress=False).run()
    rec = res.record
    gm = rec.output("lower", "ground_motion")
    rv = np.concatenate([np.asarray(s.outputs["lower"]["receiver_velocity"]) for s in rec.steps])
    bf = rec.output("upper", "ballast_force")
    return res, gm, rv, bf


@pytest.fixture(scope="module")
def opensees():
    with spawn_opensees() as (endpoint, _proc):
        c = client(endpoint)
        yield c
        c.close()


def test_cosimulation_matches_the_builtin_soil(opensees):
    res, gm, rv, bf = _run(_config(small_model(dt=1e-3)), opensees)
    assert res.record.n_done == 80 and res.summaries["lower"]["engine"] == "OpenSees"
    _, gm_h, rv_h, bf_h = _run(_config(builtin_model(kind="hht", dt=1e-3)),
                               LocalEndpoint(SoilSolver(), "soil"))
    errs = {"ground_motion": relative_error(gm, gm_h), "ballast_force": relative_error(bf, bf_h),
            "receiver_velocity": relative_error(rv, rv_h)}
    print(f"co-simulation, OpenSees vs built-in HHT: {errs}")
    assert max(errs.values()) < 1e-5, errs
    assert np.abs(bf_h).max() > 1e4  # the wheel's dynamic load reaches the soil

    _, gm_e, rv_e, _ = _run(_config(builtin_model(kind="explicit")),
                            LocalEndpoint(SoilSolver(), "soil"))
    p, p_e = ppv(rv), ppv(rv_e)
    err = np.abs(p / p_e - 1.0)
    peak, peak_e = np.abs(gm[:, MID, 1]).max(), np.abs(gm_e[:, MID, 1]).max()
    print(f"vs built-in explicit: PPV {np.round(p_e, 5)} m/s, errors {np.round(err, 4)}; "
          f"mid-sleeper peak velocity {peak_e:.4g} m/s, error {abs(peak / peak_e - 1):.3%}")
    # PPV at every receiver (y = 0, 1.2 m on the footprint, 2.4, 3.6 m, the mid sleeper)
    # and the peak under the mid sleeper. The whole velocity history differs more at
    # H = 1 ms (phase: 5.6 % in L2 here); it is compared at H = 0.5 ms in
    # test_opensees_side_by_side, where the difference is shown to shrink with H.
    assert np.all(err < 0.05), err
    assert abs(peak / peak_e - 1.0) < 0.05


def test_no_rollback_means_reduced_start_and_no_save(opensees, caplog):
    caplog.set_level(logging.WARNING, logger="railcosim.master.cosimulation")
    cfg = _config(small_model(dt=1e-3), t_end=0.005, order=2, startup="auto")
    res, gm, _, _ = _run(cfg, opensees)
    assert list(res.record.passes) == [1] * 5  # no step repeated: nothing was saved/restored
    assert "needs rollback" in caplog.text and "reduced order" in caplog.text
    assert res.solvers["lower"].capabilities["rollback"] is False
    assert np.all(np.isfinite(gm))
    # Asking for the iteration explicitly is refused at set-up, naming the server.
    strict = _config(small_model(dt=1e-3), t_end=0.005, order=2, startup="iterate")
    with pytest.raises(CapabilityMismatch, match=r"rollback = false") as ei:
        _run(strict, opensees)
    assert opensees.address in str(ei.value)


def test_undeclared_role_is_refused_before_configure(opensees):
    cfg = CosimConfig(t_end=0.002, H=1e-3, models={"upper": small_model(), "lower": VEHICLE})
    eps = {"upper": opensees, "lower": LocalEndpoint(VehicleSolver(), "vehicle")}
    with pytest.raises(CapabilityMismatch) as ei:
        Cosimulation(cfg, eps, progress=False).run()
    msg = str(ei.value)
    assert "opensees-soil" in msg and "'upper'" in msg
    assert opensees.ping().result["state"] in ("GREETED", "FINALIZED")
