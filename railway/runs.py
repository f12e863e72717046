"""One run of a scenario, end to end: servers, the co-simulation, the results file and its
report. The ``railcosim run`` command (:mod:`.run_command`) and the Python API
(:func:`run`, exported as ``railcosim.run``) both go through here.

::

    import railcosim

    res = railcosim.run("scenarios/ci.toml", macro_step=5e-4, out="results/ci-H5e-4.h5")
    res.statistics["ppv_z"]          # the same file `railcosim run` writes, /statistics in
    res.output("lower", "ground_motion")

1. The scenario (a path or a :class:`~.scenario.Scenario`) with its overrides applied
   (:meth:`Scenario.with_overrides`): a bad value is a :class:`ScenarioError` naming
   the key and the file line, before any process starts.
2. Solvers: an endpoint (override or ``[endpoints]``) is a remote server, driven and
   left running; without one the server is spawned on a free loopback port
   (:data:`SERVER_MODULES`; the soil: :data:`SOIL_SOLVERS`) and stopped afterwards,
   also on Ctrl-C or a failure (:mod:`railcosim.master.servers`); spawned servers'
   logs go beside the results file (``<results>.vehicle.log``, ``.soil.log``).
3. The run (:class:`railcosim.master.cosimulation.Cosimulation`) with the instability
   alarm of ``[alarm]``; an unstable run stops early unless ``keep_going``.
4. One HDF5 file (:mod:`railcosim.master.results`), then the summary
   (:mod:`.run_report`) written into ``/statistics``, the PPV CSV of
   ``outputs.ppv_csv`` if set, and the errors against any reference results file or
   the monolithic reference.

The results file (and, asked for, the monolithic reference beside it) is claimed
before any server starts (:func:`claim_files`): an existing file is refused
(:class:`~railcosim.master.results.ResultsFileError`) unless ``overwrite``, and the
claim's lock is held until the report is written into the file, so no other run
writes it meanwhile. An interrupt (:mod:`railcosim.master.interrupts`) closes the
file as "interrupted" and finalizes every session; :mod:`.run_messages` says what
was done, or why a file was refused.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from railcosim.master.results import ResultsClaim
from railcosim.protocol.errors import CosimError, InvalidArgument, SetupError

from .scenario import Scenario, load_scenario

__all__ = [
    "RESUME_DATA_VERSION",
    "SERVER_MODULES",
    "SOIL_SOLVERS",
    "check_soil_solver",
    "claim_files",
    "execute_run",
    "monolithic_path",
    "report",
    "resume_data",
    "run",
    "soil_solver_unavailable",
    "spawned_servers",
]

log = logging.getLogger(__name__)


#: The solver package served for each role when spawned locally.
SERVER_MODULES = {"upper": ("vehicle", "railcosim.vehicle_server"),
                  "lower": ("soil", "railcosim.soil_server")}

#: Soil solvers ``--soil-solver`` can spawn: name -> (module, what it needs, how to get it).
#: ``opensees`` is the third-party example (examples/opensees_soil, OpenSeesPy), served
#: from this checkout: it is not part of the installed distribution.
SOIL_SOLVERS: dict[str, tuple[str, str | None, str]] = {
    "builtin": ("railcosim.soil_server", None, ""),
    "opensees": ("examples.opensees_soil", "openseespy",
                 "pip install -e '.[opensees]' in a checkout (Debian also needs libblas3 "
                 "liblapack3)"),
}

#: The checkout this command runs from (the parent of railway/): examples/ lives there.
CHECKOUT = Path(__file__).resolve().parent.parent


def _from_checkout(module: str) -> bool:
    """True for a module served from the checkout (examples/), not installed."""
    return module.split(".")[0] == "examples"


def soil_solver_unavailable(name: str) -> str | None:
    """Why ``--soil-solver name`` cannot be spawned here, or None when it can."""
    import importlib.util

    module, needs, how = SOIL_SOLVERS[name]
    if _from_checkout(module) and not (CHECKOUT / Path(*module.split("."))).is_dir():
        return (f"{module} is not in {CHECKOUT} (it is served from a checkout of the "
                "repository, not from an installed package)")
    if needs is not None and importlib.util.find_spec(needs) is None:
        return f"the {name} soil server needs the Python package {needs!r}: {how}"
    return None


def check_soil_solver(name: str, sc: Scenario) -> None:
    """A :class:`SetupError` when the soil solver ``name`` cannot serve ``sc`` here."""
    if name not in SOIL_SOLVERS:
        raise SetupError(f"soil solver {name!r}: must be one of {sorted(SOIL_SOLVERS)}")
    if name == "builtin":
        return
    if sc.endpoints.soil is not None:
        raise SetupError(
            f"soil solver {name} spawns a soil server, but the soil is the running "
            f"server at {sc.endpoints.soil} (--soil or [endpoints] soil): drop one")
    reason = soil_solver_unavailable(name)
    if reason is not None:
        raise SetupError(f"soil solver {name}: {reason}")


def _specs(sc: Scenario, path: Path, security: dict[str, Any],
           soil_solver: str = "builtin") -> dict[str, Any]:
    import os

    from railcosim.master.servers import ServerSpec, server_argv

    specs = {}
    for role, (name, module) in SERVER_MODULES.items():
        address = getattr(sc.endpoints, name)
        env: dict[str, str] = {}
        if role == "lower":
            module = SOIL_SOLVERS[soil_solver][0]
            if _from_checkout(module):
                env["PYTHONPATH"] = os.pathsep.join(
                    p for p in (str(CHECKOUT), os.environ.get("PYTHONPATH")) if p)
        specs[role] = ServerSpec(
            name=name,
            argv=tuple(server_argv(module)),
            address=address,
            env=env,
            log_file=None if address else path.with_name(f"{path.name}.{name}.log"),
            security=security.get(name),
        )
    return specs


def monolithic_path(path: Path) -> Path:
    """Where a run's ``--monolithic`` reference goes: beside its results file."""
    return path.with_name(f"{path.stem}-monolithic.h5")


@contextlib.contextmanager
def claim_files(path: Path, *, overwrite: bool = False, monolithic: bool = False
                ) -> Iterator[tuple[ResultsClaim, ResultsClaim | None]]:
    """The run's results file, and with ``monolithic`` its reference (:func:`monolithic_path`),
    claimed for the block (module doc); a :class:`ResultsFileError` before anything
    starts when one may not be written."""
    with contextlib.ExitStack() as stack:
        claim = stack.enter_context(ResultsClaim(path, overwrite=overwrite))
        mono = None
        if monolithic:
            mono = stack.enter_context(ResultsClaim(monolithic_path(path), overwrite=overwrite))
        yield claim, mono


def execute_run(
    sc: Scenario,
    path: Path,
    *,
    keep_going: bool = False,
    wait: float | None = None,
    progress: bool | None = None,
    security: dict[str, Any] | None = None,
    endpoints: dict[str, Any] | None = None,
    soil_solver: str = "builtin",
    overwrite: bool = False,
    claim: ResultsClaim | None = None,
    keep_record: bool = False,
    checkpoint_every: int | None = None,
    resume_from: Any = None,
) -> Any:
    """Run ``sc`` into the results file ``path``; the :class:`RunResult`.

    ``endpoints``: role -> :class:`railcosim.protocol.endpoint.Endpoint` to drive instead of
    the scenario's servers (e.g. :class:`railcosim.protocol.local.LocalEndpoint` in tests).
    ``soil_solver``: which soil server to spawn when the scenario names no soil
    endpoint (:data:`SOIL_SOLVERS`). ``claim``: the file claimed by the caller
    (:func:`claim_files`), which keeps it; else it is claimed here, ``overwrite``
    allowing an existing one, before any server starts. The steps go to the file
    only (the master's memory does not grow with the run; the result's record reads
    them back from it) unless ``keep_record``. ``checkpoint_every`` (default
    ``run.checkpoint_every``, 0 none): a checkpoint every that many macro steps, beside the
    results file (:mod:`railcosim.master.checkpoint`; :func:`resume` goes on from it);
    ``resume_from``: a :class:`~railcosim.master.checkpoint.Checkpoint` this run continues
    (the file is then reopened, not created: ``claim`` must allow overwriting).

    Raises :class:`~railcosim.master.results.ResultsFileError` (the file may not be
    written; nothing started), :class:`railcosim.protocol.errors.CosimError` (solver or
    connection failure), :class:`railcosim.protocol.testing.ServerStartError` (a local
    server did not start) and :class:`~railcosim.master.interrupts.RunInterrupted`; in
    every case the spawned servers are gone, the sessions ended and the results file
    closed with its status.
    """
    from railcosim.master.cosimulation import Cosimulation, run_label
    from railcosim.master.progress import ProgressBar
    from railcosim.master.results import ResultsWriter
    from railcosim.master.servers import solver_endpoints
    from railcosim.master.stability import InstabilityAlarm

    with contextlib.ExitStack() as stack:
        if claim is None:
            claim = stack.enter_context(ResultsClaim(path, overwrite=overwrite))
        claim.acquire()

        cfg = sc.cosim_config()
        every = checkpoint_every if checkpoint_every is not None else (
            sc.run.checkpoint_every or None)
        every = every or None  # 0: none
        bar = ProgressBar(cfg.n_steps, label=run_label(cfg),
                          enabled=None if progress is None else bool(progress))

        def run(eps: dict[str, Any]) -> Any:
            alarm = InstabilityAlarm(sc.alarm.criteria()) if sc.alarm.enabled else None
            writer = ResultsWriter(path, claim=claim, source_text=sc.text)
            sim = Cosimulation(cfg, eps, results=writer, scenario=sc.to_mapping(),
                               progress=bar, alarm=alarm,
                               keep_going=keep_going or sc.alarm.keep_going,
                               keep_record=keep_record, checkpoint_every=every,
                               resume_from=resume_from,
                               application=None if every is None else resume_data(
                                   sc, soil_solver=soil_solver, keep_going=keep_going,
                                   checkpoint_every=every))
            return sim.run()

        if endpoints is not None:
            return run(endpoints)
        ep = sc.endpoints
        spawned = spawned_servers(sc)
        if spawned:  # a first run's servers compile their kernels: say so
            bar.phase(f"starting the {' and '.join(spawned)} server"
                      f"{'s' if len(spawned) > 1 else ''} (a first run compiles kernels)")
        stack.callback(bar.close)  # a server that does not start ends the phase line
        with solver_endpoints(_specs(sc, path, security or {}, soil_solver),
                              connect_timeout=ep.connect_timeout,
                              step_timeout=ep.step_timeout, wait=wait,
                              heartbeat_timeout=ep.heartbeat_timeout,
                              spin_wait=ep.spin_wait) as eps:
            return run(eps)


#: The layout of :func:`resume_data` (a checkpoint's ``application``).
RESUME_DATA_VERSION = 1


def resume_data(sc: Scenario, *, soil_solver: str, keep_going: bool,
                checkpoint_every: int | None) -> dict[str, Any]:
    """What a checkpoint must hold to start ``sc``'s run again (module doc): JSON data."""
    integ = sc.soil_section.get("integrator")
    kind = integ.get("kind") if isinstance(integ, Mapping) else None
    material = sc.soil_section.get("material")
    ep = sc.endpoints
    return {
        "version": RESUME_DATA_VERSION,
        "scenario_text": sc.text,
        "scenario_source": sc.source,
        "scenario_name": sc.name,
        "soil_solver": soil_solver,
        "keep_going": bool(keep_going),
        "checkpoint_every": checkpoint_every,
        "overrides": {
            "coupling": sc.run.coupling, "scheme": sc.run.scheme,
            "macro_step": sc.run.macro_step, "order": sc.run.order,
            "soil": material if isinstance(material, str) else None,
            "soil_integrator": kind,
            "iteration": "none" if sc.iteration is None else sc.iteration.acceleration,
            "vehicle_endpoint": ep.vehicle, "soil_endpoint": ep.soil,
            "heartbeat_timeout": ep.heartbeat_timeout, "spin_wait": ep.spin_wait,
            "results": sc.outputs.results,
        },
    }


def spawned_servers(sc: Scenario) -> list[str]:
    """The servers a run of ``sc`` spawns itself (those without an endpoint)."""
    return [name for name, _ in SERVER_MODULES.values() if getattr(sc.endpoints, name) is None]


def report(sc: Scenario, path: Path, references: tuple[Path, ...] = (),
           monolithic: bool = False, *, overwrite: bool = False,
           monolithic_claim: ResultsClaim | None = None) -> Any:
    """Read the results back, compute the summary (and errors), store the statistics.
    ``monolithic``: also compute the reference into :func:`monolithic_path` (claimed by
    the caller, ``monolithic_claim``, or here: refused if it exists unless ``overwrite``)."""
    from railcosim.master.results import add_statistics

    from .compare import run_errors
    from .ppv import write_ppv_csv
    from .results_reader import read_results
    from .run_report import RunReport

    res = read_results(path)
    refs = [read_results(p) for p in references]
    if monolithic:
        from .reference import write_monolithic

        mono = write_monolithic(sc, monolithic_path(path), overwrite=overwrite,
                                claim=monolithic_claim)
        refs.append(read_results(mono))
    errors = []
    for ref in refs:
        try:
            errors.append(run_errors(res, ref))
        except InvalidArgument as exc:  # another scenario's receivers or coupling points
            raise InvalidArgument(f"cannot compare with {ref.path}: {exc}") from None
    rep = RunReport.of(res, tuple(errors))
    add_statistics(path, *rep.statistics())
    ppv_path = sc.path(sc.outputs.ppv_csv)
    if ppv_path is not None and rep.ppv is not None:
        ppv_path.parent.mkdir(parents=True, exist_ok=True)
        write_ppv_csv(ppv_path, rep.ppv)
    return rep


#: Keyword arguments of :func:`run` that are scenario overrides.
OVERRIDES = tuple(p for p in inspect.signature(Scenario.with_overrides).parameters
                  if p != "self")


def run(
    scenario: str | Path | Scenario,
    *,
    out: str | Path | None = None,
    keep_going: bool = False,
    progress: bool | None = False,
    references: tuple[str | Path, ...] = (),
    monolithic: bool = False,
    soil_solver: str = "builtin",
    overwrite: bool = False,
    checkpoint_every: int | None = None,
    **overrides: Any,
) -> Any:
    """Run ``scenario`` (a scenario file or a parsed :class:`Scenario`) once and return its
    :class:`~.results_reader.Results`, read back from the results file with the
    statistics the command line stores (PPV, peak forces, energy residual, errors
    against ``references`` and, with ``monolithic``, the monolithic reference).

    ``overrides`` are those of :meth:`Scenario.with_overrides` (:data:`OVERRIDES`:
    ``coupling``, ``scheme``, ``macro_step``, ``order``, ``soil``, ``soil_integrator``,
    ``vehicle_endpoint``, ``soil_endpoint``, ``heartbeat_timeout``, ``spin_wait``,
    ``iteration``, ``max_steps``); ``out`` is the results file (default: the scenario's
    ``outputs.results``), which must not exist unless ``overwrite`` (nor, with
    ``monolithic``, the reference beside it). ``checkpoint_every``: a checkpoint every that
    many macro steps (default ``run.checkpoint_every``), which ``railcosim.resume(out)``
    goes on from after a kill. A bad value raises :class:`ScenarioError`
    (a :class:`~railcosim.protocol.errors.SetupError`) and a file that may not be
    written a :class:`~railcosim.master.results.ResultsFileError` (one too), before
    anything starts; a failing solver or connection a
    :class:`~railcosim.protocol.errors.CosimError`, the results file closed with every
    completed step.
    """
    from .results_reader import read_results

    unknown = sorted(set(overrides) - set(OVERRIDES))
    if unknown:
        raise TypeError(f"run() got unknown override(s) {unknown}; known: {list(OVERRIDES)}")
    sc = (scenario if isinstance(scenario, Scenario)
          else load_scenario(scenario, soil_solver=soil_solver,
                             vehicle_endpoint=overrides.get("vehicle_endpoint"),
                             soil_endpoint=overrides.get("soil_endpoint")))
    given = {k: v for k, v in overrides.items() if v is not None}
    if out is not None:
        given["results"] = str(out)
    check_soil_solver(soil_solver, sc)
    if given or soil_solver != sc.soil_solver:
        sc = sc.with_overrides(**given, soil_solver=soil_solver)
    path = sc.results_path
    with claim_files(path, overwrite=overwrite, monolithic=monolithic) as (claim, mono):
        try:
            execute_run(sc, path, keep_going=keep_going, progress=progress,
                        soil_solver=soil_solver, claim=claim,
                        checkpoint_every=checkpoint_every)
        except CosimError as exc:
            refused = sc.error_for(exc)  # a solver refusing a key of the scenario
            if refused is not None:
                raise refused from exc
            raise
        report(sc, path, tuple(Path(p) for p in references), monolithic,
               monolithic_claim=mono)
    return read_results(path)
