"""``railcosim run SCENARIO``: one co-simulation of a scenario file, end to end.

::

    railcosim run scenarios/quick.toml [--coupling x-t|x-x] [--scheme jacobi|gauss-seidel]
        [-H 1e-3] [--order 0|1|2] [--soil-preset soft|medium|hard]
        [--soil-integrator explicit|hht] [--soil-solver builtin|opensees] [-o FILE]
        [--iteration none|constant|aitken|iqn-ils]
        [--vehicle tcp://host:5601] [--soil tcp://host:5602] [--wait-for-servers S]
        [--keep-going] [--reference FILE ...] [--monolithic] [--overwrite]
        [--checkpoint-every N]

1. The scenario is parsed once (:func:`railcosim.railway.scenario.load_scenario`) and the
   flags applied (:meth:`Scenario.with_overrides`); a malformed scenario or
   flag is a usage error naming the key and the file line, before any
   process starts.
2. Solvers: an endpoint (flag, else ``[endpoints]``) is a remote server,
   driven and left running; without one the server is spawned here on a free
   loopback port (the soil: this project's, or ``--soil-solver opensees``) and
   stopped afterwards, also on Ctrl-C or a failure
   (:mod:`railcosim.master.servers`); spawned servers' logs go beside the results file
   (``<results>.vehicle.log``, ``.soil.log``). ``[endpoints]``
   ``connect_timeout`` bounds the handshake (an unreachable endpoint fails
   within it, naming it), ``step_timeout`` every call.
3. The run (:class:`railcosim.master.cosimulation.Cosimulation`) with the instability
   alarm of ``[alarm]`` (progress bar with ETA and the live verdict); an
   unstable run stops early unless ``--keep-going`` (or ``alarm.keep_going``).
4. One HDF5 file (:mod:`railcosim.master.results`), then the summary
   (:mod:`railcosim.railway.run_report`) printed and written into ``/statistics``, the
   PPV CSV of ``outputs.ppv_csv`` if set, and the errors against any
   ``--reference`` results file or the monolithic reference (``--monolithic``).
   The file is claimed before any server starts: one that exists (whatever it holds)
   is refused, naming it, unless ``--overwrite``, and so is one another run is
   writing; the default name (``outputs.results``, :attr:`Scenario.run_name`) differs
   for every option that changes the results.

Ctrl-C (SIGINT) and SIGTERM (``docker stop``, ``timeout``) stop the run cleanly
(:mod:`railcosim.master.interrupts`): the results file is closed with status
"interrupted", every session is finalized, remote ones included, under a short
deadline (a long-lived server takes the next master at once), the spawned servers
are stopped, and what was done is printed.

Exit status: 0 done and stable, 3 the alarm found the run unstable, 1 a
failure (solver error, unreachable server, a results file the system does not let
it write), 2 bad usage (a results file that exists or another run is writing too),
130 interrupted by SIGINT, 143 by SIGTERM.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click
from railcosim.master.acceleration import ACCELERATIONS
from railcosim.master.interrupts import RunInterrupted, interrupt_signals
from railcosim.master.results import ResultsFileError
from railcosim.protocol.errors import CosimError, InvalidArgument, SetupError
from railcosim.protocol.security import client_security, with_client_security_options

from .run_messages import interrupt_message, refusal_message
from .runs import SOIL_SOLVERS, claim_files, execute_run, report, spawned_servers
from .runs import check_soil_solver as _check_soil_solver
from .scenario import COUPLINGS, ORDERS, SCHEMES, SOIL_PRESETS, Scenario, ScenarioError

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_UNSTABLE",
    "check_soil_solver",
    "load",
    "run_command",
]

log = logging.getLogger(__name__)

EXIT_UNSTABLE = 3

#: soil_server's integrators (railcosim.soil_server.parameters: model.integrator.kind).
SOIL_INTEGRATORS = ("explicit", "hht")
#: ``--iteration`` of run and study: an acceleration, or "none" for explicit coupling.
ITERATION_CHOICES = ("none", *sorted(ACCELERATIONS))
#: Ctrl-C's exit status; any interrupt exits 128 + its signal (SIGTERM: 143).
EXIT_INTERRUPTED = 130


def check_soil_solver(name: str, sc: Scenario) -> None:
    """A :class:`click.UsageError` when ``--soil-solver name`` cannot serve ``sc`` here."""
    try:
        _check_soil_solver(name, sc)
    except SetupError as exc:
        raise click.UsageError(f"--soil-solver: {exc}") from None


def load(path: Path, **overrides: Any) -> Scenario:
    """Parse ``path`` and apply the overrides; a :class:`click.UsageError` naming key and line."""
    from .scenario import load_scenario

    given = {k: v for k, v in overrides.items() if v is not None}
    try:
        return load_scenario(path, soil_solver=given.get("soil_solver", "builtin"),
                             vehicle_endpoint=given.get("vehicle_endpoint"),
                             soil_endpoint=given.get("soil_endpoint")).with_overrides(**given)
    except ScenarioError as exc:
        raise click.UsageError(str(exc)) from None



@click.command("run")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--vehicle", "vehicle_endpoint", metavar="ENDPOINT", default=None,
              help="Running vehicle server (tcp://host:port) [default: [endpoints], else "
              "spawn one locally].")
@click.option("--soil", "soil_endpoint", metavar="ENDPOINT", default=None,
              help="Running soil server (tcp://host:port) [default: [endpoints], else spawn].")
@click.option("--coupling", type=click.Choice(COUPLINGS), default=None,
              help="Coupling type [default: the scenario's run.coupling].")
@click.option("--scheme", type=click.Choice(SCHEMES), default=None,
              help="Coupling scheme [default: run.scheme].")
@click.option("-H", "--macro-step", "macro_step", type=float, default=None,
              help="Macro step H (s) [default: run.macro_step].")
@click.option("--order", type=click.Choice([str(k) for k in ORDERS]), default=None,
              help="Input extrapolation order (0 = ZOH) [default: run.order].")
@click.option("--max-steps", type=click.IntRange(min=1), default=None, metavar="N",
              help="Refuse a run of more macro steps than N ((t_end - t0) / H) "
              "[default: run.max_steps, 1000000].")
@click.option("--soil-preset", type=click.Choice(SOIL_PRESETS), default=None,
              help="Soil material preset (paper Table 3) [default: soil.material].")
@click.option("--soil-integrator", type=click.Choice(SOIL_INTEGRATORS), default=None,
              help="Soil time integrator: explicit central differences or the paper's "
              "HHT-alpha [default: soil.integrator.kind].")
@click.option("--soil-solver", type=click.Choice(sorted(SOIL_SOLVERS)), default="builtin",
              show_default=True,
              help="Soil server to spawn: this project's, or the OpenSees one "
              "(examples/opensees_soil; HHT-alpha, no rollback). Not with --soil.")
@click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Results file [default: the scenario's outputs.results].")
@click.option("--overwrite", is_flag=True, default=False,
              help="Replace the results file (and with --monolithic the reference beside it) "
              "if it exists [default: refuse it, exit 2, before any server starts].")
@click.option("--keep-going", is_flag=True, default=False,
              help="Do not stop a run the instability alarm finds unstable.")
@click.option("--checkpoint-every", type=click.IntRange(min=0), default=None, metavar="N",
              help="Write a checkpoint every N macro steps beside the results file, which "
              "`railcosim resume FILE` goes on from after a kill; 0 = none [default: "
              "run.checkpoint_every, 0].")
@click.option("--heartbeat-timeout", type=float, default=None, metavar="SECONDS",
              help="Silence after which a server connection counts as lost (ZMTP heartbeat) "
              "[default: endpoints.heartbeat_timeout, 2 s]; remote servers need the same "
              "--heartbeat-timeout.")
@click.option("--iteration", type=click.Choice(ITERATION_CHOICES),
              default=None,
              help="Iterate every macro step to convergence with this acceleration (implicit "
              "coupling; the scenario's [iteration] keys kept), or 'none' for the explicit "
              "coupling [default: the scenario's].")
@click.option("--spin-wait", type=float, default=None, metavar="SECONDS",
              help="How long the master may busy-wait (yielding the CPU) for a fast server's "
              "reply before it blocks, and for a slow one's around when it is due, 0 = never "
              "[default: endpoints.spin_wait, 0.002 s].")
@click.option("--wait-for-servers", "wait", type=click.FloatRange(min=0), default=None,
              metavar="SECONDS", help="Wait up to SECONDS for remote servers to answer hello.")
@click.option("--reference", "references", multiple=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Results file of a reference run (same scenario) to report errors against "
              "(repeatable).")
@click.option("--monolithic", is_flag=True, default=False,
              help="Also compute the monolithic reference (same discretisation) and report "
              "the run's error against it.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar on stderr [default: when stderr is a terminal].")
@with_client_security_options
@click.pass_context
def run_command(ctx: click.Context, scenario: Path, vehicle_endpoint: str | None,
                soil_endpoint: str | None, coupling: str | None, scheme: str | None,
                macro_step: float | None, order: str | None, max_steps: int | None,
                soil_preset: str | None,
                soil_integrator: str | None, soil_solver: str, out: Path | None,
                overwrite: bool,
                keep_going: bool, checkpoint_every: int | None, iteration: str | None,
                heartbeat_timeout: float | None,
                spin_wait: float | None,
                wait: float | None,
                references: tuple[Path, ...], monolithic: bool, progress: bool | None,
                curve_secret_key: Path | None, curve_server_keys: tuple[str, ...]) -> None:
    """Co-simulate one scenario (vehicle + soil servers) and print its summary."""
    sc = load(scenario, coupling=coupling, scheme=scheme, macro_step=macro_step,
              order=None if order is None else int(order), soil=soil_preset,
              soil_integrator=soil_integrator, vehicle_endpoint=vehicle_endpoint,
              soil_endpoint=soil_endpoint, heartbeat_timeout=heartbeat_timeout,
              spin_wait=spin_wait, iteration=iteration,
              results=None if out is None else str(out), soil_solver=soil_solver,
              max_steps=max_steps)
    if monolithic:
        from .reference import monolithic_unavailable

        reason = monolithic_unavailable()
        if reason is not None:
            raise click.UsageError(f"--monolithic: {reason}")
    check_soil_solver(soil_solver, sc)
    security = dict(client_security(curve_secret_key, curve_server_keys, ["vehicle", "soil"]))
    path = sc.results_path
    ended = False  # the co-simulation is over: an interrupt now cuts only the report
    with interrupt_signals():
        try:
            with claim_files(path, overwrite=overwrite, monolithic=monolithic) as (claim, mono):
                result = _run(sc, path, claim, keep_going=keep_going, wait=wait,
                              checkpoint_every=checkpoint_every,
                              progress=progress, security=security, soil_solver=soil_solver)
                ended = True
                try:
                    rep = report(sc, path, references, monolithic, monolithic_claim=mono)
                except InvalidArgument as exc:  # a reference that is no results file
                    raise click.UsageError(f"--reference: {exc}") from None
            click.echo(rep.format())
            click.echo(f"  results: {path}")
        except ResultsFileError as exc:  # refused before anything started
            if exc.reason == "os":  # the system's refusal (a directory, no permission): I/O
                raise click.ClickException(refusal_message(exc)) from None
            raise click.UsageError(refusal_message(exc)) from None
        except RunInterrupted as exc:
            click.echo(interrupt_message(exc, path, spawned_servers(sc), ended), err=True)
            ctx.exit(exc.exit_status)
    if result.verdict is not None and not result.verdict.stable:
        ctx.exit(EXIT_UNSTABLE)


def _run(sc: Scenario, path: Path, claim: Any, **kw: Any) -> Any:
    """:func:`execute_run` with its failures as the command's errors (exit 1, or 2 for a
    solver refusing a key of the scenario)."""
    from railcosim.protocol.testing import ServerStartError

    try:
        return execute_run(sc, path, claim=claim, **kw)
    except CosimError as exc:
        refused = sc.error_for(exc)  # a solver refusing a key of the scenario: bad usage
        if refused is not None:
            raise click.UsageError(str(refused)) from None
        raise click.ClickException(f"co-simulation failed: {exc} (results: {path})") from None
    except ServerStartError as exc:
        raise click.ClickException(f"co-simulation failed: {exc} (results: {path})") from None
