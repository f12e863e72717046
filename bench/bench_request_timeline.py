#!/usr/bin/env python3
"""Where one step request's time goes in a live co-simulation: a timeline per request.

Run by hand (not a test)::

    python bench/bench_request_timeline.py [--scheme gauss-seidel|jacobi] [--steps 2000]

Two no-op solver servers (bench_master_overhead's, separate processes,
loopback), coupled X-T with ZOH by the real master with its default
spin-then-block wait, 81 points (162 floats each way). Both ends take
``time.perf_counter`` timestamps (CLOCK_MONOTONIC: comparable across the
processes of one machine):

* master: before encoding a step request and after sending it; when its
  reply is noticed and after it is decoded (a SolverClient subclass);
* server: when a request is handed to the runtime, after the runtime has
  answered it (decode, admission, state machine, Solver.step, encode), after
  the reply is sent (a SolverServer whose runtime and socket are wrapped).

Printed per server, medians over the run (warm-up excluded):

    client encode+send    master: encode_request + send_multipart
    transit to server     sent -> server starts handling (wake-up included)
    server handle         SolverRuntime.handle
    server send           reply bookkeeping + send_multipart
    transit to client     sent -> master starts reading it (its spin included)
    client decode         recv_multipart + decode_reply + bookkeeping

The Python rows are what railcosim costs per request; compare them with the
same code in a hot loop (bench/bench_cold.py) to see the cost of running once
per macro step (docs/performance.md §7).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import ClassVar

import numpy as np

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE.parent))

from protocol.client import SolverClient  # noqa: E402
from protocol.runtime import SolverRuntime  # noqa: E402
from protocol.server import SolverServer  # noqa: E402

pc = time.perf_counter
WARM_UP = 100  # requests left out of the medians


# ---- server side ---------------------------------------------------------------------


class _TimedRuntime(SolverRuntime):
    log: ClassVar[list[list[float]]] = []  # one entry per request: handle in, out, sent

    def handle(self, frames, peer):  # type: ignore[no-untyped-def]
        t0 = pc()
        out = super().handle(frames, peer)
        self.log.append([t0, pc(), 0.0])
        return out


class _TimedServer(SolverServer):
    runtime_class = _TimedRuntime

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        send = self._socket.send_multipart

        def timed_send(*a, **kw):  # type: ignore[no-untyped-def]
            send(*a, **kw)
            _TimedRuntime.log[-1][2] = pc()

        self._socket.send_multipart = timed_send  # type: ignore[method-assign]


def serve(out: str) -> None:
    from bench_master_overhead import NoopSolver

    server = _TimedServer(NoopSolver(), "tcp://127.0.0.1:*")
    Path(out + ".tmp").write_text(server.endpoint)
    os.replace(out + ".tmp", out + ".ep")
    try:
        server.serve_forever()
    finally:
        np.save(out + ".npy", np.array(_TimedRuntime.log))


# ---- master side ---------------------------------------------------------------------


class _TimedClient(SolverClient):
    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        # Every request and every reply, in order: one server answers one client's
        # requests in order and one reply each (no pipelining in an explicit run).
        self.sends: list[tuple[str, float, float]] = []
        self.replies: list[tuple[float, float]] = []

    def send(self, op, args, arrays):  # type: ignore[no-untyped-def]
        t0 = pc()
        rid = super().send(op, args, arrays)
        self.sends.append((op, t0, pc()))
        return rid

    def _on_reply(self) -> None:
        t0 = pc()
        super()._on_reply()
        self.replies.append((t0, pc()))


ROWS = (
    "client encode+send",
    "transit to server",
    "server handle",
    "server send",
    "transit to client",
    "client decode",
)


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scheme", choices=["gauss-seidel", "jacobi"], default="gauss-seidel")
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    from bench_master_overhead import master_steps

    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        procs, clients = {}, {}
        for role in ("upper", "lower"):
            base = str(Path(tmp) / role)
            procs[role] = subprocess.Popen([sys.executable, str(HERE), "serve", base])
            stack.callback(procs[role].kill)
        for role in procs:
            ep = Path(tmp) / f"{role}.ep"
            deadline = time.monotonic() + 60
            while not ep.exists():
                if time.monotonic() > deadline:
                    raise SystemExit(f"server {role} did not start")
                time.sleep(0.02)
            clients[role] = _TimedClient(ep.read_text(), role)
        walls = master_steps(clients, 81, args.scheme, args.steps, spin_budget=2e-3)
        for c in clients.values():
            c.shutdown()
        for p in procs.values():
            p.wait(30)
        print(f"== {args.scheme}, no-op servers, 162 floats each way, {args.steps} macro steps")
        print(f"   master macro step: median {np.median(walls) * 1e6:.1f} us")
        print(f"{'us per request (medians)':>26s} " + " ".join(f"{r:>8s}" for r in clients))
        cols = []
        for role, c in clients.items():
            # The server logged the same requests in the same order (shutdown's reply
            # included); keep the step requests.
            srv = np.load(Path(tmp) / f"{role}.npy")
            n = min(len(c.sends), len(c.replies), len(srv))
            steps = np.array([op == "step" for op, _, _ in c.sends[:n]])
            sent = np.array([[a, b] for _, a, b in c.sends[:n]])[steps]
            got = np.array(c.replies[:n])[steps]
            s = srv[:n][steps]
            parts = [sent[:, 1] - sent[:, 0], s[:, 0] - sent[:, 1], s[:, 1] - s[:, 0],
                     s[:, 2] - s[:, 1], got[:, 0] - s[:, 2], got[:, 1] - got[:, 0]]
            cols.append([float(np.median(p[WARM_UP:])) * 1e6 for p in parts])
        for i, row in enumerate(ROWS):
            print(f"{row:>26s} " + " ".join(f"{col[i]:8.1f}" for col in cols))


if __name__ == "__main__":
    if sys.argv[1:2] == ["serve"]:
        serve(sys.argv[2])
    else:
        main(sys.argv[1:])
