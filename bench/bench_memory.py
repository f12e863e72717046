#!/usr/bin/env python3
"""The master's peak memory (RSS) against the length of a run: flat when the steps are
streamed to the results file, growing by the step when they are kept in memory.

Run by hand (not a test)::

    python bench/bench_memory.py [--steps 100000 1000000] [--repeats 3]
                                 [--keep-too 100000] [--sockets]

Each measurement is a fresh process (``--child``), so one run's peak is not another's:
the two-mass oscillator (X-T, Gauss-Seidel, order 1, H = 1 ms) for N macro steps, its
results file written as the commands write it (``keep_record=False``: every step
streamed to the file, :mod:`railcosim.master.record`), or with the steps also kept in
memory (``--keep-too N``: the same run as a master that keeps its record, for
comparison, at the lengths given). The solvers run in the master's process
(:class:`~railcosim.protocol.local.LocalEndpoint`; an oscillator's state is a few
floats, so the RSS is the master's), or as two spawned servers with ``--sockets``
(the process measured is then the master alone; about twice as slow).

Printed per length: the median over the repeats of the peak RSS (``ru_maxrss``), of the
RSS once the run is set up (before its first step), and of their difference per
macro step.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _rss_mb() -> float:
    """The current resident set size, MB (Linux /proc; ru_maxrss elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child(steps: int, keep: bool, sockets: bool) -> dict[str, float]:
    """One run in this process; its figures (MB, s)."""
    import contextlib

    from railcosim.master.config import CosimConfig
    from railcosim.master.cosimulation import Cosimulation
    from railcosim.master.results import ResultsWriter
    from railcosim.oscillator_server.params import OscillatorParams
    from railcosim.oscillator_server.solver import OscillatorSolver
    from railcosim.protocol.local import LocalEndpoint
    from railcosim.railway.oscillator_demo import spawn_oscillators

    model = OscillatorParams().to_mapping()
    cfg = CosimConfig(t_end=steps * 1e-3, H=1e-3, order=1,
                      models={"upper": model, "lower": model})
    setup: dict[str, float] = {}

    class Measured(Cosimulation):
        def _write_solvers(self) -> None:  # set up, the loop next: the baseline
            super()._write_solvers()
            setup["rss"] = _rss_mb()

    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        if sockets:
            eps = stack.enter_context(spawn_oscillators())
        else:
            eps = {r: LocalEndpoint(OscillatorSolver(), r) for r in ("upper", "lower")}
        writer = ResultsWriter(Path(tmp) / "run.h5")
        t0 = time.perf_counter()
        result = Measured(cfg, eps, results=writer, progress=False, keep_record=keep).run()
        wall = time.perf_counter() - t0
    if result.record.n_done != steps:
        raise RuntimeError(f"{result.record.n_done} of {steps} steps done")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"peak": peak, "setup": setup["rss"], "wall": wall}


def measure(steps: int, keep: bool, sockets: bool) -> dict[str, float]:
    argv = [sys.executable, __file__, "--child", str(steps)]
    argv += ["--keep"] if keep else []
    argv += ["--sockets"] if sockets else []
    out = subprocess.run(argv, capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--keep-too", type=int, nargs="*", default=[100_000], metavar="STEPS",
                    help="lengths also measured with every step kept in memory")
    ap.add_argument("--sockets", action="store_true",
                    help="solvers as two spawned servers instead of in the master's process")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--keep", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child, args.keep, args.sockets)))
        return
    where = "two spawned servers" if args.sockets else "in-process solvers"
    print(f"master peak RSS, two-mass oscillator ({where}), medians of {args.repeats}")
    print(f"{'record':>8s} {'steps':>9s} {'peak MB':>9s} {'set-up MB':>10s} "
          f"{'growth B/step':>14s} {'us/step':>8s}")
    plan = [(n, False) for n in args.steps] + [(n, True) for n in args.keep_too]
    for steps, keep in plan:
        runs = [measure(steps, keep, args.sockets) for _ in range(args.repeats)]
        peak = statistics.median(r["peak"] for r in runs)
        setup = statistics.median(r["setup"] for r in runs)
        growth = statistics.median((r["peak"] - r["setup"]) * 2**20 / steps for r in runs)
        us = statistics.median(r["wall"] / steps * 1e6 for r in runs)
        print(f"{'kept' if keep else 'streamed':>8s} {steps:>9d} {peak:>9.1f} {setup:>10.1f} "
              f"{growth:>14.1f} {us:>8.0f}", flush=True)


if __name__ == "__main__":
    main()
