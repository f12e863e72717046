"""The ``railcosim`` command line: one click group, subcommands loaded lazily.

::

    railcosim serve oscillator|vehicle|soil [--bind tcp://*:5601 ...]
    railcosim check ENDPOINT          conformance kit (railcosim.protocol.conformance)
    railcosim oscillator [...]        the two-mass oscillator demo
    railcosim keys generate NAME      a CurveZMQ key pair (railcosim.protocol.security)
    railcosim wait ENDPOINT...        block until servers answer hello (railcosim.protocol.wait)
    railcosim run SCENARIO [...]      one co-simulation of a scenario (.run_command)
    railcosim resume RESULTS [...]    continue a killed run from its checkpoint
    railcosim study SCENARIO [...]    the paper's matrix of runs + study table (.study)
    railcosim plot RESULTS...         the paper's Figs. 7-11 (railcosim.railway.plot_command)
    railcosim ppv RESULTS             PPV vs distance, KB_Fmax, 1/3-octave levels
    railcosim monolithic SCENARIO     the monolithic reference (.monolithic_command)
    railcosim stability SCENARIO      rho of the co-simulation map, before any run

Subcommands are named here as "module:attribute" and imported only when
used, so a solver package that is missing or broken does not break the
others (``railcosim serve --help`` lists it and says why it is unavailable).
More subcommands slot in by adding entries to :data:`COMMANDS`.
"""

from __future__ import annotations

import importlib
import logging
import sys

import click

__all__ = ["COMMANDS", "SERVE_COMMANDS", "main"]

#: ``railcosim serve <name>``: the solver packages' serve commands.
SERVE_COMMANDS: dict[str, str] = {
    "oscillator": "railcosim.oscillator_server.cli:serve_command",
    "vehicle": "railcosim.vehicle_server.cli:serve_command",
    "soil": "railcosim.soil_server.cli:serve_command",
}

#: ``railcosim <name>``: everything else.
COMMANDS: dict[str, str] = {
    "check": "railcosim.protocol.conformance:check_command",
    "oscillator": "railcosim.railway.oscillator_demo:oscillator_command",
    "keys": "railcosim.protocol.security:keys_command",
    "wait": "railcosim.protocol.wait:wait_command",
    "run": "railcosim.railway.run_command:run_command",
    "resume": "railcosim.railway.resume_command:resume_command",
    "study": "railcosim.railway.study:study_command",
    "plot": "railcosim.railway.plot_command:plot_command",
    "ppv": "railcosim.railway.ppv_command:ppv_command",
    "monolithic": "railcosim.railway.monolithic_command:monolithic_command",
    "stability": "railcosim.railway.stability_command:stability_command",
}


def _load(name: str, target: str) -> click.Command:
    """Import ``module:attribute``; on failure a command that says why and exits 2."""
    module, _, attr = target.partition(":")
    try:
        cmd = getattr(importlib.import_module(module), attr)
    except Exception as exc:  # any import-time failure of an optional package
        reason = f"{type(exc).__name__}: {exc}"

        @click.command(
            name, help=f"(unavailable: {reason})", context_settings={"ignore_unknown_options": True}
        )
        @click.argument("args", nargs=-1, type=click.UNPROCESSED)
        def unavailable(args: tuple[str, ...]) -> None:
            raise click.ClickException(f"'{name}' is unavailable: cannot load {target}: {reason}")

        return unavailable
    if not isinstance(cmd, click.Command):
        raise click.ClickException(f"{target} is not a click command")
    return cmd


class LazyGroup(click.Group):
    """A group whose subcommands are "module:attribute" strings, imported on use."""

    def __init__(self, *args, lazy: dict[str, str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = lazy if lazy is not None else {}

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy:
            return _load(cmd_name, self.lazy[cmd_name])
        return super().get_command(ctx, cmd_name)


@click.group(cls=LazyGroup, lazy=COMMANDS)
@click.option(
    "--log-level",
    type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"], case_sensitive=False),
    default="INFO",
    show_default=True,
    help="Logging level (stderr).",
)
@click.version_option(package_name="railcosim")
def main(log_level: str) -> None:
    """railcosim: distributed co-simulation of railway ground-borne vibration."""
    from railcosim.master.progress import LiveLogHandler

    # A record written while a progress display is shown goes above it, not into it.
    logging.basicConfig(
        level=log_level.upper(),
        handlers=[LiveLogHandler(sys.stderr)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


@main.group(cls=LazyGroup, lazy=SERVE_COMMANDS)
def serve() -> None:
    """Start a solver server (vehicle, soil, oscillator)."""
