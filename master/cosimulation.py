"""The co-simulation run loop (paper §4, Fig. 6).

::

    hello both -> capability check (one CapabilityMismatch naming both sides)
    configure upper, then lower (CouplingSpec from the coupling type; the interface
        the upper declares goes on to the lower) -> n_points / positions check, or the
        mapping between them when the lower declares points of its own
    initialize(t0) both -> history <- outputs at t0
    for n in 0..N-1:  t_n = t0 + n*H   (exact count, no drift)
        scheme.advance(step n)          Jacobi: both at once; Gauss-Seidel: in order
        history <- outputs at t_{n+1}
        bookkeeping of step n, done while step n+1 computes (below):
            energy monitor; record; results file; instability alarm (optional)
    finalize both

Overlap. A step's bookkeeping does not change what the next step sends, so
the master does it after the first request of step n+1 is out, before it
waits for a reply (:attr:`MacroStep.idle`): on a fast solver pair it is a
quarter of the master's time per step that the solvers no longer wait for
(docs/performance.md). Nothing is lost: a step that fails, an interrupt and
the end of the run all do the bookkeeping still pending first, so the
results file holds every completed step. An unstable verdict on step n is
thus known while step n+1 runs: the run stops after step n+1's replies,
which are not recorded (the file ends at step n, as without the overlap);
if step n+1 fails instead (a solver diverging, as unstable runs do), the run
still ends on the verdict, the failure logged.

Start-up. An input of order k needs k+1 history points; at macro step n only
n+1 exist. Extrapolating with fewer points at step 0 gives an input error
O(H) there, hence a one-off state error O(H^2) that would cap the global
order at 2 (order k = 2 expects 3). With ``startup = "auto"`` (default) or
``"iterate"`` and solvers that declare exact rollback, each macro step
n < k-1 is therefore repeated ``k+1`` times with save/restore: every repeat
interpolates through the previous pass's outputs at t_{n+1}, which reduces
the input error by a factor O(H) per pass (waveform iteration), so after k+1
passes the one-off error is below O(H^(k+1)). ``"reduced"`` uses the points
available; so does ``"auto"`` when a solver declares no rollback, with a
warning that the start is of lower order; ``"iterate"`` then is refused at
set-up (:class:`~railcosim.protocol.errors.CapabilityMismatch` naming the solver).

The master reaches the solvers only through :class:`railcosim.protocol.endpoint.Endpoint`.
Every :class:`~railcosim.protocol.errors.CosimError` raised in the loop is completed
with the macro step, the results file is closed with status
``"failed: <message>"`` holding every completed step, the other solver's
session is finalized (best effort), and the error is re-raised.

Interrupts (:mod:`railcosim.master.interrupts`: Ctrl-C, SIGTERM). The results file is
closed first, with status ``"interrupted"``, every completed step and a summary; then
every session this run started is finalized, local and remote alike: the finalize
requests go out at once and their replies are waited for under one short deadline
(``interrupt_timeout``), so a long-lived server is free for the next master at once
instead of staying BUSY for its idle timeout. A solver still computing the step the
interrupt cut short answers after that step, so the deadline may pass first: what
became of each session is on the re-raised
:class:`~railcosim.master.interrupts.RunInterrupted`, for the command's message. A
step's bookkeeping is a section an interrupt waits for
(:func:`~railcosim.master.interrupts.deferred`): the file never holds half a step.

Non-matching points (:mod:`railcosim.master.mappings`). A lower solver may answer its
configure (and validate) with an ``interface`` of its own: the coupling points it built.
Points that match the upper's (count, and x to the coupling-point tolerance) are used as
they are: nothing is mapped and the run is the one without the declaration, bit for bit.
Otherwise, unless ``config.mapping`` is "none" (then the point check refuses them), the
master builds the mapping between the two sides' points at set-up (refusing, with a
:class:`~railcosim.master.mappings.MappingError` naming both sides and the point, points
it cannot map) and every input is mapped onto its receiver's points as it is built
(:class:`~railcosim.master.macro_step.MacroStep`): motions consistently, forces with the
transpose. The history, the extrapolation and the coupling iteration stay on each
producer's points; the record, the results file and the energy monitor hold what each
solver received, on its own points. Each side's interface power is thus computed from
one side's arrays only — its own output and the input as mapped onto its points — and
with the force mapped by the transpose of the motion's interpolation, f . (W v) = (W^T
f) . v: the mapping adds no term to the energy residual (X-T), which keeps measuring
the coupling error alone.

Iterative coupling (:mod:`railcosim.master.iteration`). With ``config.iteration``
every macro step is saved, stepped, judged and, until the iterated coupling
outputs at t_{n+1} converge, restored and stepped again with inputs that
interpolate through the accelerated iterate (the start-up repeats above are
then unnecessary: every step iterates). Both solvers must declare rollback
(a :class:`~railcosim.protocol.errors.CapabilityMismatch` at set-up otherwise). The
record keeps each step's passes and final relative residual.

Instability alarm (:mod:`railcosim.master.stability`). With ``alarm``, every macro
step feeds it the coupling variables at t_{n+1} (both roles, catalogue
variables only), the energy residual R and the lower side's interface work;
the progress bar shows :meth:`InstabilityAlarm.indicator`. On the first
unstable verdict the run stops after that step (``keep_going`` = False):
both sessions are finalized, the results file keeps every step up to there
and is closed with status ``"unstable: <verdict>"``; its summary holds the
verdict (stable or not) in every case.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from railcosim.protocol.codec import VALIDATE_MINOR
from railcosim.protocol.endpoint import Endpoint, Reply
from railcosim.protocol.errors import (
    CapabilityMismatch,
    CosimError,
    ErrorCode,
    InvalidArgument,
    RemoteSetupError,
    RunError,
    SetupError,
)
from railcosim.protocol.ops import protocol_failure
from railcosim.protocol.solver import COUPLING_ROLES, CouplingSpec, Interface

from .checkpoint import Checkpoint, RunCheckpoints, checkpoint_path
from .config import CosimConfig
from .couplings import COUPLING_TYPES, CouplingType, SolverInfo
from .energy import EnergyMonitor, initial_inputs
from .extrapolation import EXTRAPOLATIONS
from .history import OutputHistory
from .interrupts import RunInterrupted, deferred
from .iteration import CouplingIteration
from .macro_step import MacroStep, gather, with_step_context
from .mappings import MAPPINGS, NO_MAPPING, CouplingMap, MappingError, Points
from .progress import ProgressBar
from .record import RunRecord, StepRecord
from .results import ResultsWriter
from .schemes import SCHEMES, Scheme
from .stability import InstabilityAlarm, Verdict, coupling_series

__all__ = ["Cosimulation", "RunResult"]

log = logging.getLogger(__name__)

#: Protocol 1.2 brought ``coupling.interface`` for the lower solver, with ``validate``.
INTERFACE_MINOR = VALIDATE_MINOR


@dataclass
class RunResult:
    """The outcome of :meth:`Cosimulation.run`."""

    config: CosimConfig
    record: RunRecord
    solvers: Mapping[str, SolverInfo]
    summaries: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    wall_time: float = 0.0
    verdict: Verdict | None = None  # None: no alarm was run
    status: str = "completed"  # or "unstable: <verdict>" when the alarm stopped the run

    @property
    def stopped_early(self) -> bool:
        return self.record.n_done < self.config.n_steps

    @property
    def energy_residual(self) -> float:
        return float(self.record.last_monitor.get("residual", 0.0))


class Cosimulation:
    """Drive two solvers (roles "upper" and "lower") through one run.

    ``endpoints`` maps each role to an :class:`Endpoint`; the caller owns them
    (opens, closes, shuts servers down). ``results``: an optional
    :class:`ResultsWriter` (not yet started). ``progress``: None = a display on
    stderr when it is a terminal (:class:`~railcosim.master.progress.ProgressBar`: the
    set-up phases, then the steps), True / False = always / never, or a ProgressBar
    of the caller's, which may already show the caller's own phases. ``alarm``: an
    :class:`InstabilityAlarm` fed every step (module doc); ``keep_going``: report an instability but
    do not stop. ``interrupt_timeout`` (s): how long an interrupted run waits for
    the finalize replies of its sessions (module doc). ``keep_record``: keep every
    step in memory (:class:`~railcosim.master.record.RunRecord`); False streams them to
    the results file only, so the master's memory does not grow with the run (the
    record reads them back from the file after it); without a results file the steps
    are kept in any case.
    """

    def __init__(
        self,
        config: CosimConfig,
        endpoints: Mapping[str, Endpoint],
        *,
        results: ResultsWriter | None = None,
        scenario: Mapping[str, Any] | None = None,
        progress: bool | ProgressBar | None = None,
        alarm: InstabilityAlarm | None = None,
        keep_going: bool = False,
        interrupt_timeout: float = 2.0,
        keep_record: bool = True,
        checkpoint_every: int | None = None,
        resume_from: Checkpoint | None = None,
        application: Mapping[str, Any] | None = None,
    ):
        missing = [r for r in COUPLING_ROLES if r not in endpoints]
        if missing:
            raise SetupError(f"no endpoint for role(s) {missing}")
        self.config = config
        self.endpoints = dict(endpoints)
        self.coupling: CouplingType = COUPLING_TYPES[config.coupling]()
        self.scheme: Scheme = SCHEMES[config.scheme](first=config.first)
        self.extrapolation = EXTRAPOLATIONS[config.order]()
        self.results = results
        self.scenario = scenario
        self.progress = progress
        # One display from set-up to the last step (a caller may pass its own, already
        # showing its phases: starting the servers).
        self._bar = progress if isinstance(progress, ProgressBar) else ProgressBar(
            config.n_steps, label=run_label(config),
            enabled=None if progress is None else bool(progress))
        self.alarm = alarm
        self.keep_going = keep_going
        self.interrupt_timeout = float(interrupt_timeout)
        self.keep_record = keep_record or results is None
        # Checkpoints (master/checkpoint.py): every N booked steps, and the one a resumed
        # run goes on from; both need the results file (its rows are part of them).
        self._checkpoints: RunCheckpoints | None = None
        if checkpoint_every is not None or resume_from is not None:
            if results is None:
                raise SetupError("checkpoints need a results file (they hold its rows)")
            self._checkpoints = RunCheckpoints(
                checkpoint_path(results.path), every=checkpoint_every,
                application=application, resume_from=resume_from)
            if resume_from is not None:  # the steps before it are in the file only
                self.keep_record = False
        # Roles whose configure was sent (a session may exist there) and those whose
        # session this run ended: what an interrupt or a failure still has to finalize.
        self._sessions: set[str] = set()
        self._ended: set[str] = set()
        self._record = RunRecord(config.t0, {})  # the run's, once its loop starts
        self.solvers: dict[str, SolverInfo] = {}
        self._hello: dict[str, Mapping[str, Any]] = {}
        self._configure: dict[str, Reply] = {}
        self._rollback = False
        self.iteration: CouplingIteration | None = None  # made fresh by each run
        self.mapping: CouplingMap | None = None  # set up when the points differ (module doc)
        self._left_over: Callable[[], None] | None = None  # the last step's bookkeeping
        self._stop_at: int | None = None  # the step the alarm stopped the run after
        # Solver time over every pass (repeated passes included) and its critical path
        # (Jacobi: the slower solver of each pass; Gauss-Seidel: both), for the summary.
        self._solver_time = dict.fromkeys(COUPLING_ROLES, 0.0)
        self._critical_time = 0.0
        it = config.iteration
        if it is not None and it.acceleration == "aitken" and self.scheme.PARALLEL:
            log.warning(
                "aitken relaxation with the %s scheme: one factor cannot damp the "
                "interface modes of both signs a parallel scheme has and may not "
                "converge; iqn-ils is the robust choice (railcosim.master.iteration)",
                config.scheme)

    # ---- set-up ---------------------------------------------------------------------

    def setup(self) -> dict[str, SolverInfo]:
        """hello + capability check + configure + coupling-point check."""
        cfg = self.config
        for role in COUPLING_ROLES:
            ep = self.endpoints[role]
            ep.macro_step = None
            self._bar.phase(f"connecting to {ep.name}")
            rep = ep.hello()
            self._hello[role] = dict(rep.result)
            caps = rep.result.get("capabilities") or {}
            self.solvers[role] = SolverInfo(role, ep.name, ep.address, caps)
        self.coupling.check_capabilities(self.solvers, cfg.order)
        if self._checkpoints is not None:
            self._checkpoints.require_solvers(self.endpoints, self.solvers)
        self._rollback = all(bool(s.capabilities.get("rollback")) for s in self.solvers.values())
        if cfg.startup == "iterate" and cfg.order >= 2:
            self._require_rollback(
                "startup = 'iterate' repeats the first macro steps",
                "use startup = 'auto' (reduced start, one-off O(H^2) error) or 'reduced', "
                "or a solver with rollback")
        if cfg.iteration is not None:
            self._require_rollback(
                f"iterative coupling ({cfg.iteration.acceleration}) repeats every macro step",
                "run without [iteration], or use a solver with rollback")
        self._validate_models()
        interface: Interface | None = None
        for role in COUPLING_ROLES:  # upper first: its interface goes on to the lower
            ep = self.endpoints[role]
            self._sessions.add(role)
            self._bar.phase(f"configuring {ep.name}")
            rep = ep.configure(cfg.models[role], self._spec(role, interface))
            self._configure[role] = rep
            declared = self._declared_interface(role, rep)
            if role == "upper":
                interface = declared
            n = rep.result.get("n_points")
            pos = rep.arrays.get("point_positions")
            if pos is None and declared is not None:
                pos = declared.positions
            self.solvers[role] = SolverInfo(
                role,
                ep.name,
                ep.address,
                self.solvers[role].capabilities,
                None if n is None else int(n),
                None if pos is None else np.asarray(pos),
            )
            log.info("configured %s as %s in %s (%s points)", ep.name, role, cfg.coupling, n)
        self.mapping = self._mapping_for(self._configure)
        if self.mapping is None:
            self.coupling.check_points(self.solvers, self._point_hint())
        else:
            log.info("coupling points differ: %s mapping between the upper's %d and the "
                     "lower's %d points", cfg.mapping, self.mapping.points["upper"].n,
                     self.mapping.points["lower"].n)
        return dict(self.solvers)

    def _mapping_for(self, replies: Mapping[str, Reply]) -> CouplingMap | None:
        """The mapping between the two sides' points (module doc) from their configure (or
        validate) replies; None when the lower declares no points of its own, when they
        are the upper's, or when ``config.mapping`` is "none" (the point check judges)."""
        own = self._declared_interface("lower", replies["lower"])
        if own is None:
            return None
        ep = self.endpoints["lower"]
        n = replies["lower"].result.get("n_points")
        if n != own.n_points:
            raise protocol_failure(
                replies["lower"].op, f"{replies['lower'].op} reply: interface declares "
                f"{own.n_points} point(s), n_points is {n!r}", server=ep.name,
                endpoint=ep.address)
        upper = self._positions("upper", replies["upper"])
        if upper is not None and self.coupling.position_mismatch(upper, own.positions) is None:
            return None
        if self.config.mapping == NO_MAPPING:
            return None
        sides = {r: f"{self.solvers[r].describe()} ({r})" for r in COUPLING_ROLES}
        if upper is None:
            if replies["upper"].result.get("n_points") == own.n_points:
                return None  # nothing to compare positions with: the point check, as before
            raise CapabilityMismatch(
                f"coupling {self.coupling.NAME!r}: {sides['lower']} declares {own.n_points} "
                f"coupling points of its own, but {sides['upper']} gives no positions to map "
                f"them onto (neither an interface nor point_positions)", op=replies["lower"].op)
        points = {"upper": Points(upper, sides["upper"]),
                  "lower": Points(own.positions, sides["lower"])}
        try:
            return CouplingMap(MAPPINGS[self.config.mapping], self.coupling.LINKS, points)
        except MappingError as exc:
            raise exc.with_context(op=replies["lower"].op) from None

    def _positions(self, role: str, rep: Reply) -> np.ndarray | None:
        """x of the role's coupling points from its reply: its interface, else point_positions."""
        declared = self._declared_interface(role, rep)
        if declared is not None:
            return np.asarray(declared.positions, dtype=np.float64)
        pos = rep.arrays.get("point_positions")
        return None if pos is None else np.asarray(pos, dtype=np.float64).reshape(-1)

    def _point_hint(self) -> str:
        """What to do about mismatched points when the lower declared its own."""
        if self._declared_interface("lower", self._configure["lower"]) is None:
            return ""
        return (f"the lower declares its own coupling points and config.mapping is "
                f"{NO_MAPPING!r}: choose one of {sorted(MAPPINGS)} to map between them")

    def _spec(self, role: str, interface: Interface | None) -> CouplingSpec:
        """The role's CouplingSpec; the lower one carries the upper's interface when it
        speaks a protocol that has one."""
        spec = self.coupling.spec(role, self.config.order)
        if role == "lower" and interface is not None and self._speaks(role, INTERFACE_MINOR):
            spec = dataclasses.replace(spec, interface=interface)
        return spec

    def _validate_models(self) -> None:
        """Have each solver check its model before any session starts (protocol 1.2
        ``validate``), upper first so the lower checks against the upper's interface: a
        bad parameter is then a SetupError naming its field while no server holds a
        session, and a slow configure never starts for nothing. A solver that cannot
        validate (older protocol, or UNSUPPORTED) is checked by its configure instead."""
        interface: Interface | None = None
        replies: dict[str, Reply] = {}
        for role in COUPLING_ROLES:
            ep = self.endpoints[role]
            if not self._speaks(role, VALIDATE_MINOR):
                continue
            try:
                rep = ep.validate(self.config.models[role], self._spec(role, interface))
            except RemoteSetupError as exc:  # no pre-check there: configure checks it
                if exc.code == ErrorCode.UNKNOWN_OP or (
                        exc.code == ErrorCode.UNSUPPORTED
                        and exc.details.get("field") == "validate"):
                    continue
                raise
            replies[role] = rep
            if role == "upper":
                interface = self._declared_interface(role, rep)
        if len(replies) == len(COUPLING_ROLES):  # points that cannot be mapped: refused now
            self._mapping_for(replies)

    def _speaks(self, role: str, minor: int) -> bool:
        """True when the protocol negotiated with ``role`` is at least 1.``minor``."""
        proto = self._hello[role].get("protocol")
        return isinstance(proto, list) and len(proto) == 2 and proto[1] >= minor

    def _declared_interface(self, role: str, rep: Reply) -> Interface | None:
        """The coupling points ``role`` declared in its configure (or validate) reply, if
        any: the upper's go on to the lower, the lower's are its own (module doc)."""
        wire = rep.result.get("interface")
        if wire is None:
            return None
        try:
            return Interface.from_wire(wire, "interface")
        except InvalidArgument as exc:  # the solver's reply, not the user's input, is wrong
            ep = self.endpoints[role]
            raise protocol_failure(
                rep.op, f"{rep.op} reply: {exc.field}: {exc.message}",
                server=ep.name, endpoint=ep.address) from None

    def _send_all(self, n: int, op: str, tag: str) -> dict[str, int]:
        """Send ``op`` (save / restore) with ``tag`` to every solver; request ids by role."""
        out = {}
        for role in COUPLING_ROLES:
            ep = self.endpoints[role]
            ep.macro_step = n
            out[role] = ep.send(op, {"tag": tag}, {})
        return out

    def _require_rollback(self, what: str, advice: str) -> None:
        """CapabilityMismatch naming the solvers that cannot roll back, if any."""
        if self._rollback:
            return
        lacking = [s.describe() for s in self.solvers.values()
                   if not s.capabilities.get("rollback")]
        raise CapabilityMismatch(
            f"{what} with save/restore, but {' and '.join(lacking)} declares "
            f"rollback = false: {advice}",
            op="hello",
        )

    # ---- the run --------------------------------------------------------------------

    def run(self) -> RunResult:
        cfg = self.config
        wall0 = time.perf_counter()
        if self.results is not None and self._resuming:
            self._checkpoints.reopen(self.results, cfg.to_mapping())  # type: ignore[union-attr]
        elif self.results is not None:
            self.results.start(cfg.to_mapping(), self.scenario)
        try:
            try:
                if not self.solvers:
                    self.setup()
                self._write_solvers()
                record, summaries = self._run_loop()
            finally:
                self._bar.close()  # the display's line ends before any message
        except CosimError as exc:
            if self.results is not None:
                self.results.fail(str(exc))
            self._finalize_survivors(exc)  # end the healthy ones' sessions
            raise
        except KeyboardInterrupt as exc:
            raise self._interrupted(RunInterrupted.of(exc), wall0).with_traceback(
                exc.__traceback__) from None
        except BaseException as exc:
            if self.results is not None:
                self.results.fail(f"{type(exc).__name__}: {exc}")
            self._end_sessions(self.interrupt_timeout)
            raise
        wall = time.perf_counter() - wall0
        verdict = self.alarm.verdict if self.alarm is not None else None
        status = "completed"
        if verdict is not None and not verdict.stable and record.n_done < cfg.n_steps:
            status = f"unstable: {verdict.describe()}"
        self._close_results(status, record, summaries, wall, verdict)
        if self._checkpoints is not None:
            self._checkpoints.finished()
        return RunResult(cfg, record, dict(self.solvers), summaries, wall, verdict, status)

    def _interrupted(self, exc: RunInterrupted, wall0: float) -> RunInterrupted:
        """The interrupt's clean-up (module doc): results first, then every session."""
        exc.steps_done = self._record.n_done
        try:
            if self.results is not None:
                self.results.close(status="interrupted", summary={
                    "interrupted_by": exc.signal_name, "wall_time": time.perf_counter() - wall0,
                    "steps": exc.steps_done, "steps_planned": self.config.n_steps})
        finally:
            exc.sessions = self._end_sessions(self.interrupt_timeout)
        log.info("interrupted by %s after %s macro step(s); sessions: %s", exc.signal_name,
                 exc.steps_done, exc.sessions or "none started")
        return exc

    def _close_results(
        self,
        status: str,
        record: RunRecord,
        summaries: Mapping[str, Any],
        wall: float,
        verdict: Verdict | None,
    ) -> None:
        if self.results is None:
            return
        summary: dict[str, Any] = {
            "wall_time": wall,
            "energy_residual": self.monitor.residual,
            "energy_exchanged": self.monitor.exchanged,
            "energy_created_fraction": (None if math.isnan(self.monitor.created_fraction)
                                        else self.monitor.created_fraction),
            "steps": record.n_done,
            "steps_planned": self.config.n_steps,
            "solver_time": dict(self._solver_time),
            "critical_path_time": self._critical_time,
            "master_step_time": float(record.master_step_time),
        }
        if self.iteration is not None:
            summary["iteration"] = {
                "passes_total": int(record.passes_total),
                "passes_max": int(record.passes_max),
                "unconverged_steps": self.iteration.unconverged_steps,
            }
        if verdict is not None:
            summary["verdict"] = verdict.to_mapping()
        if self.mapping is not None:
            summary["mapping"] = self.mapping.describe()
        self.results.close(status, summary=summary, solver_summaries=summaries)

    def _run_loop(self) -> tuple[RunRecord, dict[str, Any]]:
        cfg = self.config
        history = OutputHistory(COUPLING_ROLES)
        initial: dict[str, Mapping[str, np.ndarray]] = {}
        for role in COUPLING_ROLES:
            self._bar.phase(f"initializing {self.endpoints[role].name}")
            rep = self.endpoints[role].initialize(cfg.t0)
            problem = self.coupling.check_outputs(role, rep.arrays, self._n_points[role])
            if problem is not None:
                ep = self.endpoints[role]
                raise SetupError(
                    f"protocol violation: {problem}",
                    server=ep.name,
                    endpoint=ep.address,
                    op="initialize",
                )
            initial[role] = dict(rep.arrays)
            history.commit(role, cfg.t0, initial[role])
        if self.results is not None and not self._resuming:
            self.results.write_initial(cfg.t0, initial)
        record = self._record = RunRecord(
            cfg.t0, initial, keep=self.keep_record,
            source=None if self.results is None else self.results.path)
        declared = {r: self._declared_interface(r, self._configure[r]) for r in COUPLING_ROLES}
        self.monitor = EnergyMonitor(
            self.coupling, {r: i.element for r, i in declared.items() if i is not None},
            initial_inputs(self.coupling, initial, self.mapping))
        if self.alarm is not None:
            self.alarm.update(cfg.t0, coupling_series(initial), 0.0, 0.0)
        iterate = cfg.startup in ("iterate", "auto") and cfg.order >= 2
        if cfg.iteration is not None:
            sources = {r: self.coupling.sources(r) for r in COUPLING_ROLES}
            self.iteration = CouplingIteration(cfg.iteration, sources, self.scheme.iterated_roles)
            iterate = False  # every step iterates to convergence anyway
        elif iterate and not self._rollback:  # "auto" (setup refused "iterate")
            log.warning(
                "start-up iteration needs rollback on both solvers; starting with "
                "reduced order (one-off O(H^2) error)"
            )
            iterate = False
        bar = self._bar
        # Each step's bookkeeping (record, energy monitor, results file, alarm, bar) is
        # done while the solvers compute the next step (MacroStep.idle, module doc).
        self._left_over = None
        self._stop_at = None
        # A resumed run: both solvers and the master as they were at the checkpoint.
        start = self._checkpoints.resume(self, history) if self._checkpoints else 0
        try:
            for n in range(start, cfg.n_steps):
                passes = cfg.order + 1 if iterate and n < cfg.order - 1 else 1
                if cfg.iteration is not None:
                    passes = cfg.iteration.max_iterations
                if not self._advance(n, history, passes):
                    break
            self._run_left_over()
        finally:
            self._left_over = None
            bar.close()
        summaries: dict[str, Any] = {}
        for role in COUPLING_ROLES:
            ep = self.endpoints[role]
            ep.macro_step = None
            summaries[role] = dict(ep.finalize().result.get("summary") or {})
            self._ended.add(role)
        log.info(
            "run done: %d macro steps, energy residual %.3g J", record.n_done, self.monitor.residual
        )
        return record, summaries

    def _advance(self, n: int, history: OutputHistory, passes: int) -> bool:
        """Step n, step n-1's bookkeeping done meanwhile; False when the run stops here
        (step n-1 was found unstable; step n is then not recorded)."""
        try:
            book = self._macro_step(n, history, passes)
        except RunError as exc:
            self._run_left_over()  # step n-1's, if step n failed before its wait
            if self._stop_at is None:
                raise
            # Step n only ran because step n-1's verdict came while it was out: an
            # unstable run may well fail there (a solver diverging). The run ends on the
            # verdict, as it would have without the overlap.
            log.warning("macro step %d, sent before the verdict on step %d, failed "
                        "(not recorded): %s", n, self._stop_at, exc)
            return False
        finally:
            self._run_left_over()  # done during step n unless it failed first
        if self._stop_at is not None:
            return False
        self._left_over = book
        ckpt = self._checkpoints
        if ckpt is not None and ckpt.due(n + 1, self.config.n_steps):
            self._run_left_over()  # the checkpoint holds step n booked
            if self._stop_at is not None:
                return False
            ckpt.take(self, n + 1, history)
        if ckpt is not None:
            ckpt.after_step(n + 1)
        return True

    def _macro_step(self, n: int, history: OutputHistory, passes: int) -> Callable[[], None]:
        """Step n: the solvers advanced and the history committed. Returns the step's
        bookkeeping (:meth:`_book`), which the caller runs while step n+1 computes."""
        cfg = self.config
        t = cfg.time(n)
        w0 = time.perf_counter()
        try:
            ms, done, residual = self._passes(n, t, history, passes)
        except CosimError as exc:
            raise with_step_context(exc, n) from exc
        start = {r: history.latest(r)[1] for r in COUPLING_ROLES}
        end = {r: dict(ms.replies[r].arrays) for r in COUPLING_ROLES}
        for role in COUPLING_ROLES:
            history.commit(role, ms.t_next, end[role])
        monitor: dict[str, float] = {}
        rec = StepRecord(
            n=n,
            t=t,
            H=cfg.H,
            inputs=ms.inputs_sent,
            outputs=end,
            stats={r: ms.replies[r].stats for r in COUPLING_ROLES},
            passes=done,
            monitor=monitor,
            coupling_residual=residual,
            master_wall_time=time.perf_counter() - w0,
        )
        return functools.partial(self._book, rec, start, monitor)

    def _book(self, rec: StepRecord, start: Mapping[str, Mapping[str, np.ndarray]],
              monitor: dict[str, float]) -> None:
        """One step's bookkeeping: energy monitor (from the outputs at t_n, ``start``),
        results file, record, alarm, progress bar. Sets ``_stop_at`` when the alarm finds
        the run unstable and it is not to keep going."""
        cfg = self.config
        with deferred():  # an interrupt waits: the file and the record hold whole steps
            # The record holds ``monitor`` (empty until now): filled in, not copied.
            monitor.update(
                self.monitor.update(rec.t, cfg.H, rec.inputs, start, rec.outputs)
            )
            if self.results is not None:
                self.results.append(rec)
            self._record.append(rec)
        bar = self._bar
        if self.alarm is None:
            bar.update(rec.n + 1)
            return
        verdict = self.alarm.update(
            rec.t_next,
            coupling_series(rec.outputs),
            monitor["residual"],
            monitor["work_lower"],
        )
        bar.update(rec.n + 1, note=self.alarm.indicator())
        if not verdict.stable and not self.keep_going:
            log.warning("stopping after macro step %d: %s", rec.n, verdict.describe())
            self._stop_at = rec.n

    def _run_left_over(self) -> None:
        """The previous step's bookkeeping, if not done yet (MacroStep.idle calls this)."""
        task, self._left_over = self._left_over, None
        if task is not None:
            task()

    def _passes(self, n: int, t: float, history: OutputHistory,
                passes: int) -> tuple[MacroStep, int, float]:
        """Step n once, or up to ``passes`` times with save/restore (start-up repeats,
        coupling iteration); returns the accepted pass, the passes done and the
        iteration's final residual (NaN without iteration)."""
        cfg = self.config
        it = self.iteration
        tag = "coupling-iteration" if it is not None else f"startup-{n}"  # one slot, reused
        residual = math.nan
        history.clear_provisional()
        # save / restore are pipelined: sent to both solvers without waiting, ahead of
        # the step (a server answers in order), their replies collected after it; a
        # failed one raises before the pass is judged.
        pending: dict[str, int] = {}
        if passes > 1:
            pending = self._send_all(n, "save", tag)
        if it is not None:
            it.begin()
        for p in range(passes):
            if p > 0:
                pending = self._send_all(n, "restore", tag)
            ms = MacroStep(
                n=n,
                t=t,
                H=cfg.H,
                order=cfg.order,
                coupling=self.coupling,
                extrapolation=self.extrapolation,
                history=history,
                endpoints=self.endpoints,
                n_points=self._n_points,
                idle=self._run_left_over,
                mapping=self.mapping,
            )
            self.scheme.advance(ms)
            walls = [ms.replies[r].stats.wall_time for r in COUPLING_ROLES]
            for r, w in zip(COUPLING_ROLES, walls, strict=True):
                self._solver_time[r] += w
            self._critical_time += max(walls) if self.scheme.PARALLEL else sum(walls)
            if pending:
                gather(self.endpoints, pending)
                pending = {}
            if it is None:
                continue
            verdict = it.judge(n, ms.inputs_built, {r: ms.replies[r].arrays
                                                   for r in COUPLING_ROLES})
            residual = verdict.residual
            if verdict.converged:
                return ms, p + 1, residual
            if p == passes - 1:
                it.give_up(n, verdict)
                break
            for role, outs in verdict.provisional.items():
                history.set_provisional(role, ms.t_next, outs)
        return ms, passes, residual

    # ---- helpers ----------------------------------------------------------------------

    @property
    def _n_points(self) -> dict[str, int]:
        """role -> its number of coupling points (the upper's for both unless mapped)."""
        up = self.solvers["upper"].n_points or 0
        if self.mapping is None:
            return dict.fromkeys(COUPLING_ROLES, up)
        return {r: self.mapping.points[r].n for r in COUPLING_ROLES}

    def _finalize_survivors(self, exc: CosimError) -> None:
        """Best effort: end the session of every solver but the one that failed,
        so a long-lived server can take the next run at once."""
        for label, what in self._end_sessions(None, skip=exc.server).items():
            log.debug("after the failure, %s: session %s", label, what)

    def _end_sessions(self, timeout: float | None, skip: str | None = None) -> dict[str, str]:
        """Finalize every session this run started and has not ended (but ``skip``'s):
        all requests sent first, then the replies awaited under one deadline (``timeout``
        s; None: each finalize's own). Never raises a CosimError; "name (address)" -> what
        became of the session."""
        sent: dict[str, tuple[Endpoint, int]] = {}
        done: dict[str, str] = {}
        for role in COUPLING_ROLES:
            ep = self.endpoints[role]
            if role not in self._sessions or role in self._ended or ep.name == skip:
                continue
            label = f"{ep.name} ({ep.address})"
            try:
                ep.macro_step = None
                sent[label] = (ep, ep.send("finalize", {}, {}))
            except CosimError as exc:
                done[label] = f"not finalized: {exc.message}"
            self._ended.add(role)  # tried once: never twice
        end = None if timeout is None else time.monotonic() + timeout
        for label, (ep, rid) in sent.items():
            left = None if end is None else max(0.05, end - time.monotonic())
            try:
                ep.receive(rid, left)
                done[label] = "finalized"
            except CosimError as exc:
                done[label] = _not_finalized(exc)
        return done

    # ---- what a checkpoint takes of the run (railcosim.master.checkpoint) ---------------

    @property
    def _resuming(self) -> bool:
        return self._checkpoints is not None and self._checkpoints.resume_from is not None

    def hello_of(self, role: str) -> Mapping[str, Any]:
        """The hello result of ``role``'s server."""
        return self._hello[role]

    def record_state(self) -> dict[str, Any]:
        return self._record.state_dict()

    def load_record_state(self, state: Mapping[str, Any]) -> None:
        self._record.load_state_dict(state)

    @property
    def solver_time(self) -> dict[str, float]:
        """Solver time over every pass, by role (s; the summary's)."""
        return self._solver_time

    @property
    def critical_time(self) -> float:
        return self._critical_time

    @critical_time.setter
    def critical_time(self, value: float) -> None:
        self._critical_time = float(value)

    def _write_solvers(self) -> None:
        if self.results is None:
            return
        for role in COUPLING_ROLES:
            info = self.solvers[role]
            rep = self._configure[role]
            if self._resuming:  # written by the run resumed; the units are needed again
                self.results.note_outputs(role, dict(rep.result))
                continue
            self.results.write_solver(
                role,
                server=info.server,
                address=info.address,
                hello=self._hello[role],
                configure=dict(rep.result),
                point_positions=info.point_positions,
            )


def run_label(config: CosimConfig) -> str:
    """What a run is, in words, for its progress display: "Gauss-Seidel X-T, order 0"."""
    scheme = {"jacobi": "Jacobi", "gauss-seidel": "Gauss-Seidel"}.get(config.scheme,
                                                                       config.scheme)
    text = f"{scheme} {config.coupling.upper()}, order {config.order}"
    if config.iteration is not None:
        text += f", {config.iteration.acceleration}"
    return text


def _not_finalized(exc: CosimError) -> str:
    """What a failed finalize means for the session, in words."""
    if exc.code == ErrorCode.WRONG_STATE:  # configure never took, or the server dropped it
        state = exc.details.get("state")
        return f"none to end (the server is {state})" if state else "none to end"
    return f"not finalized: {exc.message}"
