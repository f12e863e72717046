"""``railcosim stability SCENARIO``: the stability map of a scenario, before any run.

::

    railcosim stability scenarios/ci.toml [-H 1e-3 -H 5e-4 ...] [--scheme jacobi ...]
        [--coupling x-t --coupling x-x] [--soil-integrator explicit --soil-integrator hht]
        [--order 0] [--max-steps N] [-o table.csv] [--figure map.png]

The spectral radius rho of the linearised, non-iterative co-simulation map, its growth
rate sigma = ln(rho)/H, the dominant frequency and the verdict, for every combination
of the options given (default: the scenario's H, half and twice it; both schemes,
both couplings, both soil integrators); :mod:`.stability_map` says what the map is of
and how it is computed. Rows are printed as they are done. ``--figure`` needs
matplotlib (the 'plots' extra); without ``--figure`` the command does not.

Exit status: 0 the map computed (whatever its verdicts), 2 bad usage (an unknown
scheme, coupling or integrator, H <= 0, an order other than 0, a bad scenario, the
'plots' extra missing for ``--figure``: checked before any computation).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import click

from .scenario import ScenarioError

__all__ = ["stability_command"]

#: The option that sets each field a StabilityMapError names.
FLAGS = {"macro_step": "-H", "scheme": "--scheme", "coupling": "--coupling",
         "integrator": "--soil-integrator", "order": "--order", "max_steps": "--max-steps"}


@click.command("stability")
@click.argument("scenario", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-H", "--macro-step", "macro_steps", type=float, multiple=True,
              help="Macro step (s), repeatable [default: the scenario's H, H/2 and 2H].")
@click.option("--scheme", "schemes", multiple=True,
              help="jacobi | gauss-seidel, repeatable [default: both].")
@click.option("--coupling", "couplings", multiple=True,
              help="x-t | x-x, repeatable [default: both].")
@click.option("--soil-integrator", "integrators", multiple=True,
              help="explicit | hht, repeatable [default: both].")
@click.option("--order", type=int, default=None,
              help="Input order; the map is of zeroth-order hold: 0 only "
                   "[default: the scenario's].")
@click.option("--max-steps", type=int, default=200_000, show_default=True,
              help="Macro steps one row may apply before its verdict is 'unresolved'.")
@click.option("-o", "--out", "out", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Write the table as CSV.")
@click.option("--figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Draw sigma against H per combination (needs the 'plots' extra).")
def stability_command(scenario: Path, macro_steps: tuple[float, ...], schemes: tuple[str, ...],
                      couplings: tuple[str, ...], integrators: tuple[str, ...],
                      order: int | None, max_steps: int, out: Path | None,
                      figure: Path | None) -> None:
    """Spectral radius of SCENARIO's linearised co-simulation map, before any run."""
    from .stability_map import (
        StabilityMapError,
        StabilityRow,
        format_header,
        format_row,
        stability_map,
    )

    if figure is not None and importlib.util.find_spec("matplotlib") is None:
        raise click.BadParameter(
            "drawing the figure needs matplotlib, the optional extra 'plots': "
            "pip install 'railcosim[plots]' (or leave --figure out)", param_hint="--figure")
    started = []

    def echo(row: StabilityRow) -> None:  # rows as they are done, the header first
        if not started:
            started.append(True)
            click.echo(format_header())
        click.echo(format_row(row))

    try:
        table = stability_map(
            scenario, macro_steps=macro_steps or None, schemes=schemes or None,
            couplings=couplings or None, integrators=integrators or None, order=order,
            max_steps=max_steps, on_row=echo)
    except StabilityMapError as exc:
        raise click.BadParameter(exc.message.partition(": ")[2] or exc.message,
                                 param_hint=FLAGS.get(exc.field, exc.field)) from None
    except ScenarioError as exc:
        raise click.UsageError(str(exc)) from None
    unstable = [r for r in table.rows if r.verdict == "unstable"]
    unresolved = [r for r in table.rows if r.verdict == "unresolved"]
    click.echo(f"{len(table.rows)} combinations: {len(unstable)} unstable, "
               f"{len(unresolved)} unresolved (unstable: sigma > {table.resolution:g} 1/s; "
               f"the neutral drift modes at 0 Hz left out of rho); "
               f"{sum(r.seconds for r in table.rows):.1f} s")
    if table.iterated:
        click.echo("note: the scenario iterates each macro step ([iteration]); the map is of "
                   "the non-iterative coupling")
    if out is not None:
        click.echo(f"table -> {table.write_csv(out)}")
    if figure is not None:
        click.echo(f"figure -> {table.figure(figure)}")
