"""The paper's case at its own size (scenarios/paper.toml: 524,349 soil DOF), slow.

One ``railcosim run`` of the paper's reference configuration at H = 1e-3 s on the
three soils (Gauss-Seidel X-T, explicit soil): each completes stably, PPV falls with
distance beyond the sleeper footprint, and the stiffer the soil the smaller the
velocities (paper Table 3, §5). About 40 s per run on 2 cores (bench/bench_paper.py).

"Falls with distance" is the trend, not strict at every receiver: on soft soil the train
(83 m/s) outruns the shear and Rayleigh waves (c_s = 51 m/s), and the measured PPV has a
1 % bump between 8.4 and 10.8 m (0.1011 -> 0.1022 m/s) inside an overall fall from 0.146
m/s at 2.4 m to 0.077 m/s at 19.2 m. The test allows a rise of at most 2 % from one
receiver to the next and asks for the far receiver below 60 % of the first one outside
the footprint.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from railcosim.railway.indicators import ppv_of
from railcosim.railway.results_reader import read_results

PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper.toml"
CLI = [sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING"]


@pytest.mark.slow
def test_paper_scale_runs_on_the_three_soils(tmp_path):
    peaks = []
    for soil in ("soft", "medium", "hard"):
        out = tmp_path / f"{soil}.h5"
        r = subprocess.run([*CLI, "run", str(PAPER), "--soil-preset", soil, "-o", str(out),
                            "--no-progress"], capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stderr[-3000:]
        res = read_results(out)
        assert res.status == "completed" and res.verdict.stable
        t = ppv_of(res)
        p = t.ppv_z[t.distance > 1.3]  # outside the rigid footprint (half-width 1.3 m)
        assert np.all(p[1:] < 1.02 * p[:-1]), (soil, p)
        assert p[-1] < 0.6 * p[0], (soil, p)
        peaks.append(float(np.max(np.abs(res.mid_soil_velocity))))
    assert peaks[0] > peaks[1] > peaks[2], peaks
