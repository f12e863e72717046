#!/usr/bin/env python3
"""Per-macro-step overhead of the master, against a raw DEALER/ROUTER round trip and mosaik.

Run by hand (not a test)::

    pip install -e '.[bench]'            # mosaik, only for part 2
    python bench/bench_master_overhead.py [--steps 2000] [--repeats 5]

Part 1 - master overhead. Two no-op solver servers (separate processes,
loopback) that answer a step with preallocated outputs, coupled X-T with
ZOH. Measured per macro step: the master's whole step (extrapolation, send,
wait, reply decode/validation, history, energy monitor, record; no results
file, and once with it) against, in the same run, a raw DEALER/ROUTER
exchange carrying the same frames to two raw echo processes in the same
pattern (Jacobi: send both, then receive both; Gauss-Seidel: one round
trip after the other), sent with the same primitive as railcosim's client and
server (railcosim.protocol.transport send_frames and recv_frames: pyzmq's backend calls without the
multipart wrappers), so the ratio does not credit railcosim with them.
Payload: ground_motion of n points = 2n floats, so n = 81 gives the paper's
162 floats and n = 50000 gives 1e5 floats.
Target: master <= 3x raw.

Both sides are measured with two ways of waiting for a reply: blocking
(``poll`` with a timeout; ``spin_wait = 0``) and railcosim's default
spin-then-block (:mod:`railcosim.protocol.spin`: poll without waiting, yielding the
CPU, for up to the spin budget, then block), the raw client waiting the
same way; ratios compare like with like. On a VM whose idle vCPUs halt,
the spin is worth several hundred microseconds per exchange
(bench/bench_wakeup.py).

Part 2 - the two-mass oscillator benchmark, ZOH, X-T, Gauss-Seidel and
Jacobi, through railcosim (two oscillator servers; spin-then-block and, for
comparison, blocking) and through mosaik 3 (the same OscillatorSolver
physics wrapped as two mosaik simulators started as separate processes;
Gauss-Seidel: mass 2's motion time-shifted; Jacobi: both links
time-shifted, so mosaik steps both simulators at once). Both compute the same numbers
(checked). Both are timed over the stepping loop only (railcosim: the sum of
the macro steps' wall times; mosaik: ``world.run``; start-up, handshakes and
finalize excluded on both sides). The overhead per step is that time minus the
physics (the two solvers' ``Solver.step`` times, measured in both
implementations, summed: Gauss-Seidel runs them one after the other).
Reported: time per step, physics per step, overhead per step and the overhead
ratio. Target: mosaik's overhead >= 10x railcosim's. Also, as a floor, the raw
DEALER/ROUTER exchange of the same frames in the same pattern (no physics, no
codec, no master: the row "raw ZeroMQ (floor)"): mosaik's overhead divided by
it is the largest ratio any master exchanging over ZeroMQ could show on the
machine, whatever it does in between.

A breakdown without sockets follows part 1: the master alone (endpoints
that answer at once) and the master plus the protocol's codec and runtime
in-process (LocalEndpoint + no-op solver), so the remainder of part 1 is
the sockets and the server loop.

Part 1 alternates short blocks of raw and master steps (4 x ``--repeats``
pairs of ``--steps``/4 steps each): the ratio is the median of the per-pair
ratios, with its quartiles, so a drift of the machine's speed over minutes
(large on the shared VM this was written on) compares neighbours in time.
Part 2: medians over ``--repeats`` runs of the per-run mean (and, for
railcosim, the per-step median within a run).
"""

from __future__ import annotations

import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from railcosim.protocol.solver import (  # noqa: E402
    Capabilities,
    ConfigureResult,
    OutputInfo,
    Solver,
    StepResult,
)
from railcosim.protocol.transport import recv_frames, send_frames  # noqa: E402
from railcosim.protocol.variables import VARIABLES, variable_shape  # noqa: E402

HERE = Path(__file__).resolve()


# ---- the no-op solver ----------------------------------------------------------------


class NoopSolver(Solver):
    """Answers every step with preallocated zero outputs (never mutated: rule 8)."""

    CAPABILITIES = Capabilities(
        name="noop", version="0", coupling={"x-t": ("upper", "lower"), "x-x": ("upper", "lower")}
    )

    def _configure_impl(self, model, coupling):
        n = int(model.get("n_points", 81))
        self._out = {v: np.zeros(variable_shape(v, n)) for v in coupling.outputs}
        return ConfigureResult(
            n_points=n,
            outputs={v: OutputInfo(variable_shape(v, n), VARIABLES[v].unit) for v in self._out},
        )

    def _initialize_impl(self, t0):
        return dict(self._out)

    def _step_impl(self, t, H, inputs):
        return StepResult(outputs=dict(self._out))


def serve_noop(argv: list[str]) -> None:
    from railcosim.protocol.serve_cli import make_serve_command

    make_serve_command("noop", NoopSolver, "no-op solver (bench)")(argv, standalone_mode=True)


# ---- the raw ROUTER echo ---------------------------------------------------------------


def serve_raw(argv: list[str]) -> None:
    """ROUTER that answers every request with fixed frames: argv = ENDPOINT_FILE NBYTES..."""
    ready, sizes = argv[0], [int(x) for x in argv[1:]]
    ctx = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.linger = 0
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    header = b"\x80" * 120  # about a reply header's size
    frames = [np.zeros(s // 8) for s in sizes]
    Path(ready).write_text(f"tcp://127.0.0.1:{port}")
    while True:
        msg = recv_frames(sock)
        if len(msg) == 2:  # [identity, b"stop"]
            break
        send_frames(sock, [msg[0], b"", header, *frames])


@contextlib.contextmanager
def spawn(argv: list[str], *, raw: bool = False):
    """A bench server subprocess; yields its endpoint; killed at exit."""
    from railcosim.protocol.testing import spawn_server

    if not raw:
        with spawn_server(argv, timeout=60) as (ep, _):
            yield ep
        return
    with tempfile.TemporaryDirectory() as tmp:
        ready = Path(tmp) / "ep"
        proc = subprocess.Popen([*argv[:3], str(ready), *argv[3:]])
        try:
            while not ready.exists():
                time.sleep(0.01)
            time.sleep(0.05)
            yield ready.read_text()
        finally:
            proc.kill()
            proc.wait()


def raw_steps(endpoints, request_sizes, scheme, steps, spin_budget=0.0):
    """Per-step wall times of the raw exchange (same frames, same pattern).

    ``spin_budget`` > 0: wait for replies as a railcosim client does
    (railcosim.protocol.spin: poll without waiting, yielding, for up to the budget, then block).
    """
    from railcosim.protocol.spin import spin

    ctx = zmq.Context.instance()
    socks = []
    for ep in endpoints:
        s = ctx.socket(zmq.DEALER)
        s.linger = 0
        s.connect(ep)
        socks.append(s)
    far = time.monotonic() + 3600

    def wait_for(group):  # then a blocking receive of each
        if spin_budget > 0:
            spin(lambda: all(g.poll(0) for g in group), lambda: None, spin_budget, far)
        for g in group:
            recv_frames(g)

    header = b"\x80" * 120
    payloads = [np.ones(n // 8) for n in request_sizes]
    times = []
    for i in range(steps + 50):
        t0 = time.perf_counter()
        if scheme == "jacobi":
            for s, p in zip(socks, payloads, strict=True):
                send_frames(s, [b"", header, p])
            wait_for(socks)
        else:
            for s, p in zip(socks, payloads, strict=True):
                send_frames(s, [b"", header, p])
                wait_for([s])
        if i >= 50:  # warm-up excluded
            times.append(time.perf_counter() - t0)
    for s in socks:
        s.close()
    return np.array(times)


def master_steps(endpoints, n_points, scheme, steps, results_path=None, spin_budget=None):
    from railcosim.master.config import CosimConfig
    from railcosim.master.cosimulation import Cosimulation
    from railcosim.master.results import ResultsWriter
    from railcosim.protocol.spin import LatencyEstimate, SpinWait

    if spin_budget is not None:
        for ep in endpoints.values():
            ep.latency = LatencyEstimate(SpinWait(spin_budget))

    model = {"n_points": n_points}
    cfg = CosimConfig(
        t_end=steps * 1e-3,
        H=1e-3,
        coupling="x-t",
        scheme=scheme,
        order=0,
        models={"upper": model, "lower": model},
    )
    writer = ResultsWriter(results_path) if results_path else None
    res = Cosimulation(cfg, endpoints, results=writer, progress=False).run()
    return np.array([s.master_wall_time for s in res.record.steps[50:]])


def part1(steps: int, repeats: int) -> None:
    from railcosim.master.couplings import COUPLING_TYPES
    from railcosim.protocol.client import SolverClient
    from railcosim.protocol.spin import DEFAULT_SPIN_BUDGET

    ct = COUPLING_TYPES["x-t"]()
    spin = DEFAULT_SPIN_BUDGET
    print("== part 1: master per-step time vs raw DEALER/ROUTER (same frames, same pattern)")
    print(f"   wait: 'block' = poll with a timeout (spin_wait = 0); 'spin' = railcosim's "
          f"default spin-then-block, budget {spin * 1e3:g} ms (raw client waits the same way)")
    print(
        f"{'payload':>14s} {'scheme':>13s} {'wait':>6s} {'raw us':>9s} {'master us':>10s} "
        f"{'ratio':>6s} {'+results us':>12s}"
    )
    for n_points, label in ((81, "162 floats"), (50000, "1e5 floats")):
        n_steps = steps if n_points < 1000 else max(200, steps // 10)
        size = {
            r: 8 * sum(int(np.prod(variable_shape(v, n_points))) for v in ct.inputs(r))
            for r in ("upper", "lower")
        }
        out = {
            r: [8 * int(np.prod(variable_shape(v, n_points))) for v in ct.outputs(r)]
            for r in ("upper", "lower")
        }
        noop_argv = [sys.executable, str(HERE), "serve-noop", "--log-level", "WARNING"]
        with contextlib.ExitStack() as stack:
            eps = {}
            for role in ("upper", "lower"):
                addr = stack.enter_context(spawn(noop_argv))
                eps[role] = SolverClient(addr, role)
                stack.callback(eps[role].close)
            raws = [
                stack.enter_context(
                    spawn([sys.executable, str(HERE), "serve-raw", *map(str, out[r])], raw=True)
                )
                for r in ("upper", "lower")
            ]
            if n_points < 1000:  # the protocol's floor: one op without arrays
                pings = []
                for _ in range(n_steps):
                    t0 = time.perf_counter()
                    eps["upper"].ping()
                    pings.append(time.perf_counter() - t0)
                raw1 = raw_steps(raws[:1], [8], "gauss-seidel", n_steps, spin)
                print(f"{'(ping, no data)':>14s} {'one server':>13s} {'spin':>6s} "
                      f"{np.median(raw1) * 1e6:9.1f} {np.median(pings) * 1e6:10.1f} "
                      f"{np.median(pings) / np.median(raw1):6.2f}"
                      "   <- SolverClient.ping vs raw round trip")
            for scheme in ("jacobi", "gauss-seidel"):
                # Short alternating blocks (raw, master, raw, master, ...; both ways of
                # waiting): the machine's speed drifts over minutes, so each ratio
                # compares neighbours in time.
                block = max(100, n_steps // 4)
                rows = {w: ([], [], []) for w in ("block", "spin")}
                for _ in range(4 * repeats):
                    for wait, budget in (("block", 0.0), ("spin", spin)):
                        r_raw, r_master, ratios = rows[wait]
                        sizes = [size["upper"], size["lower"]]
                        a = np.median(raw_steps(raws, sizes, scheme, block, budget))
                        b = np.median(master_steps(eps, n_points, scheme, block,
                                                   spin_budget=budget))
                        r_raw.append(a)
                        r_master.append(b)
                        ratios.append(b / a)
                with tempfile.TemporaryDirectory() as tmp:
                    with_results = np.median(master_steps(
                        eps, n_points, scheme, n_steps, Path(tmp) / "r.h5", spin_budget=spin))
                for wait, (r_raw, r_master, ratios) in rows.items():
                    q1, q3 = np.percentile(ratios, [25, 75])
                    res = f"{with_results * 1e6:12.1f}" if wait == "spin" else f"{'':>12s}"
                    print(
                        f"{label:>14s} {scheme:>13s} {wait:>6s} "
                        f"{statistics.median(r_raw) * 1e6:9.1f} "
                        f"{statistics.median(r_master) * 1e6:10.1f} "
                        f"{statistics.median(ratios):6.2f} {res}"
                        f"   (ratio quartiles {q1:.2f}-{q3:.2f} over {len(ratios)} block pairs)"
                    )


def breakdown(steps: int) -> None:
    """Where a master step's time goes, without sockets (per macro step, medians)."""
    from railcosim.master.config import CosimConfig
    from railcosim.master.cosimulation import Cosimulation
    from railcosim.master.couplings import COUPLING_TYPES
    from railcosim.protocol.endpoint import Reply
    from railcosim.protocol.local import LocalEndpoint

    ct = COUPLING_TYPES["x-t"]()

    class NullEndpoint:
        """Answers at once with preallocated outputs: only the master's own work is timed."""

        def __init__(self, role: str, n: int):
            self.name, self.address, self.macro_step = role, "null", None
            self.out = {v: np.zeros(variable_shape(v, n)) for v in ct.outputs(role)}
            self.n, self.t = n, 0.0

        def hello(self):
            caps = {"name": "null", "coupling": {"x-t": ["upper", "lower"]},
                    "input_orders": [0, 1, 2], "rollback": True}
            return Reply("hello", 0, {"capabilities": caps}, {})

        def configure(self, model, spec):
            return Reply("configure", 0, {"n_points": self.n}, {})

        def initialize(self, t0):
            return Reply("initialize", 0, {"t": t0}, self.out)

        def send(self, op, args, arrays):
            self.t = args["t"] + args["H"]
            return 1

        def receive(self, rid, timeout=None):
            return Reply("step", rid, {"t": self.t, "stats": {}}, self.out)

        def finalize(self):
            return Reply("finalize", 0, {"summary": {}}, {})

    print("== breakdown, no sockets (us per macro step, medians)")
    print(f"{'payload':>14s} {'scheme':>13s} {'master only':>12s} {'+codec/runtime':>15s}")
    for n_points, label in ((81, "162 floats"), (50000, "1e5 floats")):
        n_steps = steps if n_points < 1000 else max(200, steps // 10)
        model = {"n_points": n_points}
        for scheme in ("jacobi", "gauss-seidel"):
            cfg = CosimConfig(t_end=n_steps * 1e-3, H=1e-3, coupling="x-t", scheme=scheme,
                              order=0, models={"upper": model, "lower": model})
            row = []
            for eps in ({r: NullEndpoint(r, n_points) for r in ("upper", "lower")},
                        {r: LocalEndpoint(NoopSolver(), r) for r in ("upper", "lower")}):
                rec = Cosimulation(cfg, eps, progress=False).run().record
                row.append(np.median([s.master_wall_time for s in rec.steps[50:]]) * 1e6)
            print(f"{label:>14s} {scheme:>13s} {row[0]:12.1f} {row[1]:15.1f}")


# ---- part 2: the two-mass oscillator through railcosim and mosaik --------------------


def mosaik_sim_main(argv: list[str]) -> None:
    """Entry point of a mosaik simulator process: one oscillator mass."""
    import mosaik_api_v3
    from railcosim.oscillator_server.params import OscillatorParams
    from railcosim.oscillator_server.solver import ROLES, OscillatorSolver
    from railcosim.protocol.signals import InputSignal
    from railcosim.protocol.solver import CouplingSpec

    class MosaikMass(mosaik_api_v3.Simulator):
        def __init__(self):
            super().__init__(
                {
                    "type": "time-based",
                    "models": {
                        "Mass": {
                            "public": True,
                            "params": ["role"],
                            "attrs": ["ground_motion", "ballast_force", "sleeper_motion"],
                        }
                    },
                }
            )

        def init(self, sid, time_resolution=1.0, H=1e-3, out="", steps=0):
            self.H = H
            self.out_path = out
            self.steps = steps
            return self.meta

        def create(self, num, model, role):
            r = ROLES[("x-t", role)]
            self.solver = OscillatorSolver()
            self.solver.configure(
                OscillatorParams().to_mapping(),
                CouplingSpec("x-t", role, r.inputs, r.outputs, 0, 1),
            )
            self.out = self.solver.initialize(0.0)
            self.input = r.inputs[0]
            return [{"eid": role, "type": model}]

        def step(self, time, inputs, max_advance):
            t = time * self.H
            (value,) = next(iter(inputs.values()))[self.input].values()
            sig = InputSignal(t, self.H, np.asarray(value, dtype=float)[None])
            self.out = self.solver.step(t, self.H, {self.input: sig}).outputs
            if time + 1 == self.steps and self.out_path:  # final state, for the check
                Path(self.out_path).write_text(json.dumps({
                    "outputs": {k: v.tolist() for k, v in self.out.items()},
                    "physics": self.solver.counters["wall_time"],  # all Solver.step calls
                }))
            return time + 1

        def get_data(self, outputs):
            return {eid: {a: self.out[a].tolist() for a in attrs} for eid, attrs in outputs.items()}

    sys.argv = [sys.argv[0], *argv]
    mosaik_api_v3.start_simulation(MosaikMass())


def mosaik_run(steps: int, H: float, scheme: str):
    """Seconds per step, physics seconds per step, and the final outputs of both masses."""
    import mosaik
    from loguru import logger
    from railcosim.oscillator_server.params import OscillatorParams
    from railcosim.oscillator_server.solver import ROLES, OscillatorSolver
    from railcosim.protocol.solver import CouplingSpec

    logger.remove()
    p = OscillatorParams()
    with tempfile.TemporaryDirectory() as tmp:
        outs = {r: str(Path(tmp) / f"{r}.json") for r in ("upper", "lower")}
        cmd = f"{sys.executable} {HERE} mosaik-sim %(addr)s"
        world = mosaik.World({"Mass": {"cmd": cmd}})
        up = world.start("Mass", H=H, out=outs["upper"], steps=steps).Mass(role="upper")
        lo = world.start("Mass", H=H, out=outs["lower"], steps=steps).Mass(role="lower")
        if scheme == "gauss-seidel":
            # Upper first: mass 2 uses mass 1's new force in the same step; mass 1
            # uses mass 2's motion from the previous step (time-shifted).
            world.connect(up, lo, "ballast_force")
        else:
            # Jacobi: both use the other's outputs at t_n; mosaik steps both at once.
            r = ROLES[("x-t", "upper")]
            s0 = OscillatorSolver()
            s0.configure(p.to_mapping(), CouplingSpec("x-t", "upper", r.inputs, r.outputs, 0, 1))
            f0 = s0.initialize(0.0)["ballast_force"].tolist()
            world.connect(up, lo, "ballast_force", time_shifted=True,
                          initial_data={"ballast_force": f0})
        world.connect(lo, up, "ground_motion", time_shifted=True,
                      initial_data={"ground_motion": [[p.x0[1], p.v0[1]]]})
        t0 = time.perf_counter()
        world.run(until=steps, print_progress=False)
        wall = time.perf_counter() - t0
        final = {r: json.loads(Path(f).read_text()) for r, f in outs.items()}
    phys = [f["physics"] for f in final.values()]
    # Gauss-Seidel runs the two solvers one after the other, Jacobi at the same time.
    physics = sum(phys) if scheme == "gauss-seidel" else max(phys)
    return wall / steps, physics / steps, {r: f["outputs"] for r, f in final.items()}


def railcosim_oscillator(steps: int, H: float, scheme: str = "gauss-seidel",
                         spin_budget: float | None = None):
    from railcosim.master.config import CosimConfig
    from railcosim.master.cosimulation import Cosimulation
    from railcosim.oscillator_server.params import OscillatorParams
    from railcosim.protocol.spin import LatencyEstimate, SpinWait
    from railcosim.railway.oscillator_demo import spawn_oscillators

    p = OscillatorParams().to_mapping()
    cfg = CosimConfig(
        t_end=steps * H,
        H=H,
        coupling="x-t",
        scheme=scheme,
        order=0,
        models={"upper": p, "lower": p},
    )
    with spawn_oscillators() as eps:
        if spin_budget is not None:
            for ep in eps.values():
                ep.latency = LatencyEstimate(SpinWait(spin_budget))
        res = Cosimulation(cfg, eps, progress=False).run()
    steps_done = res.record.steps
    wall = sum(s.master_wall_time for s in steps_done)  # the stepping loop, as world.run
    both = [[s.stats[r].wall_time for r in ("upper", "lower")] for s in steps_done]
    physics = sum(sum(b) if scheme == "gauss-seidel" else max(b) for b in both)
    return wall / len(steps_done), physics / len(steps_done), res


def part2(steps: int, repeats: int) -> None:
    try:
        import mosaik  # noqa: F401
    except ImportError:
        print("== part 2 skipped: mosaik is not installed (pip install -e '.[bench]')")
        return
    from railcosim.master.couplings import COUPLING_TYPES
    from railcosim.protocol.spin import DEFAULT_SPIN_BUDGET

    H = 1e-3
    # The floor: the same exchanges (the oscillator's frames, one point) with no work on
    # either side. A master and servers that cost nothing would show this as overhead;
    # mosaik's overhead over it bounds the ratio any ZeroMQ master can reach here.
    ct = COUPLING_TYPES["x-t"]()
    size = {r: 8 * sum(int(np.prod(variable_shape(v, 1))) for v in ct.inputs(r))
            for r in ("upper", "lower")}
    out = {r: [8 * int(np.prod(variable_shape(v, 1))) for v in ct.outputs(r)]
           for r in ("upper", "lower")}
    for scheme in ("gauss-seidel", "jacobi"):
        print(f"== part 2: two-mass oscillator, {scheme}, ZOH, X-T, {steps} steps, H = {H}")
        runs = {"railcosim": DEFAULT_SPIN_BUDGET, "railcosim, spin_wait=0": 0.0}
        rows: dict[str, list[tuple[float, float]]] = {**{k: [] for k in runs}, "mosaik": []}
        for _ in range(repeats):  # interleaved, so all see the same machine
            for name, budget in runs.items():
                t_ours, p_ours, res = railcosim_oscillator(steps, H, scheme, budget)
                rows[name].append((t_ours, p_ours))
            t_mosaik, p_mosaik, final = mosaik_run(steps, H, scheme)
            rows["mosaik"].append((t_mosaik, p_mosaik))
            with contextlib.ExitStack() as stack:
                raws = [stack.enter_context(spawn(
                    [sys.executable, str(HERE), "serve-raw", *map(str, out[r])], raw=True))
                    for r in ("upper", "lower")]
                floor = np.median(raw_steps(raws, [size["upper"], size["lower"]], scheme,
                                            steps, DEFAULT_SPIN_BUDGET))
            rows.setdefault("raw ZeroMQ (floor)", []).append((floor, 0.0))
        # the same computation: mass 1 and mass 2 at t_end agree
        same = all(
            np.allclose(res.record.steps[-1].outputs[r][v], final[r][v], rtol=1e-9, atol=1e-12)
            for r, v in (("upper", "sleeper_motion"), ("lower", "ground_motion"))
        )
        print(f"{'':>24s} {'us/step':>9s} {'physics':>9s} {'overhead':>9s} {'mosaik/this':>12s}"
              f"   (medians of {repeats})")
        over = {name: statistics.median(g[0] - g[1] for g in got) for name, got in rows.items()}
        for name, got in rows.items():
            step = statistics.median(g[0] for g in got)
            phys = statistics.median(g[1] for g in got)
            print(f"{name:>24s} {step * 1e6:9.1f} {phys * 1e6:9.1f} {over[name] * 1e6:9.1f} "
                  f"{over['mosaik'] / over[name]:11.1f}x")
        print(f"  overhead mosaik / railcosim = {over['mosaik'] / over['railcosim']:5.1f}x "
              f"(target >= 10x)   same final state: {same}")
        floor = over["raw ZeroMQ (floor)"]
        print(f"  ceiling: mosaik / raw exchange = {over['mosaik'] / floor:4.1f}x, the most a "
              f"master of zero cost could show; railcosim / raw = "
              f"{over['railcosim'] / floor:4.1f}x")


def main(argv: list[str]) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--part", choices=["1", "2", "all"], default="all")
    args = ap.parse_args(argv)
    if args.part in ("1", "all"):
        part1(args.steps, args.repeats)
        breakdown(args.steps)
    if args.part in ("2", "all"):
        part2(args.steps, args.repeats)


if __name__ == "__main__":
    cmd = sys.argv[1] if len(sys.argv) > 1 else ""
    if cmd == "serve-noop":
        serve_noop(sys.argv[2:])
    elif cmd == "serve-raw":
        serve_raw(sys.argv[2:])
    elif cmd == "mosaik-sim":
        mosaik_sim_main(sys.argv[2:])
    else:
        main(sys.argv[1:])
