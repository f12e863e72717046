"""Monolithic reference: cost per microstep, its own time error, and what it measures.

Run by hand (several minutes on 2 cores)::

    python bench/bench_monolithic.py [--scenario scenarios/ci.toml] [--t-end 0.24]
                                      [--repeats 3] [--cosim]

Prints

1. the wall time per microstep of the monolith (median of ``--repeats`` runs of
   200 microsteps) beside one SpMV with the soil stiffness (the same run's
   baseline: a microstep costs about 1 + PCG-iterations such products);
2. the microstep study: the run at h = 2.5e-5 s (default) against h/2 over
   ``--t-end`` — relative max differences of ground velocity, ballast force,
   wheel displacement, contact force;
3. with ``--cosim``: the error of every co-simulation (X-T, X-X x Jacobi,
   Gauss-Seidel x H = 1e-3, 1e-4 s) against the monolith at h/2, and the
   ratio e(1e-3)/e(1e-4).

``--soil-time`` instead measures how much of the Gauss-Seidel X-T error is the soil's
time integration: the explicit soil, HHT (alpha -0.05 and 0) at dt = H, and HHT alpha = 0
at the monolith's own microstep, against the monolith (the last table of
docs/stability.md; use ``--t-end 0.1``).

``--stability FIGURE`` instead draws docs/stability.md's figure: the real
co-simulations of the small paper-mesh box (Jacobi/GS, X-T/X-X, HHT/explicit
soil) and the growth rate of the linearised map T for each soil time
integration and mesh (railcosim.monolithic.cosim_map), and prints the table behind it.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
from railcosim.master.cosimulation import Cosimulation
from railcosim.monolithic.integrator import State, Trapezoidal
from railcosim.monolithic.model import from_scenario
from railcosim.monolithic.reference import DEFAULT_MICROSTEP, integrate
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.scenario import load_scenario
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

QUANTITIES = ("ground velocity", "ballast force", "wheel displacement", "contact force")


def extract(out):
    return {
        "ground velocity": out("lower", "ground_motion")[..., 1],
        "ballast force": out("upper", "ballast_force"),
        "wheel displacement": out("upper", "wheel_displacement"),
        "contact force": out("upper", "contact_force"),
    }


def rel(a, b):
    return {q: float(np.max(np.abs(a[q] - b[q])) / np.max(np.abs(b[q]))) for q in QUANTITIES}


def per_microstep(cm, repeats: int) -> None:
    tr = Trapezoidal(cm.system, DEFAULT_MICROSTEP)
    nv, ns = cm.system.upper.n, cm.system.lower.n
    st = cm.static
    z = np.zeros
    times = []
    for _ in range(repeats):
        s = State(0.0, st.q.copy(), z(nv), z(nv), z(ns), z(ns), z(ns))
        t0 = time.perf_counter()
        for _ in range(200):
            tr.step(s)
        times.append((time.perf_counter() - t0) / 200)
    K = cm.system.lower.K
    x = np.random.default_rng(0).standard_normal(ns)
    sp = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(50):
            K @ x
        sp.append((time.perf_counter() - t0) / 50)
    its = tr.soil_iterations / max(tr.microsteps, 1)
    m, b = statistics.median(times), statistics.median(sp)
    print(f"monolith: {nv} + {ns} DOF, microstep {m * 1e3:.2f} ms (median of {repeats}); "
          f"SpMV with K_s {b * 1e3:.2f} ms; ratio {m / b:.1f} (PCG iterations/step {its:.2f})")


def cosim(sc, coupling, scheme, H, t_end, soil_integrator=None):
    s = sc.with_overrides(coupling=coupling, scheme=scheme, macro_step=H)
    cfg = s.cosim_config()
    if soil_integrator is not None:
        lower = {**cfg.models["lower"], "integrator": soil_integrator}
        cfg = dataclasses.replace(cfg, models={"upper": cfg.models["upper"], "lower": lower})
    cfg = dataclasses.replace(cfg, t_end=t_end)
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    t0 = time.perf_counter()
    rec = Cosimulation(cfg, eps, progress=False).run().record
    k = round(1e-3 / H)
    return {q: v[::k] for q, v in extract(rec.output).items()}, time.perf_counter() - t0


# ---- the stability figure (docs/stability.md) -------------------------------------------

BOX_VEHICLE = {"sleeper": {"n_start": 2, "n_coupling": 5, "n_end": 2}}
MESHES = {"0.6 m (CI/quick, m_r 416 kg)": [0.6, 0.6, 0.6],
          "0.3/0.6/0.6 m (paper, m_r 208 kg)": [0.3, 0.6, 0.6]}
INTEGRATIONS = {
    "explicit, dt = H (default)": ({"kind": "explicit"}, "as-is"),
    "explicit, safety 0.02 (dt < H)": ({"kind": "explicit", "safety": 0.02}, "as-is"),
    "HHT a=-0.05, dt = H (paper)": ({"kind": "hht"}, "as-is"),
    "HHT, a re-equilibrated": ({"kind": "hht"}, "equilibrium"),
    "HHT, dt = 2e-5 (~exact soil)": ({"kind": "hht", "dt": 2e-5}, "as-is"),
}
#: (mesh, integration) pairs left out: 50 HHT microsteps per application on a marginal
#: spectrum take ARPACK tens of minutes on 2 cores.
SKIP = {("0.6 m (CI/quick, m_r 416 kg)", "HHT, dt = 2e-5 (~exact soil)")}


def box_soil(h, integrator):
    """The small soft-soil box under 5 coupling sleepers (tests/monolithic/test_mono_stability)."""
    return {"material": "soft",
            "mesh": {"element_size": h, "margin_x": 1.2, "half_width": 2.4, "depth": 2.4},
            "track": {"n_coupling": 5, "spacing": 0.6}, "receivers": {"distances": [0.0]},
            "integrator": integrator}


def map_rate(h, integrator, restart, coupling="x-t", scheme="jacobi", H=1e-3):
    """Growth rate (1/s) of the dominant non-neutral eigenvalue of T (ARPACK)."""
    from railcosim.monolithic.cosim_map import CosimMap, SpectralResult
    from railcosim.soil_server.parameters import SoilParameters
    from scipy.sparse.linalg import ArpackNoConvergence

    T = CosimMap(BOX_VEHICLE, SoilParameters.from_mapping(box_soil(h, integrator)), coupling,
                 scheme, H, restart=restart)
    try:
        r = T.spectrum(k=10, tol=1e-8, ncv=60, maxiter=300)
    except ArpackNoConvergence as exc:  # marginal cases crowd |lambda| = 1: take what converged
        r = SpectralResult(exc.eigenvalues, H)
        if not r.eigenvalues.size:
            return float("nan"), float("nan")
    # neutral static modes of the dashpot-held box: |lambda| = 1 at 0 Hz (to ARPACK's
    # accuracy when capped at maxiter)
    keep = [i for i, (lam, f) in enumerate(zip(r.eigenvalues, r.frequencies, strict=True))
            if abs(abs(lam) - 1.0) > 1e-4 or f > 0.5]
    i = max(keep, key=lambda j: abs(r.eigenvalues[j]))
    return float(r.rates[i]), float(r.frequencies[i])


def real_run(coupling, scheme, integrator, t_end=0.34):
    from railcosim.master.config import CosimConfig

    model = box_soil([0.3, 0.6, 0.6], integrator)
    veh = {**BOX_VEHICLE, "wheelset": {"speed": 4.0}}
    cfg = CosimConfig(t_end=t_end, H=1e-3, coupling=coupling, scheme=scheme, order=0,
                      models={"upper": veh, "lower": model})
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    rec = Cosimulation(cfg, eps, progress=False).run().record
    return rec.times, np.abs(rec.output("lower", "ground_motion")[:, :, 1]).max(axis=1)


def stability_figure(path: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rates = {}
    for mname, h in MESHES.items():
        for iname, (integ, restart) in INTEGRATIONS.items():
            if (mname, iname) in SKIP:
                rates[(mname, iname)] = (float("nan"), float("nan"))
                continue
            t0 = time.perf_counter()
            rates[(mname, iname)] = map_rate(h, integ, restart)
            r, f = rates[(mname, iname)]
            print(f"Jacobi X-T H=1e-3 | {mname:34} | {iname:30} | {r:+7.2f} 1/s at {f:5.1f} Hz "
                  f"({time.perf_counter() - t0:.0f} s)")
    fig = Figure(figsize=(11, 4.2))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    runs = [("x-t", "jacobi", {"kind": "hht"}, "Jacobi X-T, HHT"),
            ("x-x", "jacobi", {"kind": "hht"}, "Jacobi X-X, HHT"),
            ("x-t", "gauss-seidel", {"kind": "hht"}, "GS X-T, HHT"),
            ("x-t", "jacobi", {"kind": "explicit"}, "Jacobi X-T, explicit")]
    for coupling, scheme, integ, label in runs:
        t, env = real_run(coupling, scheme, integ)
        ax1.semilogy(t, env, label=label)
    r_hht = rates[(list(MESHES)[1], "HHT a=-0.05, dt = H (paper)")][0]
    tt = np.linspace(0.1, 0.34, 20)
    ax1.semilogy(tt, 0.02 * np.exp(r_hht * (tt - 0.1)), "k:", label=f"map: exp({r_hht:.1f} t)")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel("max |dq_g/dt| over the rigid surfaces (m/s)")
    ax1.set_title("real co-simulations, soft soil, H = 1 ms, paper mesh")
    ax1.legend(fontsize=8)
    names = list(INTEGRATIONS)
    x = np.arange(len(names))
    for k, mname in enumerate(MESHES):
        ax2.bar(x + 0.4 * (k - 0.5), [rates[(mname, n)][0] for n in names], 0.4, label=mname)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    ax2.set_ylabel("growth rate ln(rho)/H (1/s)")
    ax2.set_title("linearised map T: Jacobi X-T, H = 1 ms")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"figure -> {path}")


def soil_time(sc, t_end: float) -> None:
    cm = from_scenario(sc)
    ref = extract(integrate(cm, 1e-3, round(t_end / 1e-3), microstep=DEFAULT_MICROSTEP).output)
    cases = [(1e-3, {"kind": "explicit"}), (1e-3, {"kind": "hht"}),
             (1e-4, {"kind": "explicit"}), (1e-4, {"kind": "hht"}),
             (1e-4, {"kind": "hht", "alpha": 0.0}),
             (1e-4, {"kind": "hht", "alpha": 0.0, "dt": DEFAULT_MICROSTEP})]
    print(f"GS X-T vs monolith over {t_end:g} s: " + ", ".join(QUANTITIES))
    for H, integ in cases:
        out, wall = cosim(sc, "x-t", "gauss-seidel", H, t_end, integ)
        e = rel(out, ref)
        print(f"H = {H:g} soil {integ}: " + " ".join(f"{e[q]:.3e}" for q in QUANTITIES)
              + f"  ({wall:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/ci.toml")
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cosim", action="store_true")
    ap.add_argument("--stability", metavar="FIGURE", default=None)
    ap.add_argument("--soil-time", action="store_true")
    a = ap.parse_args()
    if a.stability:
        stability_figure(a.stability)
        return
    if a.soil_time:
        soil_time(load_scenario(a.scenario), a.t_end or 0.1)
        return
    sc = load_scenario(a.scenario)
    t_end = a.t_end or sc.run.t_end
    cm = from_scenario(sc)
    per_microstep(cm, a.repeats)
    n = round(t_end / 1e-3)
    runs = {}
    for h in (DEFAULT_MICROSTEP, DEFAULT_MICROSTEP / 2):
        t0 = time.perf_counter()
        runs[h] = extract(integrate(cm, 1e-3, n, microstep=h).output)
        print(f"monolith h = {h:g} s over {t_end:g} s: {time.perf_counter() - t0:.1f} s wall")
    ref = runs[DEFAULT_MICROSTEP / 2]
    d = rel(runs[DEFAULT_MICROSTEP], ref)
    print("halving the microstep changes: " + ", ".join(f"{q} {v:.2e}" for q, v in d.items()))
    if not a.cosim:
        return
    print(f"{'coupling':8} {'scheme':13} " + " ".join(f"{q[:12]:>12}" for q in QUANTITIES)
          + "   (relative max error vs monolith; e(1e-3)/e(1e-4) below)")
    for coupling in ("x-t", "x-x"):
        for scheme in ("gauss-seidel", "jacobi"):
            e = {}
            for H in (1e-3, 1e-4):
                out, wall = cosim(sc, coupling, scheme, H, t_end)
                e[H] = rel(out, ref)
                cells = " ".join(f"{e[H][q]:12.3e}" for q in QUANTITIES)
                print(f"{coupling:8} {scheme:13} {cells}   H = {H:g} ({wall:.1f} s)")
            print(" " * 23 + " ".join(f"{e[1e-3][q] / e[1e-4][q]:12.1f}" for q in QUANTITIES))
            print(" " * 23 + " ".join(f"{e[1e-4][q] / d[q]:12.0f}" for q in QUANTITIES)
                  + "   e(1e-4) / monolith's microstep change")


if __name__ == "__main__":
    main()
