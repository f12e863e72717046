"""The child process of the extreme-value sweeps (:mod:`tests.soil.test_extreme_values`).

Reads one case a line on stdin (JSON), answers one line on stdout (JSON) and waits for
the next; run apart so that the sweep can bound every case's time (a case that hangs is
killed, the process started again for the next) and read each case's allocations on
their own (tracemalloc, started per case). A case:

* ``{"op": "validate", "solver": "soil" | "vehicle", "model": {...}}``: ``validate``
  with the solver's example coupling;
* ``{"op": "run", ..., "t0": t0, "H": H, "steps": n}``: validate, configure, initialize at
  t0 and n steps of H with a constant input.

The answer: ``stage`` (the op that raised, or "done"), ``error`` (the exception's class
name, None), ``typed`` (a railcosim.protocol SolverError), ``invalid`` (an
InvalidArgument), ``field``, ``message``, ``peak`` (bytes, tracemalloc's peak) and
``seconds``.
"""

from __future__ import annotations

import json
import sys
import time
import tracemalloc
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument, SolverError
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver

COUPLINGS = {
    "soil": CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",)),
    "vehicle": CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS, 1),
}
INPUTS = {"soil": ("ballast_force", lambda n: np.full((1, n), 1e3)),
          "vehicle": ("ground_motion", lambda n: np.zeros((2, n, 2)))}


def _run(case: dict[str, Any], progress: list[str]) -> None:
    kind = case["solver"]
    solver = SoilSolver() if kind == "soil" else VehicleSolver()
    coupling = COUPLINGS[kind]
    progress[0] = "validate"
    solver.validate(case["model"], coupling)
    if case["op"] == "validate":
        return
    progress[0] = "configure"
    n = solver.configure(case["model"], coupling).n_points
    progress[0] = "initialize"
    solver.initialize(case["t0"])
    progress[0] = "step"
    name, samples = INPUTS[kind]
    H = case["H"]
    for _ in range(case["steps"]):
        t = solver.time
        solver.step(t, H, {name: InputSignal(t, H, samples(n))})


def answer(case: dict[str, Any]) -> dict[str, Any]:
    progress = ["validate"]
    error: BaseException | None = None
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        _run(case, progress)
    except Exception as exc:  # every exception is the answer, typed or not
        error = exc
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {
        "stage": "done" if error is None else progress[0],
        "error": None if error is None else type(error).__name__,
        "typed": isinstance(error, SolverError),
        "invalid": isinstance(error, InvalidArgument),
        "field": getattr(error, "field", None),
        "message": None if error is None else str(error)[:300],
        "peak": peak,
        "seconds": seconds,
    }


def main() -> None:
    for line in sys.stdin:
        print(json.dumps(answer(json.loads(line))), flush=True)


if __name__ == "__main__":
    main()
