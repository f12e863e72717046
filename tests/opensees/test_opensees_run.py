"""``railcosim run SCENARIO --soil ENDPOINT`` with a running OpenSees soil server, and
``--soil-solver opensees`` (the master spawns it).

The user's route: the OpenSees server is started by hand (here: spawned by the
test), the master is the unchanged ``railcosim run`` in a subprocess, the
scenario is the OpenSees soil's own CI scenario (examples/opensees_soil/ci.toml:
scenarios/ci.toml with a ``[soil]`` section in the OpenSees soil's schema),
which the application sends to the server as it is; the coupling points reach
the soil from the vehicle, through the master.

* CI: that scenario on a smaller soil box (half-width 3.6 m, depth 3 m:
  4158 DOF) and 50 macro steps (the wheel reaches the coupling zone at
  ~46 ms): the run completes, the results file names the OpenSees server and
  its rollback = false; the server is left running, its session finalized.
* A typo in a ``[soil]`` key is the server's to find (the application does
  not know its schema): exit status 2 with ``ci.toml:LINE: soil.box.margn_x:``
  before any step.
* slow (by hand): the scenario as shipped (14,850 DOF, 240 steps) against
  scenarios/ci.toml with the built-in soil: PPV at every receiver within 5 %
  (measured 3.4 % under the track, 0.2 % at 6 m; 36 s of soil time against 0.12 s).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from opensees_cases import ROOT, needs_opensees, spawn_opensees

pytestmark = needs_opensees

CI = ROOT / "examples" / "opensees_soil" / "ci.toml"
SMALL_BOX = [("half_width = 8.0", "half_width = 3.6"), ("depth = 5.0", "depth = 3.0"),
             ("receiver_distances = [0.0, 1.2, 2.4, 3.6, 4.8, 6.0]",
              "receiver_distances = [0.0, 1.2, 2.4, 3.6]")]
CLI = [sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING"]


def _variant(tmp_path: Path, replacements: list[tuple[str, str]]) -> Path:
    text = CI.read_text()
    for old, new in replacements:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    p = tmp_path / "ci.toml"
    p.write_text(text)
    return p


def _run(scenario: Path, out: Path, soil: str | None,
         timeout: float) -> subprocess.CompletedProcess[str]:
    argv = [*CLI, "run", str(scenario), "-o", str(out), "--no-progress"]
    if soil is not None:
        argv += ["--soil", soil, "--wait-for-servers", "60"]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_railcosim_run_with_a_running_opensees_server(tmp_path):
    from railcosim.protocol.client import SolverClient
    from railcosim.railway.results_reader import read_results

    scenario = _variant(tmp_path, [*SMALL_BOX, ("t_end = 0.24", "t_end = 0.05")])
    out = tmp_path / "run.h5"
    with spawn_opensees() as (soil, proc):
        r = _run(scenario, out, soil, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        assert proc.poll() is None  # a remote server is not the master's to stop
        with SolverClient(soil, "check") as c:
            assert c.ping().result["state"] == "FINALIZED"
    assert "completed (50/50 macro steps)" in r.stdout, r.stdout
    res = read_results(out)
    assert res.status == "completed"
    lower = res.solvers["lower"]
    caps = lower["hello"]["capabilities"]
    assert caps["name"] == "opensees-soil" and caps["rollback"] is False
    assert set(caps["model_schema"]["properties"]) >= {"material", "box", "analysis"}
    conf = lower["configure"]
    assert conf["info"]["n_dofs"] == 4158
    assert conf["info"]["footprint_nodes"] == [3] * 21  # one footprint per vehicle sleeper
    gm = res.outputs["lower"]["ground_motion"]
    assert np.all(np.isfinite(gm)) and np.abs(gm).max() > 0.0


def test_railcosim_run_spawns_the_opensees_soil_with_soil_solver_flag(tmp_path):
    """``--soil-solver opensees``: the master spawns the OpenSees server itself (from the
    checkout, whatever the working directory) and stops it afterwards. Ten macro steps
    on the small box: the route, not the physics (the test above checks those)."""
    from railcosim.railway.results_reader import read_results

    scenario = _variant(tmp_path, [*SMALL_BOX, ("t_end = 0.24", "t_end = 0.01")])
    out = tmp_path / "run.h5"
    argv = [*CLI, "run", str(scenario), "-o", str(out), "--no-progress",
            "--soil-solver", "opensees"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "completed (10/10 macro steps)" in r.stdout, r.stdout
    res = read_results(out)
    assert res.solvers["lower"]["hello"]["capabilities"]["name"] == "opensees-soil"
    assert res.solvers["lower"]["configure"]["info"]["n_dofs"] == 4158
    assert (tmp_path / "run.h5.soil.log").exists()


def test_a_typo_in_soil_is_refused_by_the_server_with_its_line(tmp_path):
    """The application sends [soil] as written; the spawned server's validate (or
    configure) names ``model.box.margn_x`` and the application maps it back to the key
    and its line: a usage error (exit 2) before any macro step."""
    scenario = _variant(tmp_path, [*SMALL_BOX, ("margin_x = 3.0", "margn_x = 3.0")])
    line = next(i for i, text in enumerate(scenario.read_text().splitlines(), 1)
                if text.startswith("margn_x"))
    out = tmp_path / "run.h5"
    argv = [*CLI, "run", str(scenario), "-o", str(out), "--no-progress",
            "--soil-solver", "opensees"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    assert f"ci.toml:{line}: soil.box.margn_x: " in r.stderr, r.stderr[-3000:]
    assert "unknown key" in r.stderr and "margin_x" in r.stderr
    assert "macro steps" not in r.stdout, r.stdout


@pytest.mark.slow
def test_ci_scenario_with_opensees_matches_builtin_ppv(tmp_path):
    """The OpenSees CI scenario as shipped (14,850 DOF, 240 steps) against scenarios/ci.toml
    on the built-in soil: minutes on two busy cores."""
    from railcosim.railway.results_reader import read_results

    paths = {"opensees": tmp_path / "opensees.h5", "builtin": tmp_path / "builtin.h5"}
    log = tmp_path / "opensees.log"
    with spawn_opensees("--log-level", "DEBUG", log_file=log) as (soil, proc):
        r = _run(CI, paths["opensees"], soil, timeout=7200)
        assert r.returncode == 0, (r.stderr[-3000:], proc.poll(), log.read_text()[-3000:])
    r = _run(ROOT / "scenarios" / "ci.toml", paths["builtin"], None, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    ppv = {}
    for name, p in paths.items():
        ppv[name] = np.abs(read_results(p).receivers.velocity[..., 2]).max(axis=0)
    err = np.abs(ppv["opensees"] / ppv["builtin"] - 1.0)
    print(f"PPV built-in {np.round(ppv['builtin'], 5)} m/s, OpenSees errors {np.round(err, 4)}")
    assert np.all(err < 0.05), err
