#!/usr/bin/env python3
"""Wall time of the paper's case, end to end: ``railcosim run scenarios/paper.toml``.

Run by hand (not a test)::

    python bench/bench_paper.py [--scenario scenarios/paper.toml] [--soil medium]
                                [--macro-steps 1e-3,1e-4] [--repeats 3] [--repeats-fine 1]
                                [--coupling x-t] [--scheme gauss-seidel] [--no-baseline]

Each run is what ``railcosim run`` does (:func:`railcosim.railway.runs.execute_run`):
both servers spawned as subprocesses on loopback ports, the paper's model
(101 sleepers, 300 km/h, the 524k-DOF half soil, explicit soil integrator),
Gauss-Seidel X-T with the instability alarm, the HDF5 results file. Printed per
macro step H, medians over the repeats:

* end to end: from spawning the servers to their exit (what a user waits for,
  summary excluded);
* run: the co-simulation itself (:class:`Cosimulation.run`), split as in the run
  summary (:mod:`railcosim.railway.run_report`): set-up (hello, configure — the soil's
  assembly — initialize, finalize), vehicle solver, soil solver, and
  communication + master (the loop's wall time minus the solvers' critical path);
* baseline, measured in the same invocation: the soil solver alone over the same
  pass (in-process, zero ballast force: the same microsteps), and the ratio of the
  co-simulation's loop time to it — what the coupling costs on top of the soil.

Targets: <= 60 s at H = 1e-3 s and <= 120 s at H = 1e-4 s on the
project's 2 cores. Other jobs may share the cores: the load average is printed,
and the ratio against the same-run baseline is the robust figure. The H = 1e-4 s
case is long; ``--repeats-fine`` (default 1) runs it fewer times.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from railcosim.railway.results_reader import read_results  # noqa: E402
from railcosim.railway.run_report import WallSplit  # noqa: E402
from railcosim.railway.runs import execute_run  # noqa: E402
from railcosim.railway.scenario import Scenario, load_scenario  # noqa: E402

log = logging.getLogger("bench_paper")


def soil_endpoint(sc: Scenario) -> tuple[Any, dict[str, np.ndarray]]:
    """The scenario's soil in-process (LocalEndpoint), initialized; and a zero input."""
    from railcosim.protocol.local import LocalEndpoint
    from railcosim.protocol.solver import CouplingSpec
    from railcosim.soil_server.solver import SoilSolver

    cfg = sc.cosim_config()
    ep = LocalEndpoint(SoilSolver(), "soil")
    ep.hello()
    rep = ep.configure(dict(cfg.models["lower"]),
                       CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",), 0,
                                    None))
    n = int(rep.result["n_points"])
    ep.initialize(cfg.t0)
    return ep, {"ballast_force": np.zeros((1, n))}


def soil_alone(sc: Scenario) -> float:
    """Seconds for the soil solver alone over the run's macro steps (zero input)."""
    cfg = sc.cosim_config()
    ep, zero = soil_endpoint(sc)
    w0 = time.perf_counter()
    for k in range(cfg.n_steps):
        ep.step(cfg.time(k), cfg.H, zero)
    wall = time.perf_counter() - w0
    ep.finalize()
    return wall


def one_run(sc: Scenario, out: Path) -> tuple[float, WallSplit]:
    w0 = time.perf_counter()
    execute_run(sc, out, progress=False)
    end_to_end = time.perf_counter() - w0
    res = read_results(out)
    if res.status != "completed":
        raise RuntimeError(f"{out}: {res.status}")
    return end_to_end, WallSplit.of(res)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper.toml")
    ap.add_argument("--soil", default="medium")
    ap.add_argument("--coupling", default="x-t")
    ap.add_argument("--scheme", default="gauss-seidel")
    ap.add_argument("--macro-steps", default="1e-3,1e-4")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--repeats-fine", type=int, default=1,
                    help="repeats for H < 1e-3 s (long runs)")
    ap.add_argument("--no-baseline", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    base = load_scenario(args.scenario)
    print(f"scenario {args.scenario.name}: {args.scheme} {args.coupling}, {args.soil} soil, "
          f"{base.soil_dofs} soil DOF, t_end {base.run.t_end} s; {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    targets = {1e-3: 60.0, 1e-4: 120.0}
    with tempfile.TemporaryDirectory(prefix="bench-paper-") as tmp:
        for H in (float(h) for h in args.macro_steps.split(",")):
            sc = base.with_overrides(coupling=args.coupling, scheme=args.scheme, macro_step=H,
                                     soil=args.soil)
            reps = args.repeats if H >= 1e-3 else args.repeats_fine
            runs = [one_run(sc, Path(tmp) / f"run-{H:g}-{i}.h5") for i in range(reps)]
            e2e = statistics.median(r[0] for r in runs)
            split = {k: statistics.median(getattr(r[1], k) for r in runs)
                     for k in ("total", "setup", "vehicle", "soil", "communication")}
            loop = split["total"] - split["setup"]
            target = targets.get(H)
            verdict = "" if target is None else (
                f"  target <= {target:g} s: {'met' if e2e <= target else 'NOT met'}")
            print(f"H = {H:g} s, {sc.run.n_steps} macro steps, median of {reps}:")
            print(f"  end to end {e2e:7.1f} s{verdict}")
            print(f"  run        {split['total']:7.1f} s = set-up {split['setup']:.1f} + vehicle "
                  f"{split['vehicle']:.1f} + soil {split['soil']:.1f} + communication/master "
                  f"{split['communication']:.1f} s")
            if not args.no_baseline:
                alone = soil_alone(sc)
                print(f"  baseline: soil alone {alone:7.1f} s; co-simulation loop / soil alone "
                      f"= {loop / alone:.2f}")
            print(f"  load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
