"""``railcosim study SCENARIO``: the paper's matrix of runs, its references, the study table.

::

    railcosim study scenarios/ci.toml [--coupling x-t --coupling x-x] [--scheme ...]
        [-H 1e-3 -H 1e-4] [--soil-preset soft ...] [-j JOBS] [-d OUT_DIR]
        [--monolithic/--no-monolithic] [--keep-going] [--soil-integrator explicit|hht]
        [--retries 1] [--resume] [--plot/--no-plot]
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

``--iteration ACCELERATION`` makes every co-simulation run of the matrix,
the paper's references included, iterate each macro step to convergence
(implicit coupling, as ``railcosim run --iteration``; the scenario's
``[iteration]`` keys kept), ``none`` runs them all explicit (the paper's);
default: the scenario's ``[iteration]`` section, if any. The monolithic
reference is not a co-simulation and is unaffected.

A run that fails (exit status other than 0 or 3) is started again up to
``--retries`` times (default 1; the first failure is printed and kept in
``<name>.log.1``): a study is a long batch on a shared machine, and one lost
connection should not cost the whole table. Ctrl-C stops every run (each
stops its servers) and exits 130. Exit status 1 when a run still failed (its
log is named), else 0 — an unstable run is a finding, not a failure.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
from pathlib import Path
from typing import Any

import click
from railcosim.protocol.errors import InvalidArgument

from .run_command import ITERATION_CHOICES, SOIL_INTEGRATORS, check_soil_solver
from .runs import SOIL_SOLVERS
from .scenario import COUPLINGS, SCHEMES, SOIL_PRESETS, RunCase, Scenario, ScenarioError

__all__ = ["plan_jobs", "study_command"]

log = logging.getLogger(__name__)

_RUN = (sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING",
        "run")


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
        jobs.append((c.macro_step, Job(c.name, tuple(argv), out_dir / f"{c.name}.log", env)))
    for soil in monolithic_soils:
        name = f"{soil}-monolithic"
        argv = [sys.executable, "-m", "railcosim.railway.reference", str(scenario_path),
                "--soil-preset", soil, "-o", str(out_dir / f"{name}.h5")]
        if monolithic_H is not None:
            argv += ["-H", repr(monolithic_H)]
        jobs.append((0.0, Job(name, tuple(argv), out_dir / f"{name}.log", env)))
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
    if not (res.status == "completed" or res.status.startswith("unstable")):
        return False
    if res.kind != "cosimulation":
        return True  # the monolithic reference: its name says its soil
    want = {c.name: (c.coupling, c.scheme, c.macro_step, c.soil) for c in cases}.get(path.stem)
    return want == (res.coupling, res.scheme, res.macro_step, res.soil) and (
        res.iteration == iteration)


def _execute(plan: list[Any], parallel: int, retries: int) -> dict[str, int]:
    """Run the jobs, then the failed ones again up to ``retries`` times; name -> status."""
    from .jobs import run_jobs

    def done(job: Any, rc: int, wall: float) -> None:
        what = {0: "done", 3: "UNSTABLE"}.get(rc, f"FAILED (exit {rc}, {job.log_file})")
        click.echo(f"  {job.name}: {what} in {wall:.1f} s")

    status = run_jobs(plan, parallel, on_done=done)
    for attempt in range(1, retries + 1):
        again = [j for j in plan if status.get(j.name) not in (0, 3)]
        if not again:
            break
        for j in again:
            click.echo(f"  {j.name}: starting again (attempt {attempt + 1}) after: "
                       f"{_tail(j.log_file, 300)}")
            j.log_file.replace(j.log_file.with_name(f"{j.log_file.name}.{attempt}"))
        status.update(run_jobs(again, parallel, on_done=done))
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
              help="Keep the finished results files already in OUT_DIR; run the others.")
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
                  soil_solver: str, retries: int, resume: bool, plot: bool,
                  iteration: str | None) -> None:
    """Run the paper's study matrix and print the study table."""
    from .reference import monolithic_unavailable
    from .run_command import load
    from .study_table import format_table, study_rows, write_table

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
    if kept:
        click.echo(f"  kept {len(kept)} finished run(s): {', '.join(kept)}")
    try:
        status = {**kept, **_execute([j for j in plan if j.name not in kept], parallel,
                                     retries)}
    except KeyboardInterrupt:
        click.echo("interrupted: every run stopped", err=True)
        ctx.exit(130)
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
