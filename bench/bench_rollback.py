#!/usr/bin/env python3
"""Cost of the soil's save / restore (what every iterated macro step pays), at paper scale.

Run by hand (not a test)::

    python bench/bench_rollback.py [--scenario scenarios/paper.toml] [--soil medium]
                                   [--steps 40]

The scenario's soil (paper.toml: 524,349 DOF, explicit integrator) in-process;
after each macro step, interleaved so that both see the same machine:

* save, fresh: ``Solver.save()`` allocating new arrays (what a first save of a
  tag costs, and what every save cost before the runtime handed the replaced
  state back);
* save, reusing: ``Solver.save(reuse=old)``, copying into the buffers of the
  state the tag held (what the runtime does when a tag is saved again: every
  iterated macro step reuses the one tag "coupling-iteration");
* restore.

Printed: medians over the steps (first 5 dropped), the per-step ratio
fresh / reusing with its quartiles, and the macro step's own time for scale.
An iterated step of p passes costs one save and p - 1 restores on top of p
steps.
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

from bench_paper import soil_endpoint  # noqa: E402
from railcosim.railway.scenario import load_scenario  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper.toml")
    ap.add_argument("--soil", default="medium")
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args()
    sc = load_scenario(args.scenario).with_overrides(soil=args.soil)
    cfg = sc.cosim_config()
    ep, force = soil_endpoint(sc)
    solver = ep.runtime.solver
    fresh, reusing, restore, step = [], [], [], []
    state = solver.save()
    for k in range(args.steps):
        t0 = time.perf_counter()
        ep.step(cfg.time(k), cfg.H, force)
        t1 = time.perf_counter()
        tmp = solver.save()
        t2 = time.perf_counter()
        state = solver.save(reuse=state)
        t3 = time.perf_counter()
        solver.restore(tmp)
        t4 = time.perf_counter()
        del tmp
        step.append(t1 - t0)
        fresh.append(t2 - t1)
        reusing.append(t3 - t2)
        restore.append(t4 - t3)
    drop = slice(5, None)
    ratios = [a / b for a, b in zip(fresh[drop], reusing[drop], strict=True)]
    q1, q3 = np.percentile(ratios, [25, 75])

    def ms(xs: list[float]) -> str:
        return f"{statistics.median(xs[drop]) * 1e3:7.2f} ms"

    print(f"{sc.name}: {args.soil} soil, {sc.soil_dofs} DOF, H = {cfg.H} s, "
          f"{len(ratios)} macro steps")
    print(f"  macro step       {ms(step)}")
    print(f"  save, fresh      {ms(fresh)}")
    print(f"  save, reusing    {ms(reusing)}   fresh / reusing = "
          f"{statistics.median(ratios):.2f} (quartiles {q1:.2f}-{q3:.2f})")
    print(f"  restore          {ms(restore)}")
    ep.finalize()


if __name__ == "__main__":
    main()
