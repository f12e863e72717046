"""``railcosim plot RESULTS...``: the paper's figures (Figs. 7-11) from results files.

RESULTS are results files or directories (every ``*.h5`` in them, e.g. a
study's output directory). Which run goes in which panel:
:mod:`railcosim.railway.figures`; drawing: :mod:`railcosim.railway.plots`. Each figure is written
as PNG and PDF into ``--out-dir`` (default: ``figures/`` beside the first
file).
"""

from __future__ import annotations

from pathlib import Path

import click
from railcosim.protocol.errors import CosimError, InvalidArgument

__all__ = ["collect_results", "plot_command"]


def collect_results(paths: tuple[Path, ...]) -> list[Path]:
    """Files as given, directories expanded to their ``*.h5`` files (sorted)."""
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.glob("*.h5"))
            if not found:
                raise click.UsageError(f"{p}: no *.h5 results files in this directory")
            files.extend(found)
        else:
            files.append(p)
    return files


@click.command("plot")
@click.argument("results", nargs=-1, required=True,
                type=click.Path(exists=True, path_type=Path))
@click.option("-d", "--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for the figures [default: figures/ beside the first file].")
@click.option("--format", "formats", multiple=True, type=click.Choice(["png", "pdf", "svg"]),
              default=("png", "pdf"), show_default=True, help="Output formats (repeatable).")
@click.option("--dpi", type=click.IntRange(min=20), default=150, show_default=True)
def plot_command(results: tuple[Path, ...], out_dir: Path | None, formats: tuple[str, ...],
                 dpi: int) -> None:
    """Draw the paper's figures 7 to 11 from results files (PNG and PDF)."""
    from .figures import build_figures
    from .plots import PlotsUnavailableError, save_figure
    from .results_reader import read_results

    files = collect_results(results)
    try:
        runs = [read_results(p) for p in files]
        figs = build_figures(runs)
    except PlotsUnavailableError as exc:
        raise click.ClickException(str(exc)) from None
    except (CosimError, InvalidArgument) as exc:  # not a results file, missing outputs
        raise click.ClickException(str(exc)) from None
    target = out_dir or files[0].parent / "figures"
    for name, fig in figs.items():
        for p in save_figure(fig, target / name, formats, dpi=dpi):
            click.echo(f"written: {p}")
