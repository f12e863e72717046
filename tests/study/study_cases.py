"""Runs of the CI-size scenario shared by the study tests (imported by name; no conftest).

Each run goes through the production path — :func:`railcosim.railway.runs.execute_run`
(Cosimulation + ResultsWriter + the scenario's instability alarm) — with the real
vehicle and soil solvers in-process (:class:`railcosim.protocol.local.LocalEndpoint`: same
dispatch and codec as a server, no sockets, no process start), and is read back
from its results file. Results are cached for the whole pytest process, so the
paper tests and the plot/ppv tests share them; files live in a temporary
directory removed at exit.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.reference import monolithic_unavailable, write_monolithic
from railcosim.railway.results_reader import Results, read_results
from railcosim.railway.runs import execute_run
from railcosim.railway.scenario import Scenario, load_scenario, parse_scenario
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
CI = SCENARIOS / "ci.toml"

_DIR = Path(tempfile.mkdtemp(prefix="railcosim-study-tests-"))
atexit.register(shutil.rmtree, _DIR, True)


#: The run-out variant: 40 rigid-ground sleepers after the coupling zone instead of 8, so
#: the run goes on for 0.47 s instead of 0.24 s — about 0.33 s after the wheel has left
#: the coupling zone (at ~0.14 s), time for an instability to grow out of the pass.
#: Only the vehicle's rigid-ground end zone grows; the soil box and every physical
#: parameter are the CI scenario's.
RUN_OUT = (("n_end = 8", "n_end = 40"), ("t_end = 0.24", "t_end = 0.47"))


def ci_scenario(integrator: str = "explicit", run_out: bool = False) -> Scenario:
    """The CI scenario; the soil's integrator swapped and the run-out added when asked."""
    if integrator == "explicit" and not run_out:
        return load_scenario(CI)
    text = CI.read_text()
    edits = ((('kind = "explicit"', f'kind = "{integrator}"'),) + (RUN_OUT if run_out else ()))
    for old, new in edits:
        if text.count(old) != 1:
            raise RuntimeError(f"{CI} no longer has exactly one {old!r}")
        text = text.replace(old, new)
    return parse_scenario(text, source=str(CI), name="ci")


def ci_run(coupling: str, scheme: str, H: float, soil: str = "soft", *,
           integrator: str = "explicit", run_out: bool = False,
           keep_going: bool = False, iteration: str | None = None,
           order: int | None = None) -> Results:
    """One run of the CI scenario (cached), read back from its results file.

    ``iteration``: an acceleration (implicit coupling, railcosim.master.iteration) or None;
    ``order``: the input order (default the scenario's). However the arguments are
    spelled (``soil`` given or left out), one run is made once: its file is never
    written twice (a second write would be refused, as it should be).
    """
    return _ci_run(coupling, scheme, float(H), soil, integrator, run_out, keep_going,
                   iteration, order)


@functools.cache
def _ci_run(coupling: str, scheme: str, H: float, soil: str, integrator: str, run_out: bool,
            keep_going: bool, iteration: str | None, order: int | None) -> Results:
    sc = ci_scenario(integrator, run_out).with_overrides(coupling=coupling, scheme=scheme,
                                                         macro_step=H, soil=soil,
                                                         iteration=iteration, order=order)
    tag = (f"{integrator}{'-runout' if run_out else ''}{'-kg' if keep_going else ''}"
           f"{f'-{iteration}' if iteration else ''}{f'-k{order}' if order is not None else ''}")
    path = _DIR / f"{sc.run_name}-{tag}.h5"
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    execute_run(sc, path, keep_going=keep_going, progress=False, endpoints=eps)
    return read_results(path)


@functools.cache
def ci_monolithic(soil: str = "soft", H: float = 1e-4) -> Results:
    """The monolithic reference of the CI scenario (cached) on the macro grid H; skips the
    calling test when the monolithic package is not there."""
    reason = monolithic_unavailable()
    if reason is not None:
        import pytest

        pytest.skip(f"monolithic reference unavailable: {reason}")
    sc = ci_scenario().with_overrides(soil=soil, macro_step=H)
    return read_results(write_monolithic(sc, _DIR / f"{soil}-monolithic-H{H:g}.h5"))
