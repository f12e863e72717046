"""The README's main job: scripts/main_job.py runs ``railcosim run scenarios/quick.toml``
then ``railcosim plot`` of its results.

In CI the command line it builds is checked against the real click command (every
option parsed and validated, the scenario parsed) without running the two-minute
job; the slow test runs it for real and checks the summary and the figures.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from railcosim.railway import cli
from railcosim.railway.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))

import main_job  # noqa: E402  (scripts/ is not a package)


def test_main_job_command_is_a_valid_run_of_the_quick_scenario(tmp_path):
    args, out = main_job.results_path([], root=tmp_path)
    assert (args, out) == (["--out", "results/quick/main-job.h5"], "results/quick/main-job.h5")
    argv = ["run", main_job.SCENARIO, *args]
    ctx = cli.main.make_context("railcosim", list(argv))
    cmd = cli.main.get_command(ctx, "run")
    assert cmd is not None and "unavailable" not in (cmd.help or "")
    sub = cmd.make_context("run", argv[1:], parent=ctx)  # types, choices, files
    assert sub.params["out"] == Path("results/quick/main-job.h5")
    sc = load_scenario(ROOT / main_job.SCENARIO)
    assert (sc.run.coupling, sc.run.scheme, sc.run.macro_step) == ("x-t", "gauss-seidel", 1e-3)
    assert sc.vehicle.sleeper.n_coupling == 81 and sc.soil_name == "soft"
    # A user's own results file is kept, and the figures go beside it.
    assert main_job.results_path(["--scheme", "jacobi", "-o", "x.h5"]) == (
        ["--scheme", "jacobi", "-o", "x.h5"], "x.h5")
    assert main_job.results_path(["--out=y.h5"])[1] == "y.h5"


def test_a_rerun_of_the_main_job_writes_a_new_file_beside_the_first(tmp_path):
    (tmp_path / "results" / "quick").mkdir(parents=True)
    (tmp_path / "results/quick/main-job.h5").write_bytes(b"earlier results")
    assert main_job.results_path([], root=tmp_path)[1] == "results/quick/main-job-2.h5"
    (tmp_path / "results/quick/main-job-2.h5").write_bytes(b"")
    assert main_job.default_out(tmp_path) == "results/quick/main-job-3.h5"


@pytest.mark.slow
def test_quick_scenario_runs_and_plots(tmp_path):
    """The main job's two commands on the quick scenario (about two minutes on 2 cores)."""
    out = tmp_path / "quick.h5"
    base = [sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING"]
    r = subprocess.run([*base, "run", str(ROOT / main_job.SCENARIO), "-o", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "quick: completed (700/700 macro steps)" in r.stdout
    from railcosim.railway.indicators import ppv_of
    from railcosim.railway.results_reader import read_results

    res = read_results(out)
    ppv = ppv_of(res).ppv_z
    assert np.all(np.diff(ppv[1:]) < 0)  # beyond the footprint (1.3 m), PPV falls
    r = subprocess.run([*base, "plot", str(out), "-d", str(tmp_path / "fig")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "fig").glob("*.png"))) == 5
