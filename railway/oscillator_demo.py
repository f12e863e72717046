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
from railcosim.master.results import ResultsWriter
from railcosim.master.schemes import SCHEMES
from railcosim.master.servers import ServerSpec, solver_endpoints
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.reference import exact_solution
from railcosim.protocol.endpoint import Endpoint
from railcosim.protocol.errors import CosimError
from railcosim.protocol.security import client_security, client_security_options
from railcosim.protocol.transport import SocketSecurity

__all__ = [
    "OscillatorErrors",
    "connect_oscillators",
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


def _with_security_options(f):
    for deco in reversed(client_security_options()):
        f = deco(f)
    return f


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
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Results file [default: results/oscillator-<coupling>-<scheme>-k<order>.h5].",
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
@_with_security_options
def oscillator_command(
    coupling,
    scheme,
    order,
    H,
    t_end,
    first,
    startup,
    damping,
    output,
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
    path = output or Path("results") / f"oscillator-{coupling}-{scheme}-k{order}.h5"
    scenario = {
        "name": "two-mass oscillator",
        "params": model,
        "reference": "railcosim.oscillator_server.reference.exact_solution (matrix exponential)",
    }
    try:
        servers = (
            spawn_oscillators(step_timeout)
            if upper is None
            else connect_oscillators({"upper": upper, "lower": lower}, step_timeout, security)
        )
        with servers as eps:
            sim = Cosimulation(
                cfg, eps, results=ResultsWriter(path), scenario=scenario, progress=progress
            )
            result = sim.run()
    except CosimError as exc:
        raise click.ClickException(
            f"co-simulation failed: {exc} (partial results in {path})"
        ) from exc
    err = oscillator_errors(result, params)
    res = result.record.monitor("residual")
    click.echo(
        f"two-mass oscillator: {coupling} {scheme} order {order}, H = {H:g} s, "
        f"{cfg.n_steps} macro steps in {result.wall_time:.2f} s\n"
        f"  max error vs exact: x1 {err.x1:.3e} m, x2 {err.x2:.3e} m "
        f"({100 * err.relative:.3g} % of max |x| = {err.x_scale:.3g} m); "
        f"v1 {err.v1:.3e} m/s, v2 {err.v2:.3e} m/s\n"
        f"  interface energy residual: final {res[-1]:.3e} J, max |.| "
        f"{np.max(np.abs(res)):.3e} J\n"
        f"  results: {path}"
    )
