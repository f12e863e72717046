"""A co-simulation built in code: two solvers, each in-process, remote or spawned.

The scripted counterpart of a scenario file, for any pair of solvers that speak the
protocol (mosaik's ``World`` / ``start`` / ``connect`` and pyprecice's participants
play the same part for their users)::

    from railcosim import World
    from railcosim.oscillator_server.solver import OscillatorSolver

    world = World(t_end=1.0, macro_step=1e-3, coupling="x-t", scheme="gauss-seidel")
    world.add("upper", OscillatorSolver(), model={"mass": 1.0, "stiffness": 10.0, ...})
    world.add("lower", "tcp://soil-host:5602", model={...})        # a running server
    # or: world.add("lower", spawn=[sys.executable, "-m", "railcosim.oscillator_server"])
    result = world.run(results="out.h5")                         # a RunResult

A :class:`~railcosim.protocol.solver.Solver` object is driven in this process through
:class:`~railcosim.protocol.local.LocalEndpoint` (the same runtime and codec as a
server, so the results are those of the same solver over a socket); an address is
connected to and left running; a ``spawn`` command is started on a free loopback port
and stopped after the run (:mod:`railcosim.master.servers`). The engine never learns
what the solvers are: only what each declares over the protocol.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from railcosim.protocol.endpoint import Endpoint
from railcosim.protocol.errors import SetupError
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.solver import COUPLING_ROLES, Solver

from .config import CosimConfig
from .cosimulation import Cosimulation, RunResult
from .iteration import IterationConfig
from .results import ResultsWriter
from .servers import ServerSpec, solver_endpoints
from .stability import AlarmCriteria, InstabilityAlarm

__all__ = ["World"]


@dataclass(frozen=True)
class _Participant:
    name: str
    model: Mapping[str, Any]
    solver: Solver | None = None  # in-process
    address: str | None = None  # a running server
    argv: tuple[str, ...] = ()  # a server to spawn


@dataclass
class World:
    """Two solvers and the coupling between them; :meth:`run` runs it once.

    The keyword arguments are those of :class:`~railcosim.master.config.CosimConfig`
    (``macro_step`` is its ``H``): ``coupling`` "x-t" | "x-x", ``scheme`` "jacobi" |
    "gauss-seidel", ``order`` 0..2, ``first`` the role Gauss-Seidel steps first,
    ``startup``, ``iteration`` (None, an :class:`IterationConfig` or its map) for
    implicit coupling, and ``mapping`` ("linear", "nearest" or "none") for a lower solver
    whose coupling points are not the upper's. ``alarm``: None for no instability alarm,
    else its criteria (:class:`AlarmCriteria` or its map; ``{}`` = the defaults).
    """

    t_end: float
    macro_step: float
    t0: float = 0.0
    coupling: str = "x-t"
    scheme: str = "gauss-seidel"
    order: int = 0
    first: str = "upper"
    startup: str = "auto"
    iteration: IterationConfig | Mapping[str, Any] | None = None
    mapping: str = "linear"
    alarm: AlarmCriteria | Mapping[str, Any] | None = None
    step_timeout: float = 600.0
    connect_timeout: float = 10.0
    _participants: dict[str, _Participant] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self.config()  # a bad value is refused here, by name, before any solver is added

    def add(self, role: str, solver: Solver | str | None = None, *,
            model: Mapping[str, Any] | None = None, spawn: Sequence[str] | None = None,
            name: str | None = None) -> World:
        """Put a solver in ``role`` ("upper" or "lower"): a :class:`Solver` object, the
        address of a running server ("tcp://host:port"), or ``spawn=argv`` of a server
        command that accepts ``--bind`` (every ``railcosim serve`` command does).
        ``model``: its configure ``model`` map. Returns the world, to chain calls."""
        if role not in COUPLING_ROLES:
            raise SetupError(f"role {role!r}: must be one of {list(COUPLING_ROLES)}")
        if role in self._participants:
            raise SetupError(f"role {role!r} already has a solver "
                             f"({self._participants[role].name})")
        given = [solver is not None, spawn is not None]
        if sum(given) != 1:
            raise SetupError(f"role {role!r}: give either a solver (object or address) or "
                             "spawn=argv, exactly one")
        if spawn is not None:
            argv = tuple(str(a) for a in spawn)
            if not argv:
                raise SetupError(f"role {role!r}: spawn needs a command")
            p = _Participant(name or Path(argv[-1]).name, dict(model or {}), argv=argv)
        elif isinstance(solver, str):
            p = _Participant(name or role, dict(model or {}), address=solver)
        elif isinstance(solver, Solver):
            p = _Participant(name or type(solver).__name__, dict(model or {}), solver=solver)
        else:
            raise SetupError(f"role {role!r}: a Solver, an address string or spawn=argv, "
                             f"got {type(solver).__name__}")
        self._participants[role] = p
        return self

    def config(self) -> CosimConfig:
        """The run loop's configuration of this world."""
        return CosimConfig(
            t_end=self.t_end, H=self.macro_step, t0=self.t0, coupling=self.coupling,
            scheme=self.scheme, order=self.order, first=self.first, startup=self.startup,
            iteration=self.iteration,  # type: ignore[arg-type]  # a map is parsed there
            mapping=self.mapping, models={r: p.model for r, p in self._participants.items()},
        )

    def _alarm(self) -> InstabilityAlarm | None:
        if self.alarm is None:
            return None
        criteria = (self.alarm if isinstance(self.alarm, AlarmCriteria)
                    else AlarmCriteria(**dict(self.alarm)))
        return InstabilityAlarm(criteria)

    @contextlib.contextmanager
    def _endpoints(self) -> Any:
        socketed = {r: ServerSpec(p.name, p.argv, address=p.address)
                    for r, p in self._participants.items() if p.solver is None}
        with contextlib.ExitStack() as stack:
            eps: dict[str, Endpoint] = {}
            if socketed:
                eps.update(stack.enter_context(solver_endpoints(
                    socketed, connect_timeout=self.connect_timeout,
                    step_timeout=self.step_timeout)))
            for role, p in self._participants.items():
                if p.solver is not None:
                    local = LocalEndpoint(p.solver, p.name)
                    stack.callback(local.close)
                    eps[role] = local
            yield eps

    def run(self, results: str | Path | None = None, *, progress: bool | None = False,
            keep_going: bool = False, metadata: Mapping[str, Any] | None = None,
            overwrite: bool = False, keep_record: bool | None = None) -> RunResult:
        """Run the co-simulation once; ``results``: an HDF5 file to write as it goes
        (None: keep the record in memory only). ``metadata`` is stored in the file as
        the run's scenario. An existing ``results`` file is refused with a
        :class:`~railcosim.master.results.ResultsFileError` before any solver starts,
        unless ``overwrite`` (:mod:`railcosim.master.results`). ``keep_record``: also
        keep every step in memory (default: only without a results file; with one, the
        record reads the steps back from it, and memory does not grow with the run)."""
        missing = [r for r in COUPLING_ROLES if r not in self._participants]
        if missing:
            raise SetupError(f"no solver for role(s) {missing}: call add() first")
        config = self.config()
        writer = None if results is None else ResultsWriter(results, overwrite=overwrite)
        with contextlib.ExitStack() as stack:
            if writer is not None:
                writer.reserve()  # refused here, before a server is spawned for nothing
                stack.callback(writer.release)
            eps = stack.enter_context(self._endpoints())
            keep = writer is None if keep_record is None else keep_record
            sim = Cosimulation(config, eps, results=writer, scenario=metadata,
                               progress=progress, alarm=self._alarm(), keep_going=keep_going,
                               keep_record=keep)
            return sim.run()
