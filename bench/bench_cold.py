#!/usr/bin/env python3
"""What the same protocol code costs when it runs once per macro step, not in a loop.

Run by hand (not a test)::

    python bench/bench_cold.py [--samples 600] [--repeats 3]

One request's protocol work, in one process, no sockets: a no-op solver's
step request encoded as the master does, answered by the server runtime
(decode, admission, state machine, ``Solver.step`` bookkeeping, encode) and
its reply decoded as the master does. Timed once per sample, right after
something else has run for a while:

* ``hot``: the same request just before (back to back: what a micro-benchmark
  measures);
* ``python N``: a pure-Python loop of N additions (no system call, no sleep:
  only other code and data going through the CPU);
* ``sleep 1 ms``: ``time.sleep`` (the process blocks; an idle vCPU halts);
* ``spin 1 ms``: busy-waiting on ``perf_counter``, yielding (what
  railcosim.protocol.spin does while a solver computes).

In a co-simulation the protocol code runs between solver steps, i.e. always
"after something else": if the ``python``/``sleep``/``spin`` rows are
slower than ``hot``, per-message Python costs that factor more in a live
run than in a tight loop (caches, branch predictors and TLB refilled; on a
VM also whatever the host ran meanwhile). The factor is a property of the
host: it is why the same code gives different overhead ratios on different
instances of the same VM type (docs/performance.md, "Per-message code runs cold").

Samples are interleaved across the rows (one of each in turn), so a drift of
the machine's speed affects all rows alike; medians per row and their ratio
to ``hot`` are printed, per repeat.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_master_overhead import NoopSolver  # noqa: E402
from railcosim.master.couplings import COUPLING_TYPES  # noqa: E402
from railcosim.protocol.codec import decode_reply, encode_request  # noqa: E402
from railcosim.protocol.runtime import SolverRuntime  # noqa: E402
from railcosim.protocol.variables import variable_shape  # noqa: E402

N_POINTS = 81  # 162 floats of ground motion in the reply, as in bench_master_overhead


class OneRequest:
    """A running no-op server runtime and the master's side of one step request."""

    def __init__(self) -> None:
        ct = COUPLING_TYPES["x-t"]()
        self.runtime = SolverRuntime(NoopSolver(), idle_timeout=math.inf)
        self.rid = 0
        self.session: str | None = None  # the token a 1.3 configure reply gives
        self.t = 0.0
        self.H = 1e-3
        self._call("hello", {"protocol": [1, 0]})
        spec = ct.spec("lower", 0, N_POINTS)
        self._call("configure", {"model": {"n_points": N_POINTS}, "coupling": spec.to_wire()})
        self._call("initialize", {"t0": 0.0})
        self.inputs = {
            v: np.zeros((1, *variable_shape(v, N_POINTS))) for v in ct.inputs("lower")
        }

    def _call(self, op: str, args: dict, arrays: dict | None = None):
        self.rid += 1
        # Received frames are the socket's own bytes: copy, as a socket would.
        frames = [bytes(memoryview(f)) for f in encode_request(self.rid, op, args, arrays,
                                                               session=self.session)]
        out = self.runtime.handle(frames, b"master")
        reply = decode_reply([bytes(memoryview(f)) for f in out.frames])
        if not reply.ok:
            raise RuntimeError(f"{op} failed: {reply.error}")
        if reply.session is not None:
            self.session = reply.session
        return reply

    def step(self) -> None:
        self._call("step", {"t": self.t, "H": self.H, "order": 0}, self.inputs)
        self.t += self.H


def _python(n: int) -> None:
    x = 0
    for k in range(n):
        x += k


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        os.sched_yield()


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=600, help="per row and repeat")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    req = OneRequest()
    req_step = req.step
    rows: dict[str, object] = {
        "hot": req_step,
        "python 1000": lambda: _python(1000),
        "python 10000": lambda: _python(10_000),
        "python 50000": lambda: _python(50_000),
        "sleep 1 ms": lambda: time.sleep(1e-3),
        "spin 1 ms": lambda: _spin(1e-3),
    }
    for _ in range(200):  # warm-up: imports, caches, the layout memo
        req.step()
    pc = time.perf_counter
    print("== one step request's protocol work (encode, runtime.handle, decode), in-process")
    print(f"   {N_POINTS} points; us per request, medians of {args.samples} samples per row")
    print(f"{'before the request':>20s} " + " ".join(f"{'repeat ' + str(r + 1):>16s}"
                                                   for r in range(args.repeats)))
    table: dict[str, list[str]] = {name: [] for name in rows}
    for _ in range(args.repeats):
        times: dict[str, list[float]] = {name: [] for name in rows}
        for _ in range(args.samples):
            for name, before in rows.items():
                before()  # type: ignore[operator]
                t0 = pc()
                req.step()
                times[name].append(pc() - t0)
        hot = statistics.median(times["hot"])
        for name, ts in times.items():
            med = statistics.median(ts)
            table[name].append(f"{med * 1e6:7.1f} ({med / hot:4.2f}x)")
    for name, cells in table.items():
        print(f"{name:>20s} " + " ".join(f"{c:>16s}" for c in cells))


if __name__ == "__main__":
    main(sys.argv[1:])
