"""A serve command for oscillator variants used by the socket tests (run as a script).

``--step-delay S``: sleep S seconds in every step (a solver with real cost,
to see whether two servers compute at the same time).
``--fault kill|hang|error --at-step N``: at the N-th step (0-based) the
process SIGKILLs itself, sleeps far past any deadline, or raises
SolverFailure.
"""

from __future__ import annotations

import os
import signal
import time

import click
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.errors import SolverFailure
from railcosim.protocol.serve_cli import make_serve_command


class VariantSolver(OscillatorSolver):
    def __init__(self, step_delay: float = 0.0, fault: str | None = None, at_step: int = -1):
        super().__init__()
        self.step_delay = step_delay
        self.fault = fault
        self.at_step = at_step
        self.steps_done = 0

    def _step_impl(self, t, H, inputs):
        if self.fault is not None and self.steps_done == self.at_step:
            if self.fault == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            elif self.fault == "hang":
                time.sleep(3600)
            else:
                raise SolverFailure("injected failure: matrix is singular", t=t)
        if self.step_delay:
            time.sleep(self.step_delay)
        self.steps_done += 1
        return super()._step_impl(t, H, inputs)


serve = make_serve_command(
    "oscillator-variant",
    VariantSolver,
    "Oscillator with injected cost or faults (tests only).",
    params=[
        click.Option(["--step-delay"], type=float, default=0.0),
        click.Option(["--fault"], type=click.Choice(["kill", "hang", "error"]), default=None),
        click.Option(["--at-step"], type=int, default=-1),
    ],
)

if __name__ == "__main__":
    serve()
