"""Round-trip cost of CurveZMQ: one ``step`` request/reply with CURVE on vs off.

Run by hand: ``python bench/bench_curve.py [--repeats 2000]``.

Two echo servers (subprocesses, so the server's work does not share the
benchmark's GIL) are started on loopback: one plain, one with CURVE keys
generated for the run. For each payload size, steps are timed with CURVE
off and on in alternating blocks (so machine load drifts hit both alike), and
the median round trip of each, their difference and their ratio are
printed. Payloads: the paper's interface (81 coupling points: a step request
of ``ballast_force`` (2, 81) = 162 floats, a reply of ``ground_motion``
(81, 2) = 162 floats) and a large one (1e5 floats each way). The solver does
nothing but copy its input, so the figures are the transport's.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from railcosim.protocol.client import SolverClient
from railcosim.protocol.security import CurveClient, generate_keys
from railcosim.protocol.serve_cli import make_serve_command
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import (
    Capabilities,
    ConfigureResult,
    CouplingSpec,
    OutputInfo,
    Solver,
    StepResult,
)
from railcosim.protocol.testing import spawn_server


class EchoSolver(Solver):
    """Lower role in X-T: ground_motion[:, 0] = last ballast_force sample (a copy)."""

    CAPABILITIES = Capabilities(
        name="echo",
        version="1.0",
        coupling={"x-t": ("lower",)},
        input_orders=(0, 1, 2),
        rollback=False,
        description="bench solver: echoes its input",
    )

    def _configure_impl(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        self.n = int(model["n_points"])
        self.out = np.zeros((self.n, 2))
        return ConfigureResult(
            n_points=self.n,
            outputs={"ground_motion": OutputInfo((self.n, 2), "m, m/s", "echo")},
        )

    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]:
        return {"ground_motion": np.zeros((self.n, 2))}

    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        out = np.empty((self.n, 2))
        out[:, 0] = inputs["ballast_force"].samples[-1]
        out[:, 1] = 0.0
        return StepResult(outputs={"ground_motion": out})


serve = make_serve_command("echo", EchoSolver, "Echo solver for bench_curve.py.")

SPEC = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",), 1, None)
SIZES = {"162 floats": 81, "1e5 floats": 50_000}  # n_points; order 1 -> 2n floats each way


def _session(client: SolverClient, n: int) -> np.ndarray:
    client.hello()
    client.configure({"n_points": n}, SPEC)
    client.initialize(0.0)
    return np.random.default_rng(0).standard_normal((2, n))


def _block(client: SolverClient, u: np.ndarray, t: float, count: int, H: float) -> list[float]:
    out = []
    for _ in range(count):
        t0 = time.perf_counter()
        client.step(t, H, {"ballast_force": u})
        out.append(time.perf_counter() - t0)
        t += H
    return out


def bench(repeats: int, blocks: int = 10) -> None:
    H = 1e-3
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        keys = Path(tmp)
        generate_keys("server", keys)
        generate_keys("master", keys / "clients")
        argv = [sys.executable, __file__, "--serve", "--log-level", "WARNING"]
        sec = CurveClient(keys / "clients" / "master.key_secret", keys / "server.key")
        plain_ep, _ = stack.enter_context(spawn_server(argv, timeout=60))
        curve_argv = [
            *argv,
            "--curve-secret-key",
            str(keys / "server.key_secret"),
            "--curve-clients-dir",
            str(keys / "clients"),
        ]
        curve_ep, _ = stack.enter_context(spawn_server(curve_argv, timeout=60, security=sec))
        print(f"{'payload':<12} {'CURVE off':>12} {'CURVE on':>12} {'overhead':>12} {'ratio':>7}")
        for label, n in SIZES.items():
            count = max(20, repeats // blocks) if n < 1000 else max(5, repeats // (blocks * 20))
            times: dict[str, list[float]] = {"off": [], "on": []}
            with (
                SolverClient(plain_ep, "plain") as off,
                SolverClient(curve_ep, "curve", security=sec) as on,
            ):
                clients = {"off": off, "on": on}
                u = {k: _session(c, n) for k, c in clients.items()}
                t = {"off": 0.0, "on": 0.0}
                for k, c in clients.items():  # warm-up: first messages allocate buffers
                    _block(c, u[k], t[k], 5, H)
                    t[k] += 5 * H
                for _ in range(blocks):
                    for k, c in clients.items():
                        times[k] += _block(c, u[k], t[k], count, H)
                        t[k] += count * H
                for c in clients.values():
                    c.finalize()
            m_off = statistics.median(times["off"])
            m_on = statistics.median(times["on"])
            print(
                f"{label:<12} {m_off * 1e6:>9.0f} us {m_on * 1e6:>9.0f} us "
                f"{(m_on - m_off) * 1e6:>9.0f} us {m_on / m_off:>6.2f}x"
                f"   ({len(times['off'])} steps each)"
            )


def main() -> None:
    if "--serve" in sys.argv:
        sys.argv.remove("--serve")
        serve(prog_name="bench_curve.py --serve")
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2000, help="steps per payload and mode (small)")
    bench(p.parse_args().repeats)


if __name__ == "__main__":
    main()
