"""Resuming a killed run from its checkpoint: the run rebuilt exactly, then continued.

A run with checkpoints (``railcosim run ... --checkpoint-every N``, ``[run]
checkpoint_every``, ``railcosim.run(..., checkpoint_every=N)``) stores in each checkpoint
(:mod:`railcosim.master.checkpoint`) what is needed to start it again
(:func:`railcosim.railway.runs.resume_data`):
the scenario file's text as it was read, and the values of every option the run was given
(coupling, scheme, H, order, soil preset and integrator, iteration, endpoints, the soil
solver, ``keep_going``). :func:`resume` parses that text again, applies those options,
checks that this gives the very configuration the checkpoint was taken of, starts or
connects the servers as the run did (``vehicle_endpoint`` / ``soil_endpoint``: other
running servers instead, say when a machine died), and goes on from the checkpoint in
the same results file; then it writes the report as ``railcosim run`` does.

Refusals, each before anything changes: no checkpoint beside the file, a checkpoint that
cannot be read, one of another results file or configuration
(:class:`~railcosim.master.checkpoint.CheckpointError`), a results file that cannot be
opened or does not match (:class:`~railcosim.master.results.ResultsResumeError`), and a
server that cannot import a state (:class:`~railcosim.protocol.errors.CapabilityMismatch`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from railcosim.master.checkpoint import (
    Checkpoint,
    CheckpointError,
    checkpoint_path,
    read_checkpoint,
)

from .runs import RESUME_DATA_VERSION, execute_run, report
from .scenario import Scenario, ScenarioError, parse_scenario

__all__ = ["resume", "resume_run", "scenario_of"]

def scenario_of(ck: Checkpoint, path: Path, *, vehicle_endpoint: str | None = None,
                soil_endpoint: str | None = None) -> Scenario:
    """The scenario of the checkpoint's run, rebuilt from its :func:`resume_data` and
    checked against the configuration the checkpoint holds; ``path``: the checkpoint."""
    from railcosim.master.results import attr_json

    app = ck.application
    if not (isinstance(app, Mapping) and app.get("version") == RESUME_DATA_VERSION
            and isinstance(app.get("scenario_text"), str)):
        raise CheckpointError(
            f"checkpoint {path} holds no scenario to start the run again from (not written "
            "by `railcosim run`, or by another version)",
            details={"path": str(path), "reason": "format"})
    over = dict(app.get("overrides") or {})
    if vehicle_endpoint is not None:
        over["vehicle_endpoint"] = vehicle_endpoint
    if soil_endpoint is not None:
        over["soil_endpoint"] = soil_endpoint
    soil_solver = str(app.get("soil_solver", "builtin"))
    try:
        sc = parse_scenario(app["scenario_text"], source=app.get("scenario_source"),
                            name=app.get("scenario_name"), soil_solver=soil_solver,
                            vehicle_endpoint=over.get("vehicle_endpoint"),
                            soil_endpoint=over.get("soil_endpoint"))
        sc = sc.with_overrides(**{k: v for k, v in over.items() if v is not None},
                               soil_solver=soil_solver)
    except ScenarioError as exc:
        raise CheckpointError(f"checkpoint {path}: its scenario does not parse here: {exc}",
                              details={"path": str(path), "reason": "mismatch"}) from None
    if attr_json(sc.cosim_config().to_mapping()) != ck.config:
        raise CheckpointError(
            f"checkpoint {path}: its scenario, parsed here, does not give the configuration "
            "the run had (another railcosim version's defaults?)",
            details={"path": str(path), "reason": "mismatch"})
    return sc


def resume_run(results: str | Path, *, vehicle_endpoint: str | None = None,
               soil_endpoint: str | None = None, progress: bool | None = False,
               security: dict[str, Any] | None = None, wait: float | None = None,
               references: tuple[str | Path, ...] = ()) -> tuple[Any, Any]:
    """Continue the run whose results file is ``results`` from its checkpoint (module doc);
    its :class:`~railcosim.master.cosimulation.RunResult` and report (written into the
    file, as ``railcosim run`` writes it). ``vehicle_endpoint`` / ``soil_endpoint``: running
    servers to use instead of the run's own."""
    from railcosim.master.results import ResultsClaim

    path = Path(results)
    ck_path = checkpoint_path(path)
    ck = read_checkpoint(ck_path)
    if Path(ck.results).name != path.name:
        raise CheckpointError(
            f"checkpoint {ck_path} is of the results file {ck.results}, not {path}",
            details={"path": str(ck_path), "reason": "mismatch"})
    sc = scenario_of(ck, ck_path, vehicle_endpoint=vehicle_endpoint,
                     soil_endpoint=soil_endpoint)
    app = ck.application
    with ResultsClaim(path, overwrite=True) as claim:
        result = execute_run(sc, path, keep_going=bool(app.get("keep_going")), wait=wait,
                             progress=progress, security=security,
                             soil_solver=str(app.get("soil_solver", "builtin")), claim=claim,
                             checkpoint_every=app.get("checkpoint_every"), resume_from=ck)
        rep = report(sc, path, tuple(Path(p) for p in references))
    return result, rep


def resume(results: str | Path, *, vehicle_endpoint: str | None = None,
           soil_endpoint: str | None = None, progress: bool | None = False) -> Any:
    """``railcosim.resume``: :func:`resume_run`, then the results read back
    (:func:`railcosim.railway.results_reader.read_results`), as ``railcosim.run`` returns
    them."""
    from .results_reader import read_results

    resume_run(results, vehicle_endpoint=vehicle_endpoint, soil_endpoint=soil_endpoint,
               progress=progress)
    return read_results(results)
