"""Why Jacobi X-T at H = 1e-3 s on soft soil is unstable in the paper and not with our default.

Model (docs/stability.md): the paper's track and soft soil on a small soil box under
5 coupling sleepers with the paper's element size along the track
(hx = 0.3 m, hy = hz = 0.6 m: rigid-surface mass 208 kg, as in scenarios/paper.toml).
T is the linearised co-simulation map of railcosim.monolithic.cosim_map — the soil
server's own integrator objects plus the linearised vehicle — and rho(T) its
spectral radius (ARPACK), leaving out the neutral static modes (lambda = 1,
0 Hz) that a box held only by dashpots has.

Asserted (the paper's §5 findings, with the paper's soil integrator):

* HHT-alpha (alpha = -0.05, ABAQUS/Standard's default, dt = H): Jacobi X-T
  is unstable, growth rate ln(rho)/H > 20 1/s (measured 31.9 1/s at 65 Hz);
  Jacobi X-X stays bounded (power iteration: measured -13 1/s);
* the map is the co-simulation: the real, nonlinear co-simulation (master,
  LocalEndpoint, vehicle and soil servers; Hertz contact, wheel rolling at
  4 m/s so it stays on the short rail) grows at the map's rate, within 20 %
  over 0.2-0.34 s (block maxima of 10 ms; measured 30 1/s vs 31.9: the moving
  contact and the load's own transient make the difference);
* slow: the default explicit integrator (central differences, dt = H on soft
  soil) makes the same Jacobi X-T stable, rho < 1 (measured 0.99914, a 0 Hz
  drift mode; the largest oscillatory one 0.9958 at 23 Hz, -4.3 1/s)
  — the reason our default model did not reproduce the paper — and the real
  X-X run stays bounded (peak 0.018 m/s, the load's own response).
"""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.monolithic.cosim_map import CosimMap
from railcosim.protocol.local import LocalEndpoint
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

H = 1e-3
VEHICLE = {"sleeper": {"n_start": 2, "n_coupling": 5, "n_end": 2}}
SOIL = {
    "material": "soft",
    "mesh": {"element_size": [0.3, 0.6, 0.6], "margin_x": 1.2, "half_width": 2.4, "depth": 2.4},
    "track": {"n_coupling": 5, "spacing": 0.6},
    "receivers": {"distances": [0.0]},
}


def soil(kind: str) -> dict:
    return {**SOIL, "integrator": {"kind": kind}}


def cosim_map(kind: str, coupling: str = "x-t", scheme: str = "jacobi") -> CosimMap:
    return CosimMap(VEHICLE, SoilParameters.from_mapping(soil(kind)), coupling, scheme, H)


_cache: dict = {}


def oscillatory_rho(kind: str, k: int = 10):
    """Largest |lambda| of T (rate 1/s, frequency Hz) leaving out the neutral static modes
    (|lambda| = 1 to ARPACK's tolerance at 0 Hz)."""
    if kind not in _cache:
        r = cosim_map(kind).spectrum(k=k, tol=1e-8, ncv=60)
        keep = [i for i, (lam, f) in enumerate(zip(r.eigenvalues, r.frequencies, strict=True))
                if abs(abs(lam) - 1.0) > 1e-6 or f > 0.5]
        i = max(keep, key=lambda j: abs(r.eigenvalues[j]))
        _cache[kind] = (abs(r.eigenvalues[i]), r.rates[i], r.frequencies[i])
    return _cache[kind]


def test_hht_jacobi_xt_is_unstable_and_xx_is_not():
    rho, rate, f = oscillatory_rho("hht")
    print(f"HHT Jacobi X-T: rho = {rho:.6f}, rate {rate:.2f} 1/s at {f:.1f} Hz")
    assert rho > 1.0
    assert rate > 20.0
    rate_xx, _ = cosim_map("hht", "x-x").power(200)
    print(f"HHT Jacobi X-X: power-iteration rate {rate_xx:.2f} 1/s")
    assert rate_xx < 0.0


@pytest.mark.slow
def test_explicit_default_makes_the_same_jacobi_xt_stable():
    rho, rate, f = oscillatory_rho("explicit", k=12)
    print(f"explicit Jacobi X-T: rho = {rho:.6f}, rate {rate:.2f} 1/s at {f:.1f} Hz")
    assert rho < 1.0


def _run(coupling: str, kind: str, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    veh = {**VEHICLE, "wheelset": {"speed": 4.0}}
    # The soil takes its sleepers from the vehicle's declared interface, not its model.
    lower = {k: v for k, v in soil(kind).items() if k != "track"}
    cfg = CosimConfig(t_end=t_end, H=H, coupling=coupling, scheme="jacobi", order=0,
                      models={"upper": veh, "lower": lower})
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    rec = Cosimulation(cfg, eps, progress=False).run().record
    return rec.times, np.abs(rec.output("lower", "ground_motion")[:, :, 1]).max(axis=1)


def _block_rate(t, env, a, b, block=10):
    m = np.nonzero((t >= a) & (t < b))[0]
    blocks = [m[i:i + block] for i in range(0, len(m), block)]
    bt = np.array([t[bl][np.argmax(env[bl])] for bl in blocks])
    be = np.array([env[bl].max() for bl in blocks])
    return float(np.polyfit(bt, np.log(be), 1)[0])


def test_real_cosimulation_grows_at_the_maps_rate():
    _, rate, _ = oscillatory_rho("hht")
    t, env = _run("x-t", "hht", 0.34)
    measured = _block_rate(t, env, 0.2, 0.34)
    print(f"real Jacobi X-T (HHT): growth {measured:.2f} 1/s, map {rate:.2f} 1/s, "
          f"peak {env.max():.3g} m/s")
    assert measured == pytest.approx(rate, rel=0.2)


@pytest.mark.slow
def test_real_cosimulation_xx_stays_bounded():
    t, env = _run("x-x", "hht", 0.34)
    early, late = env[t < 0.24].max(), env[t >= 0.24].max()
    print(f"real Jacobi X-X (HHT): peak {early:.3g} m/s before 0.24 s, {late:.3g} after")
    # X-T reaches ~40 m/s by 0.34 s; X-X stays at the moving load's own response
    assert early < 0.1
    assert late < 1.5 * early
