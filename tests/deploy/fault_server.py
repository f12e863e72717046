"""A serve command for the fault tests: an oscillator mass with cost, or one that hangs.

``--step-delay S``: sleep S seconds in every step, so a run lasts long enough
to be interrupted from outside (the first step of a session is logged at
INFO). ``--hang-at-step N``: at step N (0-based) log "hanging in step N"
(INFO) and sleep far past any deadline, as a solver stuck in a loop would.
Run as a script: ``python fault_server.py --bind ...``.
"""

from __future__ import annotations

import logging
import time

import click
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.serve_cli import make_serve_command

log = logging.getLogger("fault_server")


class FaultSolver(OscillatorSolver):
    def __init__(self, step_delay: float = 0.0, hang_at_step: int = -1):
        super().__init__()
        self.step_delay = step_delay
        self.hang_at_step = hang_at_step
        self.steps_done = 0

    def _initialize_impl(self, t0):
        self.steps_done = 0  # counted per session: a server may serve several
        return super()._initialize_impl(t0)

    def _step_impl(self, t, H, inputs):
        if self.steps_done == 0:
            log.info("first step of the session")  # a test can wait for the run to be going
        if self.steps_done == self.hang_at_step:
            log.info("hanging in step %d", self.steps_done)
            time.sleep(3600)
        if self.step_delay:
            time.sleep(self.step_delay)
        self.steps_done += 1
        return super()._step_impl(t, H, inputs)


serve = make_serve_command(
    "oscillator-fault",
    FaultSolver,
    "Oscillator with a per-step cost or a hang (fault tests only).",
    params=[
        click.Option(["--step-delay"], type=float, default=0.0),
        click.Option(["--hang-at-step"], type=int, default=-1),
    ],
)

if __name__ == "__main__":
    serve()
