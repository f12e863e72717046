"""In-process endpoints for master unit tests (no sockets, no codec).

:class:`DirectEndpoint` calls a :class:`~railcosim.protocol.solver.Solver` directly
and logs every call and the data exchanged, so tests can assert *what the
master sent and when*. Solver errors become the master-side error families,
as a real endpoint would raise them.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from railcosim.protocol.endpoint import Reply
from railcosim.protocol.errors import SETUP_OPS, SolverError, remote_error
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec, Solver


class DirectEndpoint:
    def __init__(self, name: str, solver: Solver):
        self.name = name
        self.address = f"direct:{type(solver).__name__}"
        self.macro_step: int | None = None
        self.solver = solver
        self.calls: list[tuple[str, dict[str, Any], dict[str, np.ndarray]]] = []
        self._id = 0
        self._pending: dict[int, Reply | Exception] = {}
        self._saved: dict[str, Any] = {}

    # ---- Endpoint ------------------------------------------------------------------

    def hello(self) -> Reply:
        return self._call("hello", {}, {})

    def configure(self, model: Mapping[str, Any], coupling: CouplingSpec) -> Reply:
        return self._call("configure", {"model": dict(model), "coupling": coupling.to_wire()}, {})

    def initialize(self, t0: float) -> Reply:
        return self._call("initialize", {"t0": t0}, {})

    def step(self, t: float, H: float, inputs: Mapping[str, np.ndarray]) -> Reply:
        return self._call("step", {"t": t, "H": H}, dict(inputs))

    def save(self, tag: str) -> Reply:
        return self._call("save", {"tag": tag}, {})

    def restore(self, tag: str) -> Reply:
        return self._call("restore", {"tag": tag}, {})

    def outputs(self) -> Reply:
        return self._call("outputs", {}, {})

    def finalize(self) -> Reply:
        return self._call("finalize", {}, {})

    def ping(self) -> Reply:
        return self._call("ping", {}, {})

    def shutdown(self) -> None:
        self.calls.append(("shutdown", {}, {}))

    def send(self, op: str, args: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> int:
        self._id += 1
        try:
            self._pending[self._id] = self._dispatch(op, dict(args), dict(arrays))
        except Exception as exc:  # delivered at receive, like a real endpoint
            self._pending[self._id] = exc
        return self._id

    def receive(self, request_id: int, timeout: float | None = None) -> Reply:
        got = self._pending.pop(request_id)
        if isinstance(got, Exception):
            raise got
        return got

    def close(self) -> None:
        pass

    # ---- dispatch --------------------------------------------------------------------

    def _call(self, op: str, args: dict[str, Any], arrays: dict[str, np.ndarray]) -> Reply:
        return self.receive(self.send(op, args, arrays))

    def _dispatch(self, op: str, args: dict[str, Any], arrays: dict[str, np.ndarray]) -> Reply:
        self.calls.append((op, args, {k: np.array(v) for k, v in arrays.items()}))
        try:
            result, out = self._run(op, args, arrays)
        except SolverError as exc:
            raise remote_error(
                exc.to_wire(),
                server=self.name,
                endpoint=self.address,
                op=op,
                macro_step=self.macro_step,
            ) from exc
        return Reply(op, self._id, result, out)

    def _run(self, op: str, args: dict[str, Any], arrays: dict[str, np.ndarray]):
        s = self.solver
        if op == "hello":
            return {
                "protocol": [1, 0],
                "capabilities": s.capabilities.to_wire(),
                "limits": {},
                "state": "GREETED",
            }, {}
        if op == "configure":
            res = s.configure(args["model"], CouplingSpec.from_wire(args["coupling"]))
            out = {} if res.point_positions is None else {"point_positions": res.point_positions}
            result = {
                "n_points": res.n_points,
                "outputs": {k: v.to_wire() for k, v in res.outputs.items()},
                "info": dict(res.info),
            }
            if res.interface is not None:
                result["interface"] = res.interface.to_wire()
            return result, out
        if op == "initialize":
            return {"t": args["t0"]}, s.initialize(args["t0"])
        if op == "step":
            t, H = args["t"], args["H"]
            sig = {k: InputSignal(t, H, v) for k, v in arrays.items()}
            w0 = time.time()
            r = s.step(t, H, sig)
            w1 = time.time()
            stats = {
                "microsteps": r.microsteps,
                "iterations": r.iterations,
                "wall_start": w0,
                "wall_end": w1,
                **r.stats,
            }
            return {"t": s.time, "stats": stats}, r.outputs
        if op == "save":
            self._saved[args["tag"]] = s.save()
            return {"tag": args["tag"], "t": s.time}, {}
        if op == "restore":
            s.restore(self._saved[args["tag"]])
            return {"tag": args["tag"], "t": s.time}, {}
        if op == "outputs":
            return {"t": s.time}, s.outputs()
        if op == "finalize":
            return {"summary": s.finalize()}, {}
        if op == "ping":
            return {"state": "?", "t": s.time}, {}
        raise ValueError(op)


def is_setup(op: str) -> bool:
    return op in SETUP_OPS


# ---- scripted solvers: outputs are known functions of time ---------------------------

from railcosim.protocol.solver import (  # noqa: E402
    Capabilities,
    ConfigureResult,
    Interface,
    OutputInfo,
    StepResult,
)
from railcosim.protocol.variables import VARIABLES, variable_shape  # noqa: E402


def value_at(role: str, var: str, t: float, n_points: int) -> np.ndarray:
    """What a ScriptedSolver outputs: a quadratic in t, distinct per role/variable/point."""
    shape = variable_shape(var, n_points)
    base = {
        "ballast_force": 1000.0,
        "sleeper_motion": 10.0,
        "ground_motion": 20.0,
        "soil_ballast_force": 3000.0,
    }[var]
    k = np.arange(int(np.prod(shape)), dtype=float).reshape(shape)
    return base + k + (1.0 + k) * t + 7.0 * t * t


class ScriptedSolver(Solver):
    """Outputs :func:`value_at` (role's required outputs), ignores its inputs but keeps them.

    ``positions``: the x of its points, reported as ``point_positions`` and, with
    ``declare``, as the ``interface`` of its configure reply (its own points)."""

    def __init__(
        self,
        *,
        coupling=None,
        n_points: int = 3,
        rollback: bool = True,
        positions=None,
        input_orders=(0, 1, 2),
        declare: bool = False,
    ):
        super().__init__()
        self.n_points = n_points
        self.positions = positions
        self.declare = declare
        self._caps = Capabilities(
            name="scripted",
            version="0",
            input_orders=tuple(input_orders),
            rollback=rollback,
            coupling=coupling or {"x-t": ("upper", "lower"), "x-x": ("upper", "lower")},
        )
        self.received: list[tuple[float, float, dict[str, np.ndarray]]] = []

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    def _configure_impl(self, model, coupling):
        self.role = coupling.role
        outs = {
            v: OutputInfo(variable_shape(v, self.n_points), VARIABLES[v].unit)
            for v in coupling.outputs
        }
        pos = None if self.positions is None else np.asarray(self.positions, float)
        iface = None
        if self.declare:
            iface = Interface(np.column_stack([pos, np.zeros_like(pos), np.zeros_like(pos)]))
        return ConfigureResult(n_points=self.n_points, outputs=outs, point_positions=pos,
                               interface=iface)

    def _outputs_at(self, t: float) -> dict[str, np.ndarray]:
        return {v: value_at(self.role, v, t, self.n_points) for v in self.coupling.outputs}

    def _initialize_impl(self, t0):
        return self._outputs_at(t0)

    def _step_impl(self, t, H, inputs):
        self.received.append((t, H, {k: s.samples.copy() for k, s in inputs.items()}))
        return StepResult(outputs=self._outputs_at(t + H))

    def _save_impl(self):
        return len(self.received)

    def _restore_impl(self, state):
        pass
