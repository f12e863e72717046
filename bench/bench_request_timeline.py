#!/usr/bin/env python3
"""Where one step request's time goes in a live co-simulation: a timeline per request.

Run by hand (not a test)::

    python bench/bench_request_timeline.py [--scheme gauss-seidel|jacobi] [--steps 2000]
    python bench/bench_request_timeline.py --scenario scenarios/paper.toml [run options]

Default: two no-op solver servers (bench_master_overhead's, separate
processes, loopback), coupled X-T with ZOH by the real master with its
default spin-then-block wait, 81 points (162 floats each way). With
``--scenario``: the project's vehicle and soil servers, timed the same way,
and ``railcosim run SCENARIO --vehicle ... --soil ...`` against them (any
further arguments go to ``railcosim run``); the solver's own step time
(``Solver.step``'s wall time, as reported) is then split off the server's
handle. Both ends take
``time.perf_counter`` timestamps (CLOCK_MONOTONIC: comparable across the
processes of one machine):

* master: before encoding a step request and after sending it; when its
  reply is noticed and after it is decoded (a SolverClient subclass);
* server: when a request is handed to the runtime, after the runtime has
  answered it (decode, admission, state machine, Solver.step, encode), after
  the reply is sent (a SolverServer whose runtime and socket are wrapped).

Printed per server, medians over the run (warm-up excluded):

    client encode+send    master: encode_request + send_frames
    transit to server     sent -> server starts handling (wake-up included)
    server handle         SolverRuntime.handle, of which decode_request, the solver's
                          reported step wall time, and encode_reply
    server send           reply bookkeeping + send_frames
    transit to client     sent -> master starts reading it (its spin included)
    client decode         recv_frames + decode_reply + bookkeeping

The Python rows are what railcosim costs per request; compare them with the
same code in a hot loop (bench/bench_cold.py) to see the cost of running once
per macro step (docs/performance.md, "Per-message code runs cold").
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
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

from railcosim.protocol.client import SolverClient, Timeouts  # noqa: E402
from railcosim.protocol.errors import CosimError  # noqa: E402
from railcosim.protocol.runtime import SolverRuntime  # noqa: E402
from railcosim.protocol.server import SolverServer  # noqa: E402

pc = time.perf_counter
WARM_UP = 100  # requests left out of the medians


# ---- server side ---------------------------------------------------------------------


class _TimedRuntime(SolverRuntime):
    # One entry per request: handle in, handle out, sent, decode time, encode time.
    log: ClassVar[list[list[float]]] = []
    codec_times: ClassVar[list[float]] = [0.0, 0.0]  # this request's decode, encode

    def handle(self, frames, peer):  # type: ignore[no-untyped-def]
        self.codec_times[:] = [0.0, 0.0]
        t0 = pc()
        out = super().handle(frames, peer)
        self.log.append([t0, pc(), 0.0, *self.codec_times])
        return out


def _time_codec() -> None:
    """Time the runtime's request decode and reply encode (the names it imported)."""
    import railcosim.protocol.runtime

    def timed(fn, slot):  # type: ignore[no-untyped-def]
        def wrapper(*a, **kw):  # type: ignore[no-untyped-def]
            t0 = pc()
            try:
                return fn(*a, **kw)
            finally:
                _TimedRuntime.codec_times[slot] += pc() - t0

        return wrapper

    railcosim.protocol.runtime.decode_request = timed(railcosim.protocol.runtime.decode_request, 0)  # type: ignore[assignment]
    railcosim.protocol.runtime.encode_reply = timed(railcosim.protocol.runtime.encode_reply, 1)  # type: ignore[assignment]


class _TimedServer(SolverServer):
    runtime_class = _TimedRuntime


def _time_sends() -> None:
    """Time the server's reply sends (railcosim.protocol.server sends through send_frames)."""
    import railcosim.protocol.server

    send = railcosim.protocol.server.send_frames

    def timed_send(*a, **kw):  # type: ignore[no-untyped-def]
        send(*a, **kw)
        _TimedRuntime.log[-1][2] = pc()

    railcosim.protocol.server.send_frames = timed_send  # type: ignore[assignment]


def _solver(kind: str):  # type: ignore[no-untyped-def]
    if kind == "vehicle":
        from railcosim.vehicle_server.solver import VehicleSolver

        return VehicleSolver()
    if kind == "soil":
        from railcosim.soil_server.solver import SoilSolver

        return SoilSolver()
    from bench_master_overhead import NoopSolver

    return NoopSolver()


def serve(kind: str, out: str) -> None:
    solver = _solver(kind)
    step = solver.step
    walls: list[float] = []

    def timed_step(*a, **kw):  # type: ignore[no-untyped-def]
        res = step(*a, **kw)
        walls.append(float(res.stats.get("wall_time", 0.0)))
        return res

    solver.step = timed_step  # type: ignore[method-assign]
    _time_sends()
    _time_codec()
    server = _TimedServer(solver, "tcp://127.0.0.1:*", allow_remote_shutdown=True)
    signal.signal(signal.SIGTERM, lambda *_: server.close())  # stop, and save the logs
    Path(out + ".tmp").write_text(server.endpoint)
    os.replace(out + ".tmp", out + ".ep")
    try:
        server.serve_forever()
    finally:
        np.save(out + ".npy", np.array(_TimedRuntime.log))
        np.save(out + ".walls.npy", np.array(walls))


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
    "  of which decode",
    "  of which Solver.step",
    "  of which encode",
    "server send",
    "transit to client",
    "client decode",
)


def _start(kind: str, base: str, stack: contextlib.ExitStack) -> str:
    proc = subprocess.Popen([sys.executable, str(HERE), "serve", kind, base])

    def stop() -> None:
        try:
            proc.wait(5)  # asked to shut down: it exits and saves its logs
        except subprocess.TimeoutExpired:
            proc.terminate()  # still owned by a session (a run that stopped early)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()

    stack.callback(stop)
    ep = Path(base + ".ep")
    deadline = time.monotonic() + 120
    while not ep.exists():
        if time.monotonic() > deadline or proc.poll() is not None:
            raise SystemExit(f"{kind} server did not start")
        time.sleep(0.02)
    return ep.read_text()


def _report(title: str, clients: dict[str, _TimedClient], tmp: str) -> None:
    print(title)
    print(f"{'us per request (medians)':>26s} " + " ".join(f"{r:>8s}" for r in clients))
    cols = []
    for role, c in clients.items():
        # The server logged the same requests in the same order (shutdown's reply
        # included); keep the step requests.
        srv = np.load(Path(tmp) / f"{role}.npy")
        walls = np.load(Path(tmp) / f"{role}.walls.npy")
        n = min(len(c.sends), len(c.replies), len(srv))
        steps = np.array([op == "step" for op, _, _ in c.sends[:n]])
        sent = np.array([[a, b] for _, a, b in c.sends[:n]])[steps]
        got = np.array(c.replies[:n])[steps]
        s = srv[:n][steps]
        k = min(len(s), len(walls))
        parts = [sent[:, 1] - sent[:, 0], s[:, 0] - sent[:, 1], s[:, 1] - s[:, 0], s[:, 3],
                 walls[:k], s[:, 4], s[:, 2] - s[:, 1], got[:, 0] - s[:, 2],
                 got[:, 1] - got[:, 0]]
        cols.append([float(np.median(p[WARM_UP:])) * 1e6 for p in parts])
    for i, row in enumerate(ROWS):
        print(f"{row:>26s} " + " ".join(f"{col[i]:8.1f}" for col in cols))


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scheme", choices=["gauss-seidel", "jacobi"], default="gauss-seidel")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--scenario", help="run this scenario on the project's servers")
    ap.add_argument("--spin-wait", type=float, default=2e-3, metavar="S",
                    help="no-op servers: the master's spin budget (0: block) [2e-3]; with "
                    "--scenario give railcosim run's own --spin-wait after the scenario")
    args, rest = ap.parse_known_args(argv)

    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        if args.scenario:
            import railcosim.protocol.client
            from railcosim.railway.cli import main as railcosim

            eps = {r: _start(k, str(Path(tmp) / r), stack)
                   for r, k in (("upper", "vehicle"), ("lower", "soil"))}
            clients: dict[str, _TimedClient] = {}

            class _RunClient(_TimedClient):
                def __init__(self, endpoint, name, **kw):  # type: ignore[no-untyped-def]
                    super().__init__(endpoint, name, **kw)
                    clients["upper" if endpoint == eps["upper"] else "lower"] = self

            # The run command builds its clients itself: hand it timed ones (a subclass,
            # so the module's isinstance tests still hold).
            railcosim.protocol.client.SolverClient = _RunClient  # type: ignore[misc]
            cmd = ["run", args.scenario, "--vehicle", eps["upper"], "--soil", eps["lower"],
                   "--scheme", args.scheme, *rest]
            try:
                railcosim(cmd, standalone_mode=False)
            finally:
                for ep in eps.values():  # the run finalized them; they exit and save logs
                    with contextlib.suppress(CosimError):
                        _TimedClient(ep, "bench", timeouts=Timeouts(default=5)).shutdown()
            stack.close()
            _report(f"== {args.scenario}, {args.scheme}, project servers", clients, tmp)
            return
        from bench_master_overhead import master_steps

        procs = {r: _start("noop", str(Path(tmp) / r), stack) for r in ("upper", "lower")}
        noop = {role: _TimedClient(ep, role) for role, ep in procs.items()}
        walls = master_steps(noop, 81, args.scheme, args.steps, spin_budget=args.spin_wait)
        for c in noop.values():
            c.shutdown()
        stack.close()
        _report(f"== {args.scheme}, no-op servers, 162 floats each way, {args.steps} macro "
                f"steps, spin_wait {args.spin_wait:g} s; master macro step: median "
                f"{np.median(walls) * 1e6:.1f} us", noop, tmp)


if __name__ == "__main__":
    if sys.argv[1:2] == ["serve"]:
        serve(sys.argv[2], sys.argv[3])
    else:
        main(sys.argv[1:])
