#!/usr/bin/env python3
"""Soil server throughput: the explicit matrix-free microstep against scipy CSR K@u.

Run by hand (not a test)::

    python bench/bench_soil.py [--sizes 50e3,200e3,500e3,2e6] [--repeats 7] [--no-hht]
                               [--threads N]

For each target size a box of 8-node hexahedra (h = 0.3 m, the model's own
absorbing boundary, 3 rigid footprints, 22 receivers) is built and timed:

* explicit: one whole microstep of :class:`ExplicitIntegrator` (update pass,
  rigid surfaces, receivers, matrix-free K*w pass, the Python loop around them),
  median over ``--repeats`` batches of 20 microsteps; reported as DOF*steps/s;
* CSR baseline: scipy ``K @ u`` with the same K (CSR from the same stencil,
  structural zeros dropped), median over the same repeats — one product only,
  so the ratio is conservative (a CSR-based step would also need the updates);
* memory: bytes of the integrator's arrays per DOF and the tracemalloc peak
  of building the model and integrator, per DOF;
* bandwidth: the kernel's state traffic per second (those bytes per DOF, moved once a
  microstep: a lower bound) as a share of a STREAM-like triad run with the same numba
  threads in the same run (target >= 60 %).

Then one HHT-alpha factorisation and solve at ~50k DOF (pardiso when
installed, else SuperLU). Targets: >= 150 M DOF*steps/s at 500k DOF,
>= 10x the CSR baseline, cost per DOF flat across sizes. Other jobs share the
cores: compare the ratios of one run, not absolute figures across runs.

Figures and how to read them: docs/performance.md ("The solvers alone").
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time
import tracemalloc

import numba
import numpy as np
from railcosim.soil_server.explicit import ExplicitIntegrator
from railcosim.soil_server.hht import HHTIntegrator
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.system import SoilSystem

log = logging.getLogger("bench_soil")

H_ELEM = 0.3


def model_for(n_dofs: float, kind: str = "explicit") -> dict:
    """A box of about ``n_dofs`` DOF with proportions 2 : 1 : 1 (x : y : z)."""
    n = (n_dofs / 3.0 / 2.0) ** (1.0 / 3.0)  # nodes along y and z
    half_x = (2.0 * n - 1.0) * H_ELEM / 2.0
    return {
        "mesh": {
            "element_size": H_ELEM,
            "margin_x": max(half_x - 0.75, 0.3),
            "half_width": (n - 1) * H_ELEM,
            "depth": (n - 1) * H_ELEM,
            "memory_limit": 16e9,
        },
        "track": {"n_coupling": 3, "spacing": 0.6},
        "receivers": {"distances": [min(d, (n - 1) * H_ELEM) for d in range(21)]},
        "integrator": {"kind": kind},
    }


class _Force:
    def rigid_force(self, tau: float, out: np.ndarray) -> None:
        out[:] = -1e4


def bench_explicit(n_dofs: float, repeats: int) -> dict:
    tracemalloc.start()
    params = SoilParameters.from_mapping(model_for(n_dofs))
    system = SoilSystem(params)
    n = system.rigid.n
    integ = ExplicitIntegrator(system, params.integrator, np.zeros(n), np.zeros(n))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    dofs = system.mesh.n_dofs
    state = sum(a.nbytes for a in (integ.w, integ.v, integ.Kw, *integ._backup))
    batch = 20
    H = batch * integ.dt
    integ.advance(0.0, H, _Force())  # warm up (and compile on the first size)
    times, cpu = [], []
    t = H
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        integ.advance(t, H, _Force())
        times.append((time.perf_counter() - t0) / batch)
        cpu.append((time.process_time() - c0) / batch)
        t += H
    step = statistics.median(times)
    K = system.stiffness()
    u = np.random.default_rng(0).standard_normal(dofs)
    csr, csr_cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        K @ u
        csr.append(time.perf_counter() - t0)
        csr_cpu.append(time.process_time() - c0)
    csr_t = statistics.median(csr)
    return {
        "step_cpu_s": statistics.median(cpu),
        "csr_cpu_s": statistics.median(csr_cpu),
        "dofs": dofs,
        "step_s": step,
        "csr_s": csr_t,
        "rate": dofs / step,
        "csr_rate": dofs / csr_t,
        "state_B_per_dof": state / dofs,
        "peak_B_per_dof": peak / dofs,
        "nnz_per_row": K.nnz / dofs,
    }


@numba.njit(parallel=True, cache=True)
def _triad(a: np.ndarray, b: np.ndarray, c: np.ndarray, s: float) -> None:
    for i in numba.prange(a.shape[0]):
        a[i] = b[i] + s * c[i]


def bench_triad(n_bytes: float, repeats: int) -> float:
    """A STREAM-like triad a = b + s c with the kernels' numba threads, on arrays of
    ``n_bytes`` in all (at least 256 MB: far beyond the caches); the median bandwidth in
    bytes/s, counting STREAM's 24 B per element (read b, c; write a)."""
    n = max(int(n_bytes / 24), (256 << 20) // 24)
    a, b, c = np.zeros(n), np.ones(n), np.full(n, 2.0)
    _triad(a, b, c, 3.0)  # compile and touch the pages
    times = []
    for _ in range(max(5, repeats)):
        t0 = time.perf_counter()
        _triad(a, b, c, 3.0)
        times.append(time.perf_counter() - t0)
    return 24.0 * n / statistics.median(times)


def bench_hht(n_dofs: float, solves: int) -> dict:
    params = SoilParameters.from_mapping(model_for(n_dofs, "hht"))
    system = SoilSystem(params)
    n = system.rigid.n
    integ = HHTIntegrator(system, params.integrator, np.zeros(n), np.zeros(n))
    t0 = time.perf_counter()
    fac = integ.factor(integ.dt)
    t_fac = time.perf_counter() - t0
    rhs = np.random.default_rng(0).standard_normal(integ.red.n)
    times = []
    for _ in range(solves):
        t0 = time.perf_counter()
        fac.solve(rhs)
        times.append(time.perf_counter() - t0)
    steps = []
    for k in range(solves):
        t0 = time.perf_counter()
        integ.advance(k * integ.dt, integ.dt, _Force())
        steps.append(time.perf_counter() - t0)
    return {
        "dofs": system.mesh.n_dofs,
        "reduced": integ.red.n,
        "factor_s": t_fac,
        "solve_s": statistics.median(times),
        "step_s": statistics.median(steps),
        "solver": fac.name,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50e3,200e3,500e3,2e6")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-hht", action="store_true")
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="numba threads for the explicit kernels (default: all cores)",
    )
    args = ap.parse_args()
    if args.threads is not None:
        numba.set_num_threads(args.threads)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    log.info(
        "load average at start: %.2f (2 cores; other jobs inflate every figure); %d numba threads",
        os.getloadavg()[0],
        numba.get_num_threads(),
    )
    rows = [bench_explicit(float(s), args.repeats) for s in args.sizes.split(",")]
    log.info(
        "%10s %11s %14s %11s %14s %7s %9s %9s %8s",
        "DOF",
        "step [ms]",
        "DOF*steps/s",
        "CSR [ms]",
        "CSR DOF/s",
        "ratio",
        "ns/DOF",
        "state B",
        "peak B",
    )
    for r in rows:
        log.info(
            "%10d %11.3f %14.3e %11.3f %14.3e %7.1f %9.2f %9.1f %8.1f",
            r["dofs"],
            1e3 * r["step_s"],
            r["rate"],
            1e3 * r["csr_s"],
            r["csr_rate"],
            r["csr_s"] / r["step_s"],
            1e9 * r["step_s"] / r["dofs"],
            r["state_B_per_dof"],
            r["peak_B_per_dof"],
        )
    # Memory bandwidth: the kernel's state traffic (its arrays' bytes per DOF, read or
    # written once a microstep: a lower bound on what it moves) against a triad of the
    # same threads measured in this run, per size.
    log.info("%10s %14s %14s %12s", "DOF", "kernel GB/s", "triad GB/s", "of triad")
    for r in rows:
        triad = bench_triad(r["state_B_per_dof"] * r["dofs"], args.repeats)
        moved = r["state_B_per_dof"] * r["dofs"] / r["step_s"]
        r["kernel_bw"], r["triad_bw"] = moved, triad
        log.info("%10d %14.2f %14.2f %11.0f%%", r["dofs"], moved / 1e9, triad / 1e9,
                 100.0 * moved / triad)
    # CPU seconds are less sensitive to other jobs than wall time: the step's CPU time
    # summed over its threads, and the rate it implies with every thread on its own core.
    nt = numba.get_num_threads()
    log.info(
        "%10s %13s %22s %13s %9s",
        "DOF",
        "step CPU [ms]",
        f"DOF*steps/s ({nt} cores)",
        "CSR CPU [ms]",
        "CPU ratio",
    )
    for r in rows:
        log.info(
            "%10d %13.3f %22.3e %13.3f %9.1f",
            r["dofs"],
            1e3 * r["step_cpu_s"],
            r["dofs"] * nt / r["step_cpu_s"],
            1e3 * r["csr_cpu_s"],
            nt * r["csr_cpu_s"] / r["step_cpu_s"],
        )
    if not args.no_hht:
        h = bench_hht(50e3, 5)
        log.info(
            "HHT-alpha at %d DOF (%d reduced), %s: factorisation %.2f s, solve %.1f ms, "
            "microstep %.1f ms",
            h["dofs"],
            h["reduced"],
            h["solver"],
            h["factor_s"],
            1e3 * h["solve_s"],
            1e3 * h["step_s"],
        )

    log.info("load average at end: %.2f", os.getloadavg()[0])


if __name__ == "__main__":
    main()
