"""``railcosim study SCENARIO``: the paper's matrix of runs, its references, the study table.

::

    railcosim study scenarios/ci.toml [--coupling x-t --coupling x-x] [--scheme ...]
        [-H 1e-3 -H 1e-4] [--soil-preset soft ...] [-j JOBS] [-d OUT_DIR]
        [--monolithic/--no-monolithic] [--keep-going] [--soil-integrator explicit|hht]
        [--retries 1] [--resume] [--overwrite] [--plot/--no-plot]
        [--iteration none|constant|aitken|iqn-ils]

The matrix is the scenario's ``[study]`` (default: the paper's, X-T/X-X x
Jacobi/Gauss-Seidel x H = 1e-3/1e-4 s x soft/medium/hard), each list
replaced by the flags given; :meth:`StudySpec.expand` adds each soil's paper
reference (GS, X-T, H = 1e-4 s) when the matrix lacks it. Every run is a
``railcosim run`` of its own (a process with its own two servers); the
monolithic reference of each soil (``--monolithic``, default
``study.monolithic``, when the ``monolithic`` package is there) is one more
process, on the finest macro grid of the study. ``JOBS`` of them run at once
(default ``study.jobs``, 0 = one per core), each soil server with
cores/JOBS threads; the longest (finest H, monolithic) start first.

Output in ``OUT_DIR`` (default: the directory of the scenario's results
path): one results file and one log per run (``<name>.h5``, ``<name>.log``),
``<soil>-monolithic.h5``, ``study.csv`` (:mod:`railcosim.railway.study_table`), also
printed, and the paper's figures in ``figures/`` (``railcosim plot``).
``--resume`` keeps the runs whose results file is already there and finished
("completed" or "unstable: ...", same coupling, scheme, H, soil and
iteration) and runs only the others: an interrupted study goes on where it
stopped.

Results files are never overwritten unasked, as with ``railcosim run``: before any
run starts, the study refuses (exit 2, naming them) the files of its plan that are
already there, unless ``--overwrite`` (every run again) or, with ``--resume``, they
are the study's own unfinished ones — a results file whose status says it did not
end ("interrupted", "failed: ...", "running" after a kill) or one cut short
mid-write — which the resumed runs replace. A finished file that is not the run
its name says (another iteration, say) and anything that is no results file are
refused in every case but ``--overwrite``. A run that failed is started again
over its own file. Each run's name holds every option that changes its results
(:attr:`railcosim.railway.scenario.Scenario.run_name`).

``--iteration ACCELERATION`` makes every co-simulation run of the matrix,
the paper's references included, iterate each macro step to convergence
(implicit coupling, as ``railcosim run --iteration``; the scenario's
``[iteration]`` keys kept), ``none`` runs them all explicit (the paper's);
default: the scenario's ``[iteration]`` section, if any. The monolithic
reference is not a co-simulation and is unaffected.

A run that fails (exit status other than 0 or 3) is started again up to
``--retries`` times (default 1; the first failure is printed and kept in
``<name>.log.1``): a study is a long batch on a shared machine, and one lost
connection should not cost the whole table (a run refused as bad usage, exit 2,
would be refused again and is not). Ctrl-C (SIGINT) or SIGTERM stops every run:
each gets the same signal, closes its results file as "interrupted", finalizes
its sessions and stops its servers; the study exits 130 resp. 143. Exit status 1
when a run still failed (its log is named), else 0 — an unstable run is a
finding, not a failure.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import click
from railcosim.master.interrupts import RunInterrupted, interrupt_signals
from railcosim.protocol.errors import InvalidArgument

from .run_command import ITERATION_CHOICES, SOIL_INTEGRATORS, check_soil_solver
from .runs import SOIL_SOLVERS
from .scenario import COUPLINGS, SCHEMES, SOIL_PRESETS, RunCase, Scenario, ScenarioError

__all__ = ["plan_jobs", "study_command"]

log = logging.getLogger(__name__)

_RUN = (sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING",
        "run")


#: The flag of a run (and of a monolithic job) that may replace its results file.
OVERWRITE = "--overwrite"


def _tail(path: Path, n: int = 600) -> str:
    try:
        return path.read_text(errors="replace")[-n:].strip()
    except OSError:
        return ""


def plan_jobs(
    scenario_path: Path,
    cases: tuple[RunCase, ...],
    out_dir: Path,
    *,
    monolithic_soils: tuple[str, ...] = (),
    monolithic_H: float | None = None,
    keep_going: bool = False,
    threads: int = 1,
    soil_integrator: str | None = None,
    soil_solver: str = "builtin",
    iteration: str | None = None,
) -> list[Any]:
    """The study's jobs (:class:`railcosim.railway.jobs.Job`), longest first. ``iteration``: an
    acceleration or "none" passed to every co-simulation run (None: the scenario's)."""
    from .jobs import Job

    env = {k: str(threads) for k in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    jobs = []
    for c in cases:
        argv = [*_RUN, str(scenario_path), "--coupling", c.coupling, "--scheme", c.scheme,
                "-H", repr(c.macro_step), "--soil-preset", c.soil,
                "-o", str(out_dir / f"{c.name}.h5"), "--no-progress"]
        if keep_going:
            argv.append("--keep-going")
        if soil_integrator is not None:
            argv += ["--soil-integrator", soil_integrator]
        if soil_solver != "builtin":
            argv += ["--soil-solver", soil_solver]
        if iteration is not None:
            argv += ["--iteration", iteration]
        jobs.append((c.macro_step, Job(c.name, tuple(argv), out_dir / f"{c.name}.log", env,
                                       again=(OVERWRITE,))))
    for soil in monolithic_soils:
        name = f"{soil}-monolithic"
        argv = [sys.executable, "-m", "railcosim.railway.reference", str(scenario_path),
                "--soil-preset", soil, "-o", str(out_dir / f"{name}.h5")]
        if monolithic_H is not None:
            argv += ["-H", repr(monolithic_H)]
        jobs.append((0.0, Job(name, tuple(argv), out_dir / f"{name}.log", env,
                              again=(OVERWRITE,))))
    jobs.sort(key=lambda j: j[0])  # stable: the finest H (and monolithic) first
    return [j for _, j in jobs]


def _spec(sc: Scenario, couplings: tuple[str, ...], schemes: tuple[str, ...],
          macro_steps: tuple[float, ...], soils: tuple[str, ...]) -> tuple[RunCase, ...]:
    kw: dict[str, Any] = {k: v for k, v in (("couplings", couplings), ("schemes", schemes),
                                            ("macro_steps", macro_steps), ("soils", soils)) if v}
    try:
        spec = dataclasses.replace(sc.study, **kw)
        return spec.expand(sc)
    except ScenarioError as exc:
        raise click.UsageError(str(exc.located(sc.source, None))) from None


def _ended(status: str) -> bool:
    return status == "completed" or status.startswith("unstable")


def _finished(path: Path, cases: tuple[RunCase, ...], iteration: str = "none") -> bool:
    """A results file that ended ("completed"/"unstable") and is the run its name says,
    with the study's ``iteration`` (an acceleration or "none")."""
    from .results_reader import read_results

    if not path.exists():
        return False
    try:
        res = read_results(path)
    except Exception:  # unreadable (killed mid-write): run it again
        return False
    if not _ended(res.status):
        return False
    if res.kind != "cosimulation":
        return True  # the monolithic reference: its name says its soil
    want = {c.name: (c.coupling, c.scheme, c.macro_step, c.soil) for c in cases}.get(path.stem)
    return want == (res.coupling, res.scheme, res.macro_step, res.soil) and (
        res.iteration == iteration)


#: The first bytes of every HDF5 file (without a user block, as ours are written).
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _unfinished(path: Path) -> bool:
    """A results file of a run that did not end: its status says so, it was cut short
    mid-write (an HDF5 file that does not open), or it is the empty file of a run killed
    before it began. What ``--resume`` may run again over; anything else is not."""
    import h5py

    from .results_reader import read_results

    try:
        return not _ended(read_results(path).status)
    except Exception:  # not readable as a results file
        pass
    with open(path, "rb") as fh:
        head = fh.read(len(_HDF5_SIGNATURE))
    if not head:
        return True
    if head != _HDF5_SIGNATURE:
        return False
    try:  # an HDF5 file that opens is some other program's, not a cut one
        with h5py.File(path, "r", locking=False):
            return False
    except OSError:
        return True


def _refused(plan: list[Any], out_dir: Path, kept: set[str], resume: bool) -> list[Path]:
    """Results files of the plan already there that the study may not replace (module
    doc): every one without ``--resume``, else those that are not its unfinished runs."""
    paths = [out_dir / f"{j.name}.h5" for j in plan if j.name not in kept]
    return [p for p in paths if p.exists() and not (resume and _unfinished(p))]


def _execute(plan: list[Any], parallel: int, retries: int,
             steps: Mapping[str, int] | None = None) -> dict[str, int]:
    """Run the jobs, then the failed ones again up to ``retries`` times; name -> status.
    On a terminal, :class:`StudyProgress` shows the study's bar and the running runs."""
    from .jobs import run_jobs

    board = StudyProgress([j.name for j in plan], parallel, steps or {})

    def done(job: Any, rc: int, wall: float) -> None:
        what = {0: "done", 3: "UNSTABLE"}.get(rc, f"FAILED (exit {rc}, {job.log_file})")
        board.finished(job.name, wall)
        line = f"  {job.name}: {what} in {wall:.1f} s"
        if board.enabled:
            board.print(line)
        else:
            click.echo(line)

    try:
        return _with_retries(plan, parallel, retries, run_jobs, done, board.tick)
    finally:
        board.close()


class StudyProgress:
    """The study's live display on a terminal (stderr): one overall bar — runs done of
    all, the time left — and a line per running run with its time so far.

    The time left weighs each run by its macro steps: the seconds per step of the runs
    done so far, times the steps still to run, over the runs that run at once. A run
    whose step count is not known (the monolithic reference) counts as the mean run.
    """

    def __init__(self, names: Sequence[str], parallel: int, steps: Mapping[str, int], *,
                 stream: Any = None, enabled: bool | None = None, columns: int | None = None):
        from railcosim.master.progress import ProgressBoard

        self.columns = columns
        self._board = ProgressBoard(stream=stream, enabled=enabled, columns=columns)
        self.enabled = self._board.enabled
        self.names = list(names)
        self.parallel = max(1, parallel)
        known = [v for k, v in steps.items() if k in self.names]
        mean = sum(known) / len(known) if known else 1.0
        self.steps = {n: float(steps.get(n, mean)) for n in self.names}
        self.wall: dict[str, float] = {}
        self.start = time.monotonic()

    def finished(self, name: str, wall: float) -> None:
        self.wall[name] = wall

    def eta(self, running: Mapping[str, float]) -> float:
        done_steps = sum(self.steps.get(n, 0.0) for n in self.wall)
        if not done_steps:
            return float("nan")
        per_step = sum(self.wall.values()) / done_steps
        left = sum(self.steps[n] for n in self.names if n not in self.wall)
        left -= sum(min(t / per_step, self.steps.get(n, 0.0)) for n, t in running.items())
        return max(0.0, left) * per_step / self.parallel

    def lines(self, running: Mapping[str, float], columns: int) -> list[str]:
        from railcosim.master.progress import fit, format_duration

        n, k = len(self.names), len(self.wall)
        head = fit([(1, "study"), (0, f"{k}/{n} runs"),
                    (2, f"elapsed {format_duration(time.monotonic() - self.start)}"),
                    (0, f"ETA {format_duration(self.eta(running))}")],
                   columns, bar=(1, k / max(1, n)))
        return [head, *(f"  {name}: running {format_duration(t)}"
                        for name, t in sorted(running.items()))]

    def tick(self, running: Mapping[str, float]) -> None:
        if self.enabled:
            from railcosim.master.progress import terminal_columns

            columns = self.columns or terminal_columns(self._board.stream)
            self._board.draw(self.lines(running, columns))

    def print(self, line: str) -> None:
        self._board.print(line)

    def close(self) -> None:
        self._board.close()


def _with_retries(plan: list[Any], parallel: int, retries: int, run_jobs: Any, done: Any,
                  tick: Any) -> dict[str, int]:
    status = run_jobs(plan, parallel, on_done=done, on_tick=tick)
    for attempt in range(1, retries + 1):
        # Exit 2 is bad usage (a refused results file, say): it would be refused again.
        again = [j for j in plan if status.get(j.name) not in (0, 2, 3)]
        if not again:
            break
        for j in again:
            click.echo(f"  {j.name}: starting again (attempt {attempt + 1}) after: "
                       f"{_tail(j.log_file, 300)}")
            j.log_file.replace(j.log_file.with_name(f"{j.log_file.name}.{attempt}"))
        status.update(run_jobs([j.restart() for j in again], parallel, on_done=done,
                               on_tick=tick))
    return status


def _collect(out_dir: Path, jobs: list[Any], status: dict[str, int]
             ) -> tuple[dict, dict, dict]:
    """(runs: name -> Results or failure text, monolithic: soil -> Results, failed
    monolithic: name -> failure text)."""
    from .results_reader import read_results

    got: dict[str, Any] = {}
    for job in jobs:
        path = out_dir / f"{job.name}.h5"
        rc = status.get(job.name)
        if rc not in (0, 3) or not path.exists():
            got[job.name] = f"failed (exit {rc}; see {job.log_file}): {_tail(job.log_file)}"
            continue
        try:
            got[job.name] = read_results(path)
        except InvalidArgument as exc:  # e.g. a file cut short by a kill
            got[job.name] = f"unreadable results: {exc}"
    mono = {k: v for k, v in got.items() if k.endswith("-monolithic")}
    runs = {k: v for k, v in got.items() if k not in mono}
    return (runs, {k.removesuffix("-monolithic"): v for k, v in mono.items()
                   if not isinstance(v, str)},
            {k: v for k, v in mono.items() if isinstance(v, str)})


@click.command("study")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--coupling", "couplings", multiple=True, type=click.Choice(COUPLINGS),
              help="Coupling types (repeatable) [default: study.couplings].")
@click.option("--scheme", "schemes", multiple=True, type=click.Choice(SCHEMES),
              help="Schemes (repeatable) [default: study.schemes].")
@click.option("-H", "--macro-step", "macro_steps", multiple=True, type=float,
              help="Macro steps in s (repeatable) [default: study.macro_steps].")
@click.option("--soil-preset", "soils", multiple=True, type=click.Choice(SOIL_PRESETS),
              help="Soils (repeatable) [default: study.soils].")
@click.option("-j", "--jobs", type=click.IntRange(min=0), default=None,
              help="Runs at once (0 = one per core) [default: study.jobs].")
@click.option("-d", "--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output directory [default: that of the scenario's outputs.results].")
@click.option("--monolithic/--no-monolithic", default=None,
              help="Also compute each soil's monolithic reference [default: study.monolithic].")
@click.option("--keep-going", is_flag=True, default=False,
              help="Let unstable runs go to the end instead of stopping them.")
@click.option("--soil-integrator", type=click.Choice(SOIL_INTEGRATORS), default=None,
              help="Soil integrator of every run (hht: the paper's) [default: the "
              "scenario's].")
@click.option("--soil-solver", type=click.Choice(sorted(SOIL_SOLVERS)), default="builtin",
              show_default=True, help="Soil server every run spawns (as railcosim run).")
@click.option("--retries", type=click.IntRange(min=0), default=1, show_default=True,
              help="Start a failed run again up to this many times.")
@click.option("--resume", is_flag=True, default=False,
              help="Keep the finished results files already in OUT_DIR; run the others "
              "(over their unfinished files).")
@click.option("--overwrite", is_flag=True, default=False,
              help="Run every run again over its results file if it exists [default: "
              "refuse the study, exit 2, before any run starts; with --resume only the "
              "finished ones are kept].")
@click.option("--plot/--no-plot", default=True, show_default=True,
              help="Draw the paper's figures from the results.")
@click.option("--iteration", type=click.Choice(ITERATION_CHOICES), default=None,
              help="Iterate every macro step of every run to convergence with this "
              "acceleration (implicit coupling), or 'none' for explicit runs [default: the "
              "scenario's [iteration], else none].")
@click.pass_context
def study_command(ctx: click.Context, scenario: Path, couplings: tuple[str, ...],
                  schemes: tuple[str, ...], macro_steps: tuple[float, ...],
                  soils: tuple[str, ...], jobs: int | None, out_dir: Path | None,
                  monolithic: bool | None, keep_going: bool, soil_integrator: str | None,
                  soil_solver: str, retries: int, resume: bool, overwrite: bool, plot: bool,
                  iteration: str | None) -> None:
    """Run the paper's study matrix and print the study table."""
    from .reference import monolithic_unavailable
    from .run_command import load

    sc = load(scenario, soil_integrator=soil_integrator, iteration=iteration,
              soil_solver=soil_solver)
    accel = "none" if sc.iteration is None else sc.iteration.acceleration
    check_soil_solver(soil_solver, sc)
    cases = _spec(sc, couplings, schemes, macro_steps, soils)
    out_dir = out_dir or sc.results_path.parent
    use_mono = sc.study.monolithic if monolithic is None else monolithic
    reason = monolithic_unavailable() if use_mono else None
    if reason is not None:
        if monolithic:  # asked for explicitly
            raise click.UsageError(f"--monolithic: {reason}")
        click.echo(f"monolithic reference skipped: {reason}", err=True)
        use_mono = False
    cores = os.cpu_count() or 1
    n_jobs = jobs if jobs is not None else sc.study.jobs
    parallel = n_jobs or cores
    if sc.endpoints.vehicle or sc.endpoints.soil:
        parallel = 1  # remote servers take one run at a time
    soils_used = tuple(dict.fromkeys(c.soil for c in cases))
    plan = plan_jobs(scenario, cases, out_dir,
                     monolithic_soils=soils_used if use_mono else (),
                     monolithic_H=min(c.macro_step for c in cases), keep_going=keep_going,
                     threads=max(1, cores // parallel), soil_integrator=soil_integrator,
                     soil_solver=soil_solver, iteration=iteration)
    click.echo(f"study {sc.name}: {len(cases)} runs"
               f"{f' iterated ({accel})' if accel != 'none' else ''}"
               f"{f' + {len(soils_used)} monolithic' if use_mono else ''}, {parallel} at once, "
               f"into {out_dir}")

    kept = {j.name: 0 for j in plan
            if resume and _finished(out_dir / f"{j.name}.h5", cases, accel)}
    refused = [] if overwrite else _refused(plan, out_dir, set(kept), resume)
    if refused:
        raise click.UsageError(
            f"{len(refused)} results file(s) of this study already exist and are not "
            f"overwritten: {', '.join(str(p) for p in refused)} (pass --overwrite to run "
            f"them again{'' if resume else ', or --resume to keep the finished ones'}, or "
            "choose another -d)")
    if kept:
        click.echo(f"  kept {len(kept)} finished run(s): {', '.join(kept)}")
    todo = [j.restart() if (out_dir / f"{j.name}.h5").exists() else j
            for j in plan if j.name not in kept]  # only the files allowed just above
    with interrupt_signals():
        try:
            status = {**kept, **_execute(todo, parallel, retries,
                                         {c.name: c.scenario.run.n_steps for c in cases})}
        except RunInterrupted as exc:
            click.echo(f"interrupted by {exc.signal_name}: every run stopped (each closed "
                       "its results file as interrupted, finalized its sessions and stopped "
                       "its servers)", err=True)
            ctx.exit(exc.exit_status)
    _report(ctx, out_dir, plan, status, cases, plot)


def _report(ctx: click.Context, out_dir: Path, plan: list[Any], status: dict[str, int],
            cases: tuple[RunCase, ...], plot: bool) -> None:
    """The study table (printed and ``study.csv``), the figures, the exit status."""
    from .study_table import format_table, study_rows, write_table

    runs, mono, failed_mono = _collect(out_dir, plan, status)
    refs = {c.soil: runs[c.name] for c in cases
            if c.is_reference and not isinstance(runs.get(c.name), str)}
    rows = study_rows(runs, refs, mono)
    table = write_table(out_dir / "study.csv", rows)
    click.echo(format_table(rows))
    for name, r in [*runs.items(), *failed_mono.items()]:
        if isinstance(r, str):
            click.echo(f"{name}: {r}", err=True)
    click.echo(f"study table: {table}")
    if plot:
        _plot([r for r in [*runs.values(), *mono.values()] if not isinstance(r, str)],
              out_dir / "figures")
    if any(isinstance(r, str) for r in runs.values()) or failed_mono:
        ctx.exit(1)


def _plot(results: list[Any], target: Path) -> None:
    from .figures import build_figures
    from .plots import PlotsUnavailableError, save_figure

    if not results:
        return
    try:
        figs = build_figures(results)
    except PlotsUnavailableError as exc:
        click.echo(f"figures skipped: {exc}", err=True)
        return
    for name, fig in figs.items():
        save_figure(fig, target / name)
    click.echo(f"figures: {target}")
