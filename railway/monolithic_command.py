"""``railcosim monolithic SCENARIO [-o FILE] [--soil-preset NAME]``: the monolithic reference.

The command of :mod:`railcosim.monolithic` in ``railcosim``'s command line
(:data:`railcosim.railway.cli.COMMANDS`); ``railcosim study`` computes the same reference
through :mod:`railcosim.railway.reference`, once per soil.
"""

from __future__ import annotations

import logging
from pathlib import Path

import click
from railcosim.protocol.errors import SetupError, SolverError

from .renamed_option import renamed_option

__all__ = ["default_path", "monolithic_command"]

log = logging.getLogger(__name__)


def default_path(scenario) -> Path:
    """The scenario's results template filled in for the monolithic run ("<soil>-monolithic")."""
    r = scenario.run
    name = f"{scenario.soil_name}-monolithic"
    return Path(scenario.outputs.results.format(
        scenario=scenario.name, name=name, coupling="monolithic", scheme="monolithic",
        macro_step=f"{r.macro_step:g}", soil=scenario.soil_name, order=0,
        integrator="monolithic", iteration="none", mapping="none", variant="",
    ))


@click.command("monolithic")
@click.argument("scenario", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Results file (HDF5). Default: the scenario's results template with "
                   "name '<soil>-monolithic'.")
@click.option("--soil-preset", "soil", type=click.Choice(["soft", "medium", "hard"]),
              default=None, help="Soil material preset (paper Table 3) instead of the "
                                 "scenario's soil.material.")
@click.option("--microstep", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Microstep of the monolithic trapezoidal rule (s); default 2.5e-5, "
                   "rounded down to divide the macro step.")
@click.option("--linear-solver", "linear_solver", type=click.Choice(["auto", "pcg", "direct"]),
              default="auto", show_default=True, help="Linear solver of the soil block.")
@click.option("--overwrite", is_flag=True, default=False,
              help="Replace the results file if it exists [default: refuse it, exit 2, "
              "before computing].")
@renamed_option("--soil", "--soil-preset", what="the soil material preset")
@renamed_option("--soil-solver", "--linear-solver", what="the soil block's linear solver")
def monolithic_command(scenario: str, out: str | None, soil: str | None,
                       microstep: float | None, linear_solver: str, overwrite: bool) -> None:
    """Integrate SCENARIO's vehicle/track and soil together (interface solved exactly)."""
    from railcosim.master.results import ResultsFileError
    from railcosim.monolithic.reference import DEFAULT_MICROSTEP, run
    from railcosim.monolithic.results import write_results

    from .run_messages import refusal_message
    from .scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        if soil is not None:
            sc = sc.with_overrides(soil=soil)
        path = Path(out) if out is not None else default_path(sc)
        if path.exists() and not overwrite:  # refused before the computation, not after
            raise ResultsFileError("exists", details={"path": str(path), "reason": "exists"})
        res = run(sc, microstep=DEFAULT_MICROSTEP if microstep is None else microstep,
                  soil_solver=linear_solver)
        if overwrite:  # the writer creates its file exclusively
            path.unlink(missing_ok=True)
        write_results(path, res, sc)
    except ResultsFileError as exc:
        raise click.UsageError(refusal_message(exc, other="another file with --out")) from None
    except (SetupError, SolverError) as exc:
        raise click.ClickException(str(exc)) from exc
    gm = res.output("lower", "ground_motion")
    mid = (gm.shape[1] - 1) // 2
    click.echo(
        f"monolithic {sc.name} ({sc.soil_name}): {res.n_done} steps of "
        f"{sc.run.macro_step:g} s, microstep {res.microstep:.4g} s, "
        f"{res.stats['wall_time']:.1f} s wall; peak soil velocity under the mid sleeper "
        f"{abs(gm[:, mid, 1]).max() * 1e3:.4g} mm/s, peak contact force "
        f"{res.output('upper', 'contact_force').max() / 1e3:.4g} kN -> {path}"
    )
