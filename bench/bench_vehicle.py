#!/usr/bin/env python3
"""The vehicle subsystem's speed: the paper's 0.7 s rigid-ground pass at 300 km/h.

Run by hand (not a test)::

    python bench/bench_vehicle.py [--repeats 5] [--tolerance 1e-8]

For each macro step H in (1e-3, 1e-4) the paper's model (504 DOF, Hertz
contact, default microstep tolerance) runs the whole pass (700 or 7000
macro steps, rigid ground: ground_motion held at zero) three ways:

* kernel    -- the compiled Newmark kernel alone (``Newmark.advance``): the baseline;
* solver    -- ``VehicleSolver.step`` (input signal, checks, outputs, counters);
* endpoint  -- through ``railcosim.protocol.local.LocalEndpoint`` (the runtime and the
  codec a server runs, no sockets): what a master pays per step besides
  the network.

Printed: medians over ``--repeats`` runs of the wall time of the pass,
microsteps per second (the kernel's microsteps / wall time) and the ratio
to the kernel baseline of the same H measured in the same run. Target: the
pass well under 10 s (the vehicle must never dominate a paper-scale
co-simulation). Numba compilation is done (and cached) before timing.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from railcosim.protocol.local import LocalEndpoint  # noqa: E402
from railcosim.protocol.signals import InputSignal  # noqa: E402
from railcosim.protocol.solver import CouplingSpec  # noqa: E402
from railcosim.vehicle_server.integrator import S_MICRO, Newmark, Status  # noqa: E402
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver  # noqa: E402
from railcosim.vehicle_server.statics import static_equilibrium  # noqa: E402

T_PASS = 0.7


def _model(tol: float) -> dict:
    return {"integrator": {"tolerance": tol}}


def _spec() -> CouplingSpec:
    return CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS, 0, None)


def run_kernel(H: float, tol: float) -> tuple[float, int]:
    s = VehicleSolver()
    s.configure(_model(tol), _spec())
    model = s.model
    nm = Newmark(model.kernel_data, len(model.dofs.coupling))
    nm.set_state(static_equilibrium(model).q, level=0)
    n = round(T_PASS / H)
    zero = np.zeros((1, len(model.dofs.coupling), 2))
    t, micro = 0.0, 0
    w0 = time.perf_counter()
    for _ in range(n):
        code, st = nm.advance(t, H, zero)
        if code != Status.OK:
            raise RuntimeError(f"kernel failed with status {code}")
        micro += int(st[S_MICRO])
        t += H
    return time.perf_counter() - w0, micro


def run_solver(H: float, tol: float) -> tuple[float, int]:
    s = VehicleSolver()
    res = s.configure(_model(tol), _spec())
    s.initialize(0.0)
    n = round(T_PASS / H)
    zero = np.zeros((1, res.n_points, 2))
    t, micro = 0.0, 0
    w0 = time.perf_counter()
    for _ in range(n):
        r = s.step(t, H, {"ground_motion": InputSignal(t, H, zero)})
        micro += r.microsteps
        t += H
    return time.perf_counter() - w0, micro


def run_endpoint(H: float, tol: float) -> tuple[float, int]:
    ep = LocalEndpoint(VehicleSolver(), "vehicle")
    ep.hello()
    rep = ep.configure(_model(tol), _spec())
    ep.initialize(0.0)
    n = round(T_PASS / H)
    zero = np.zeros((1, int(rep.result["n_points"]), 2))
    t, micro = 0.0, 0
    w0 = time.perf_counter()
    for k in range(n):
        ep.macro_step = k
        r = ep.step(t, H, {"ground_motion": zero})
        micro += r.stats.microsteps
        t += H
    wall = time.perf_counter() - w0
    ep.finalize()
    return wall, micro


WAYS = {"kernel": run_kernel, "solver": run_solver, "endpoint": run_endpoint}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tolerance", type=float, default=1e-8)
    ap.add_argument("--steps", type=float, nargs="*", default=[1e-3, 1e-4])
    args = ap.parse_args()
    run_kernel(1e-3, args.tolerance)  # compile (or load the numba cache) before timing
    print(f"vehicle 0.7 s rigid-ground pass, 300 km/h, 504 DOF, tolerance {args.tolerance:g} m; "
          f"medians of {args.repeats} runs")
    print(f"{'H':>8} {'way':>9} {'wall s':>8} {'microsteps':>10} {'usteps/s':>9} {'us/step':>8} "
          f"{'x kernel':>8}")
    for H in args.steps:
        base = None
        for name, fn in WAYS.items():
            walls, micros = [], []
            for _ in range(args.repeats):
                w, m = fn(H, args.tolerance)
                walls.append(w)
                micros.append(m)
            wall = statistics.median(walls)
            micro = int(statistics.median(micros))
            if base is None:
                base = wall
            per_step = wall / round(T_PASS / H) * 1e6
            print(f"{H:8.0e} {name:>9} {wall:8.3f} {micro:10d} {micro / wall:9.0f} "
                  f"{per_step:8.1f} {wall / base:8.2f}")


if __name__ == "__main__":
    main()
