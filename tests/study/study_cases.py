"""Runs of the CI-size scenario shared by the study tests (imported by name; no conftest).

Each run goes through the production path — :func:`master.run_command.execute_run`
(Cosimulation + ResultsWriter + the scenario's instability alarm) — with the real
vehicle and soil solvers in-process (:class:`protocol.local.LocalEndpoint`: same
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

from master.reference import monolithic_unavailable, write_monolithic
from master.results_reader import Results, read_results
from master.run_command import execute_run
from master.scenario import Scenario, load_scenario, parse_scenario
from protocol.local import LocalEndpoint
from soil_server.solver import SoilSolver
from vehicle_server.solver import VehicleSolver

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
CI = SCENARIOS / "ci.toml"

_DIR = Path(tempfile.mkdtemp(prefix="railcosim-study-tests-"))
atexit.register(shutil.rmtree, _DIR, True)


def ci_scenario(integrator: str = "explicit") -> Scenario:
    """The CI scenario, with the soil's integrator swapped when asked (same file otherwise)."""
    if integrator == "explicit":
        return load_scenario(CI)
    text = CI.read_text()
    old = 'kind = "explicit"'
    if text.count(old) != 1:
        raise RuntimeError(f"{CI} no longer has exactly one {old!r}")
    return parse_scenario(text.replace(old, f'kind = "{integrator}"'), source=str(CI), name="ci")


@functools.cache
def ci_run(coupling: str, scheme: str, H: float, soil: str = "soft", *,
           integrator: str = "explicit", keep_going: bool = False) -> Results:
    """One run of the CI scenario (cached), read back from its results file."""
    sc = ci_scenario(integrator).with_overrides(coupling=coupling, scheme=scheme,
                                                macro_step=H, soil=soil)
    path = _DIR / f"{sc.run_name}-{integrator}{'-kg' if keep_going else ''}.h5"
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
