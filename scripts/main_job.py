#!/usr/bin/env python3
"""Run the main job in the project's own environment: ``python3 scripts/main_job.py [options]``.

Creates .venv if needed, installs the project into it (with the ``plots``
extra), then runs the main job: the quick scenario of the paper's case,

    railcosim run scenarios/quick.toml [options]   -> results/quick/main-job.h5
    railcosim plot <that file>                      -> results/quick/figures/

both solver servers spawned locally on free loopback ports and stopped
afterwards; the summary (PPV vs distance, peak forces, energy residual, wall
time split, stability verdict) is printed. Options are those of
``railcosim run`` (see ``railcosim run --help``), e.g.
``python3 scripts/main_job.py --scheme jacobi --coupling x-x``; ``-o FILE``
changes the results file (relative to the project root; the figures go
beside it). A rerun writes ``main-job-2.h5``, ``main-job-3.h5``, ... beside the
first: results are never replaced.
"""

from __future__ import annotations

import sys
from pathlib import Path

from _env import BIN, ROOT, ensure_env, run

SCENARIO = "scenarios/quick.toml"
DEFAULT_OUT = "results/quick/main-job.h5"
EXIT_UNSTABLE = 3  # railcosim.railway.run_command: the run finished, the alarm found it unstable


def default_out(root: Path = ROOT) -> str:
    """``DEFAULT_OUT``, or when an earlier main job left it, the first free
    ``main-job-<n>.h5`` beside it: a rerun never replaces results (``railcosim run``
    refuses an existing file unless ``--overwrite``)."""
    base = Path(DEFAULT_OUT)
    candidate, n = base, 1
    while (root / candidate).exists():
        n += 1
        candidate = base.with_name(f"{base.stem}-{n}{base.suffix}")
    return candidate.as_posix()


def results_path(args: list[str], root: Path = ROOT) -> tuple[list[str], str]:
    """The arguments with ``--out`` added when absent (:func:`default_out`), and the
    results path."""
    for i, a in enumerate(args):
        if a in ("-o", "--out") and i + 1 < len(args):
            return args, args[i + 1]
        if a.startswith("--out="):
            return args, a.split("=", 1)[1]
    out = default_out(root)
    return [*args, "--out", out], out


if __name__ == "__main__":
    ensure_env("plots")
    args, out = results_path(sys.argv[1:])
    rc = run([str(BIN / "railcosim"), "run", SCENARIO, *args])
    path = Path(out) if Path(out).is_absolute() else ROOT / out  # commands run in ROOT
    if rc in (0, EXIT_UNSTABLE) and path.exists():
        figures = path.parent / ("figures" if path.stem == "main-job" else f"figures-{path.stem}")
        plot_rc = run([str(BIN / "railcosim"), "plot", str(path), "--out-dir", str(figures)])
        rc = rc or plot_rc
    sys.exit(rc)
