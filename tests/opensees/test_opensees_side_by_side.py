"""Side by side: the OpenSees soil (a third party's server) against the built-in soil.

Both are driven as protocol endpoints with the same soil (soft, 0.6 m
elements: the CI scenario's soil on a smaller box), each written in its own
schema, the same coupling points (an interface of 5 sleepers, as the vehicle
declares it), the same macro step and the same prescribed input history (a
wheel load passing over the sleepers, no vehicle), and compared on the soil
velocity under the mid sleeper and on PPV against distance (paper Eq. 6b).

* Same integrator (built-in HHT-alpha at the same microstep): the two must
  agree to round-off. They integrate the same semi-discrete system (same
  mesh, lumped mass, beta*K damping, Lysmer dashpots, rigid footprints);
  the one modelling difference is OpenSees' penalty imposition of the rigid
  footprints and symmetry planes (measured 2e-7 at H = 1 ms, 2e-6 at
  0.25 ms): tolerance 1e-5.
* Against the built-in's default explicit integrator (central differences,
  what the scenarios run): 5 % on PPV at every receiver and on the
  mid-sleeper velocity history (relative L2 norm), at H = 0.5 ms. The
  difference is the integrators', not the models': it halves when H halves
  (measured 5.6 % -> 2.6 % max, slope 1.1: the zero-order-hold input jumps at
  every macro step, which the two schemes sample differently), and the test
  checks that it shrinks.
"""

from __future__ import annotations

import numpy as np
import pytest
from opensees_cases import (
    XT,
    XX,
    builtin,
    builtin_model,
    client,
    moving_load,
    needs_opensees,
    ppv,
    relative_error,
    run_endpoint,
    small_model,
    spawn_opensees,
)

pytestmark = needs_opensees

N_C = 5
MID = (N_C - 1) // 2
POSITIONS = (np.arange(N_C) - MID) * 0.6
T_END = 0.06  # s: the load moves 2.4 m, from above the first sleeper to the last one


@pytest.fixture(scope="module")
def opensees():
    """One OpenSees server for the module (each run configures a new session)."""
    with spawn_opensees() as (endpoint, _proc):
        c = client(endpoint)
        yield c
        c.close()


_RUNS: dict[tuple, dict[str, np.ndarray]] = {}


def _xt(ep, kind: str, H: float, dt: float | None = None) -> dict[str, np.ndarray]:
    """The moving-load X-T run on the OpenSees server (``ep``) or the built-in soil (None);
    each run is made once per module (the OpenSees ones are the expensive part)."""
    key = (ep is None, kind, H, dt)
    if key not in _RUNS:
        step = {} if dt is None else {"dt": dt}
        n = round(T_END / H)
        if ep is None:
            _RUNS[key] = builtin(builtin_model(kind=kind, **step), XT, moving_load(POSITIONS),
                                 n, H, N_C)
        else:  # OpenSees integrates by HHT-alpha only
            _RUNS[key] = run_endpoint(ep, small_model(**step), XT, moving_load(POSITIONS), n, H,
                                      N_C)
    return _RUNS[key]


def test_same_integrator_agrees_to_round_off(opensees):
    H = 1e-3
    ops = _xt(opensees, "hht", H, dt=H)
    ref = _xt(None, "hht", H, dt=H)
    assert ops["receiver_velocity"].shape == ref["receiver_velocity"].shape
    errs = {name: relative_error(ops[name], ref[name])
            for name in ("ground_motion", "receiver_velocity")}
    print(f"OpenSees vs built-in HHT (H = dt = {H}): {errs}")
    assert max(errs.values()) < 1e-5, errs
    # Not a trivially quiet run: the mid sleeper moves at some 0.3 m/s under 50 kN.
    assert np.abs(ref["ground_motion"][:, MID, 1]).max() > 0.1
    assert ops["receiver_times"][-1] == pytest.approx(T_END, rel=1e-12)


def test_against_explicit_within_five_percent_and_converging(opensees):
    diffs = {}
    for H in (1e-3, 5e-4):
        ops = _xt(opensees, "hht", H, dt=H)
        ref = _xt(None, "explicit", H)
        v_ops, v_ref = ops["ground_motion"][:, MID, 1], ref["ground_motion"][:, MID, 1]
        l2 = float(np.linalg.norm(v_ops - v_ref) / np.linalg.norm(v_ref))
        p_ops, p_ref = ppv(ops["receiver_velocity"]), ppv(ref["receiver_velocity"])
        ppv_err = np.abs(p_ops / p_ref - 1.0)
        diffs[H] = relative_error(v_ops, v_ref)
        print(f"H = {H}: mid-sleeper velocity L2 {l2:.3%}, max {diffs[H]:.3%}; "
              f"PPV {np.round(p_ref, 4)} m/s, errors {np.round(ppv_err, 4)}")
    assert l2 < 0.05
    assert np.all(ppv_err < 0.05), ppv_err
    # PPV decays with distance beyond the footprint (y = 0 and 1.2 m lie on it) in both.
    assert np.all(np.diff(p_ops[1:4]) < 0) and np.all(np.diff(p_ref[1:4]) < 0)
    slope = np.log(diffs[1e-3] / diffs[5e-4]) / np.log(2.0)
    assert slope > 0.8, f"difference does not shrink with H (slope {slope:.2f}): {diffs}"


def test_xx_same_integrator_agrees_to_round_off(opensees):
    """X-X: the soil owns its copy of the interface's ballast element and receives the
    sleeper motion."""
    H = 1e-3
    omega = 2 * np.pi * 25.0

    def sleeper(t: float) -> np.ndarray:
        # 0.1 mm at 25 Hz, phase-shifted along the track as under a passing wheel.
        phase = omega * t - POSITIONS / 0.6
        return np.column_stack([-1e-4 * np.sin(phase), -1e-4 * omega * np.cos(phase)])

    ops = run_endpoint(opensees, small_model(dt=H), XX, sleeper, 30, H, N_C)
    ref = builtin(builtin_model(kind="hht", dt=H), XX, sleeper, 30, H, N_C)
    for name in ("ground_motion", "soil_ballast_force", "receiver_velocity"):
        err = relative_error(ops[name], ref[name])
        print(f"X-X {name}: {err:.2e}")
        assert err < 1e-5, name
    assert np.abs(ref["soil_ballast_force"]).max() > 1e3
