"""``railcosim oscillator``: the two-mass oscillator co-simulated over real sockets.

Spawns both oscillator servers as local subprocesses on ephemeral loopback
ports, co-simulates them with the chosen coupling type, scheme, input order
and macro step, writes the HDF5 results file, prints a summary with the
error against the exact (matrix exponential) solution, and stops the
servers — also on Ctrl-C or a failure.

With ``--upper ENDPOINT --lower ENDPOINT`` it drives two oscillator servers
already running elsewhere (``railcosim serve oscillator`` on other hosts)
instead, and leaves them running; ``--curve-secret-key`` and
``--curve-server-key [upper=|lower=]FILE`` turn CurveZMQ on for those links
(:mod:`railcosim.protocol.security`).

As ``railcosim run``: an existing results file is refused (exit 2, before any
server starts) unless ``--overwrite``, and the default name (:func:`default_path`)
differs for every option that changes the run; Ctrl-C and SIGTERM close the file
as "interrupted", finalize both sessions (remote ones too: the servers take the
next master at once), stop the spawned servers and exit 130 resp. 143.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np
from railcosim.master.config import ConfigError, CosimConfig
from railcosim.master.cosimulation import Cosimulation, RunResult
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.extrapolation import EXTRAPOLATIONS
from railcosim.master.interrupts import RunInterrupted, interrupt_signals
from railcosim.master.results import ResultsFileError, ResultsWriter
from railcosim.master.schemes import SCHEMES
from railcosim.master.servers import ServerSpec, solver_endpoints
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.reference import exact_solution
from railcosim.protocol.endpoint import Endpoint
from railcosim.protocol.errors import CosimError
from railcosim.protocol.security import client_security, with_client_security_options
from railcosim.protocol.transport import SocketSecurity

from .renamed_option import renamed_option

__all__ = [
    "OscillatorErrors",
    "connect_oscillators",
    "default_path",
    "oscillator_command",
    "oscillator_errors",
    "spawn_oscillators",
]

log = logging.getLogger(__name__)

# --exit-with-parent: if this master is killed, the servers it spawned do not outlive it.
SERVER_ARGV = [
    sys.executable,
    "-m",
    "railcosim.oscillator_server",
    "--log-level",
    "WARNING",
    "--exit-with-parent",
]


@dataclass(frozen=True)
class OscillatorErrors:
    """Max over the macro grid of |co-simulated - exact| (m, m/s), and scales."""

    x1: float
    v1: float
    x2: float
    v2: float
    x_scale: float  # max |x| of the exact solution
    v_scale: float

    @property
    def position(self) -> float:
        return max(self.x1, self.x2)

    @property
    def relative(self) -> float:
        return self.position / self.x_scale


def oscillator_errors(result: RunResult, params: OscillatorParams) -> OscillatorErrors:
    """Compare sleeper_motion (mass 1) and ground_motion (mass 2) with the exact solution."""
    rec = result.record
    z = exact_solution(params, rec.times, t0=result.config.t0)
    m1 = rec.output("upper", "sleeper_motion")[:, 0, :]
    m2 = rec.output("lower", "ground_motion")[:, 0, :]
    def err(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.max(np.abs(a - b)))

    return OscillatorErrors(
        x1=err(m1[:, 0], z[:, 0]),
        v1=err(m1[:, 1], z[:, 1]),
        x2=err(m2[:, 0], z[:, 2]),
        v2=err(m2[:, 1], z[:, 3]),
        x_scale=float(np.max(np.abs(z[:, [0, 2]]))),
        v_scale=float(np.max(np.abs(z[:, [1, 3]]))),
    )


_NAMES = {"upper": "mass1", "lower": "mass2"}

#: The command's defaults of the options :func:`default_path` names only when changed.
_DEFAULT_H, _DEFAULT_T_END = 1e-3, 10.0


def default_path(cfg: CosimConfig, params: OscillatorParams) -> Path:
    """``results/oscillator-<coupling>-<scheme>-k<order>.h5``, the name of the defaults,
    with a suffix for every other option that changes the run: the macro step and end
    time when not the defaults, the mass Gauss-Seidel steps first when it is mass 2, the
    reduced order-2 start, the dampers when any is set. Two runs with other results
    never share a default file; the defaults keep the name they always had."""
    parts = [f"oscillator-{cfg.coupling}-{cfg.scheme}-k{cfg.order}"]
    if cfg.H != _DEFAULT_H:
        parts.append(f"H{cfg.H:g}")
    if cfg.t_end != _DEFAULT_T_END:
        parts.append(f"t{cfg.t_end:g}")
    if cfg.scheme == "gauss-seidel" and cfg.first != "upper":
        parts.append(f"{cfg.first}-first")
    if cfg.order >= 2 and cfg.startup == "reduced":
        parts.append("reduced-start")
    dampers = (params.d1, params.dc, params.d2)
    if any(dampers):
        parts.append("d" + "_".join(f"{d:g}" for d in dampers))
    return Path("results") / f"{'-'.join(parts)}.h5"


@contextlib.contextmanager
def spawn_oscillators(step_timeout: float = 10.0) -> Iterator[dict[str, Endpoint]]:
    """Two oscillator servers on ephemeral ports; yields role -> connected endpoint.

    Both processes start at the same time (:mod:`railcosim.master.servers`): shut down
    politely when the block ends normally, killed and reaped whatever happened.
    """
    specs = {r: ServerSpec(n, tuple(SERVER_ARGV)) for r, n in _NAMES.items()}
    with solver_endpoints(specs, step_timeout=step_timeout) as eps:
        yield eps


@contextlib.contextmanager
def connect_oscillators(
    addresses: dict[str, str],
    step_timeout: float = 10.0,
    security: dict[str, SocketSecurity | None] | None = None,
) -> Iterator[dict[str, Endpoint]]:
    """Clients for two oscillator servers already running at ``addresses`` (role -> endpoint).

    The servers are not shut down: they belong to whoever started them.
    """
    specs = {r: ServerSpec(n, tuple(SERVER_ARGV), address=addresses[r],
                           security=(security or {}).get(r)) for r, n in _NAMES.items()}
    with solver_endpoints(specs, step_timeout=step_timeout) as eps:
        yield eps



@click.command("oscillator")
@click.option(
    "--coupling",
    type=click.Choice(sorted(COUPLING_TYPES)),
    default="x-t",
    show_default=True,
    help="Coupling type.",
)
@click.option(
    "--scheme", type=click.Choice(sorted(SCHEMES)), default="gauss-seidel", show_default=True
)
@click.option(
    "--order",
    type=click.Choice([str(k) for k in sorted(EXTRAPOLATIONS)]),
    default="0",
    show_default=True,
    help="Input polynomial order (0 = ZOH).",
)
@click.option(
    "-H",
    "--macro-step",
    "H",
    type=click.FloatRange(min=0, min_open=True),
    default=1e-3,
    show_default=True,
    help="Macro step (s).",
)
@click.option(
    "--t-end",
    type=click.FloatRange(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="End time (s).",
)
@click.option(
    "--first",
    type=click.Choice(["upper", "lower"]),
    default="upper",
    show_default=True,
    help="Gauss-Seidel: which mass steps first.",
)
@click.option(
    "--startup", type=click.Choice(["iterate", "reduced"]), default="iterate", show_default=True
)
@click.option(
    "--damping",
    nargs=3,
    type=float,
    default=(0.0, 0.0, 0.0),
    show_default=True,
    metavar="D1 DC D2",
    help="Dampers (N s/m).",
)
@click.option(
    "-o",
    "--out",
    "output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Results file [default: results/oscillator-<coupling>-<scheme>-k<order>.h5, with "
    "-H<H>, -t<t_end>, ... for the options not at their defaults].",
)
@click.option(
    "--overwrite",
    is_flag=True,
    default=False,
    help="Replace the results file if it exists [default: refuse it, exit 2].",
)
@click.option(
    "--step-timeout",
    type=float,
    default=10.0,
    show_default=True,
    help="Per-step deadline for each server (s).",
)
@click.option(
    "--progress/--no-progress",
    default=None,
    help="Progress bar on stderr [default: when stderr is a terminal].",
)
@click.option(
    "--upper",
    metavar="ENDPOINT",
    default=None,
    help="Running server for mass 1 (e.g. tcp://host1:5601) instead of a local one.",
)
@click.option(
    "--lower",
    metavar="ENDPOINT",
    default=None,
    help="Running server for mass 2 (with --upper).",
)
@renamed_option("--output", "--out", what="the results file")
@with_client_security_options
@click.pass_context
def oscillator_command(
    ctx,
    coupling,
    scheme,
    order,
    H,
    t_end,
    first,
    startup,
    damping,
    output,
    overwrite,
    step_timeout,
    progress,
    upper,
    lower,
    curve_secret_key,
    curve_server_keys,
):
    """Co-simulate the two-mass oscillator over local sockets or remote servers."""
    if (upper is None) != (lower is None):
        raise click.UsageError("--upper and --lower go together")
    security = client_security(curve_secret_key, curve_server_keys, ["upper", "lower"])
    if upper is None and any(security.values()):
        raise click.UsageError("CURVE options need --upper/--lower (remote servers)")
    d1, dc, d2 = damping
    params = OscillatorParams(d1=d1, dc=dc, d2=d2)
    model = params.to_mapping()
    try:
        cfg = CosimConfig(
            t_end=t_end,
            H=H,
            coupling=coupling,
            scheme=scheme,
            order=int(order),
            first=first,
            startup=startup,
            models={"upper": model, "lower": model},
        )
    except ConfigError as exc:
        raise click.BadParameter(str(exc)) from exc
    path = output or default_path(cfg, params)
    scenario = {
        "name": "two-mass oscillator",
        "params": model,
        "reference": "railcosim.oscillator_server.reference.exact_solution (matrix exponential)",
    }
    addresses = None if upper is None else {"upper": upper, "lower": lower}
    with interrupt_signals():
        try:
            result = _run(cfg, path, overwrite, scenario, progress, step_timeout, addresses,
                          security)
        except RunInterrupted as exc:
            from .run_messages import interrupt_message

            spawned = list(_NAMES.values()) if upper is None else []
            click.echo(interrupt_message(exc, path, spawned), err=True)
            ctx.exit(exc.exit_status)
    _summary(result, params, path)


def _run(cfg: CosimConfig, path: Path, overwrite: bool, scenario: dict, progress: bool | None,
         step_timeout: float, addresses: dict[str, str] | None,
         security: dict[str, SocketSecurity | None]) -> RunResult:
    """The run, its file claimed before any server starts; failures as the command's."""
    from .run_messages import refusal_message

    writer = ResultsWriter(path, overwrite=overwrite)
    try:
        writer.reserve()
    except ResultsFileError as exc:
        raise click.UsageError(refusal_message(exc, other="another file with -o")) from None
    try:
        servers = (
            spawn_oscillators(step_timeout)
            if addresses is None
            else connect_oscillators(addresses, step_timeout, security)
        )
        with servers as eps:
            sim = Cosimulation(cfg, eps, results=writer, scenario=scenario, progress=progress,
                               keep_record=False)  # read back from the file for the errors
            return sim.run()
    except CosimError as exc:
        raise click.ClickException(
            f"co-simulation failed: {exc} (partial results in {path})"
        ) from exc
    finally:
        writer.release()


def _summary(result: RunResult, params: OscillatorParams, path: Path) -> None:
    cfg = result.config
    err = oscillator_errors(result, params)
    res = result.record.monitor("residual")
    click.echo(
        f"two-mass oscillator: {cfg.coupling} {cfg.scheme} order {cfg.order}, H = {cfg.H:g} s, "
        f"{cfg.n_steps} macro steps in {result.wall_time:.2f} s\n"
        f"  max error vs exact: x1 {err.x1:.3e} m, x2 {err.x2:.3e} m "
        f"({100 * err.relative:.3g} % of max |x| = {err.x_scale:.3g} m); "
        f"v1 {err.v1:.3e} m/s, v2 {err.v2:.3e} m/s\n"
        f"  interface energy residual: final {res[-1]:.3e} J, max |.| "
        f"{np.max(np.abs(res)):.3e} J\n"
        f"  results: {path}"
    )
