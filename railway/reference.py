"""The monolithic reference of a scenario as a results file (hook to :mod:`railcosim.monolithic`).

The monolithic package (the same vehicle/track and soil discretisations
integrated together in one process, interface solved every microstep)
provides ``railcosim.monolithic.run(scenario) -> MonolithicResult`` on the
scenario's macro grid. ``railcosim monolithic`` is that package's own command
(``railcosim.railway.monolithic_command``); the study uses this module instead, because it needs the
reference on the study's finest macro grid (``-H``).

:func:`write_monolithic` runs it and stores the result in the results layout
(:func:`railcosim.master.results.write_reference`, ``kind = "monolithic"``), so ``plot``,
``ppv`` and the study table read it like any run.
:func:`monolithic_unavailable` says why it cannot be used (package missing or
broken), None when it can.
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Any

from railcosim.master.interrupts import deferred
from railcosim.master.results import ResultsClaim, write_reference

__all__ = ["monolithic_unavailable", "write_monolithic"]

log = logging.getLogger(__name__)


def _run_function() -> Any:
    # Imported on use: the reference costs its imports only to the runs that ask for it.
    from railcosim.monolithic.reference import run

    return run


def monolithic_unavailable() -> str | None:
    """None when ``railcosim.monolithic.run`` can be imported, else the reason."""
    try:
        fn = _run_function()
    except Exception as exc:  # missing or broken optional package
        return f"cannot import monolithic.run: {type(exc).__name__}: {exc}"
    if not callable(fn):
        return "monolithic.run is not callable"
    return None


def _units() -> dict[str, str]:
    """Units of the vehicle's monitored outputs (railcosim.vehicle_server.solver.MONITORED)."""
    from railcosim.vehicle_server.solver import MONITORED

    return {name: unit for name, (unit, _) in MONITORED.items()}


def write_monolithic(scenario: Any, path: str | Path, *, overwrite: bool = False,
                     claim: ResultsClaim | None = None, **options: Any) -> Path:
    """Run the monolithic reference of ``scenario`` (a :class:`railcosim.railway.scenario.Scenario`)
    and write it to ``path``; ``options`` go to ``monolithic.run``. The file is claimed
    first (``claim``, the caller's, or here: a
    :class:`~railcosim.master.results.ResultsFileError` if it exists unless ``overwrite``),
    so a refusal does not come after the computation."""
    reason = monolithic_unavailable()
    if reason is not None:
        raise RuntimeError(reason)
    if scenario.vehicle is None or scenario.soil is None:
        raise RuntimeError(
            "the monolithic reference integrates the bundled vehicle and soil models in this "
            "process: it needs a scenario whose solvers are the bundled ones spawned here "
            "(no [endpoints] vehicle/soil, soil solver 'builtin')")
    with contextlib.ExitStack() as stack:
        if claim is None:
            claim = stack.enter_context(ResultsClaim(path, overwrite=overwrite))
        claim.acquire()
        return _compute_and_write(scenario, Path(path), claim, options)


def _compute_and_write(scenario: Any, path: Path, claim: ResultsClaim,
                       options: dict[str, Any]) -> Path:
    from railcosim.master.progress import ProgressBar

    w0 = time.perf_counter()
    bar = ProgressBar(scenario.run.n_steps, label="monolithic reference")  # on a terminal
    bar.phase("assembling the coupled model")
    try:
        res = _run_function()(scenario, **{"progress": bar.update, **options})
    finally:
        bar.close()
    wall = time.perf_counter() - w0
    log.info("monolithic reference of %s in %.1f s", scenario.run_name, wall)
    with deferred():  # an interrupt now waits: the file is written whole or not at all
        return _write(scenario, path, claim, res, wall)


def _write(scenario: Any, path: Path, claim: ResultsClaim, res: Any, wall: float) -> Path:
    return write_reference(
        path,
        claim=claim,
        kind="monolithic",
        config=scenario.cosim_config().to_mapping(),
        scenario=scenario.to_mapping(),
        time=res.times,
        outputs=res.outputs,
        receiver_time=res.receiver_times,
        receiver_velocity=res.receiver_velocity,
        receiver_names=list(res.receiver_names),
        receiver_positions=res.receiver_positions,
        point_positions=res.point_positions,
        summary={"wall_time": wall, "microstep": res.microstep, "stats": dict(res.stats),
                 "info": dict(res.info)},
        units=_units(),
        source_text=getattr(scenario, "text", None),
    )


def _main() -> None:
    """``python -m railcosim.railway.reference SCENARIO [--soil-preset S] [-H H] -o FILE
    [--overwrite]``:
    the study's
    worker for one monolithic reference (a process of its own, like every study run)."""
    import logging as _logging
    import sys

    import click
    from railcosim.master.interrupts import RunInterrupted, interrupt_signals
    from railcosim.master.results import ResultsFileError

    from .run_messages import refusal_message
    from .scenario import SOIL_PRESETS, ScenarioError, load_scenario

    @click.command()
    @click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
    @click.option("--soil-preset", type=click.Choice(SOIL_PRESETS), default=None)
    @click.option("-H", "--macro-step", "macro_step", type=float, default=None)
    @click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), required=True)
    @click.option("--overwrite", is_flag=True, default=False)
    @click.pass_context
    def main(ctx: click.Context, scenario: Path, soil_preset: str | None,
             macro_step: float | None, out: Path, overwrite: bool) -> None:
        _logging.basicConfig(level=_logging.INFO, stream=sys.stderr,
                             format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        try:
            sc = load_scenario(scenario).with_overrides(soil=soil_preset, macro_step=macro_step)
        except ScenarioError as exc:
            raise click.UsageError(str(exc)) from None
        with interrupt_signals():
            try:
                write_monolithic(sc, out, overwrite=overwrite)
            except ResultsFileError as exc:
                raise click.UsageError(refusal_message(exc)) from None
            except RuntimeError as exc:
                raise click.ClickException(str(exc)) from None
            except RunInterrupted as exc:  # the study stopping its jobs
                click.echo(f"interrupted by {exc.signal_name}", err=True)
                ctx.exit(exc.exit_status)
        click.echo(f"monolithic reference: {out}")

    main()


if __name__ == "__main__":
    _main()
