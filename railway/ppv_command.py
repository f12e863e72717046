"""``railcosim ppv RESULTS``: ground-vibration indicators from a results file's receivers.

Prints, and writes as CSV (:mod:`railcosim.railway.ppv` formats), per receiver distance
from the track centre line:

* PPV = max|v_z| (paper Eq. 6b) and PPV_tot = max||v|| (Eq. 6a);
* the effective velocity KB_Fmax (DIN 4150-2: KB-weighted, "Fast" running RMS,
  tau = 0.125 s) of v_z;
* one-third-octave velocity levels of v_z (dB re 1e-9 m/s, IEC 61260-1 bands)
  from ``--f-lo`` up to the highest band below the Nyquist frequency of the
  receiver sampling.

Written: the PPV table to ``-o/--out`` (also ``--csv``), the band levels to
``--bands-csv``; defaults ``<results>-ppv.csv`` and ``<results>-bands.csv`` beside the file.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from railcosim.protocol.errors import CosimError, InvalidArgument

__all__ = ["ppv_command"]


@click.command("ppv")
@click.argument("results", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--out", "--csv", "csv_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="The PPV table (CSV) [default: RESULTS stem + '-ppv.csv'].")
@click.option("--bands-csv", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="One-third-octave CSV [default: RESULTS stem + '-bands.csv'].")
@click.option("--f-lo", type=click.FloatRange(min=0, min_open=True), default=1.0,
              show_default=True, help="Lowest one-third-octave band (Hz).")
def ppv_command(results: Path, csv_path: Path | None, bands_csv: Path | None,
                f_lo: float) -> None:
    """PPV max|v_z| and max||v|| vs distance, KB_Fmax and one-third-octave levels."""
    from .indicators import bands_of, ppv_of
    from .ppv import write_bands_csv, write_ppv_csv
    from .results_reader import read_results

    try:
        res = read_results(results)
        table = ppv_of(res)
        bands = bands_of(res, f_lo=f_lo)
    except (CosimError, InvalidArgument) as exc:  # not a results file, no receivers
        raise click.ClickException(str(exc)) from None
    csv_path = csv_path or results.with_name(f"{results.stem}-ppv.csv")
    bands_csv = bands_csv or results.with_name(f"{results.stem}-bands.csv")
    write_ppv_csv(csv_path, table)
    names = [f"y={d:g}m" for d in table.distance]
    write_bands_csv(bands_csv, bands, names)
    flag = " (UNSTABLE run)" if res.unstable else ""
    what = (f"{res.label} {res.coupling.upper()}" if res.kind == "cosimulation"
            else f"{res.kind} reference (one coupled system, no co-simulation)")
    click.echo(f"{results}: {what}, {res.soil} soil, status {res.status}{flag}")
    click.echo("   d (m)   PPV max|v_z| (mm/s)   PPV_tot max||v|| (mm/s)   KB_Fmax (mm/s)")
    for d, a, b, c in table.rows():
        click.echo(f" {d:7.2f}   {1e3 * a:19.4g}   {1e3 * b:23.4g}   {1e3 * c:14.4g}")
    lv = bands.level
    peak = np.argmax(np.where(np.isfinite(lv), lv, -np.inf), axis=0)
    click.echo(f"one-third-octave bands {bands.nominal[0]:g}-{bands.nominal[-1]:g} Hz; loudest "
               "band per receiver:")
    for j, d in enumerate(table.distance):
        i = int(peak[j])
        click.echo(f" {d:7.2f} m: {bands.nominal[i]:g} Hz, {lv[i, j]:.1f} dB re 1e-9 m/s")
    click.echo(f"written: {csv_path}, {bands_csv}")
