"""``railcosim resume FILE``: continue a killed run from its checkpoint.

::

    railcosim resume RESULTS.h5 [--vehicle tcp://host:5601] [--soil tcp://host:5602]
        [--wait-for-servers S] [--reference FILE ...] [--progress/--no-progress]

A run started with checkpoints (``railcosim run SCENARIO --checkpoint-every N``, or
``[run] checkpoint_every``) writes ``RESULTS.h5.checkpoint.h5`` beside its results
every N macro steps. After the master was killed (SIGKILL, a dead machine), this command
rebuilds the run from the checkpoint (its scenario and options are in it:
:mod:`railcosim.railway.resume`), starts or connects the servers as the run did
(``--vehicle`` / ``--soil``: other running servers), puts both solvers and the master
back in the checkpoint's state, cuts the results file back to it and runs to the end;
the file then holds what the uninterrupted run would have written, bit for bit (wall
times aside). The summary is printed and stored as ``railcosim run`` does.

Exit status as ``railcosim run``'s: 0 done and stable, 3 unstable, 1 a failure (a solver
error, an unreachable server, a server that cannot import states), 2 bad usage: no
checkpoint, one that cannot be read, one of another run or configuration, or a results
file that cannot be opened or does not match it (each named; nothing is changed);
130 / 143 interrupted.
"""

from __future__ import annotations

from pathlib import Path

import click
from railcosim.master.checkpoint import CheckpointError
from railcosim.master.interrupts import RunInterrupted, interrupt_signals
from railcosim.master.results import ResultsFileError, ResultsResumeError
from railcosim.protocol.errors import CosimError
from railcosim.protocol.security import client_security, with_client_security_options

from .run_command import EXIT_UNSTABLE
from .run_messages import interrupt_message, refusal_message

__all__ = ["resume_command"]



@click.command("resume")
@click.argument("results", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--vehicle", "vehicle_endpoint", metavar="ENDPOINT", default=None,
              help="Running vehicle server to use instead of the run's own.")
@click.option("--soil", "soil_endpoint", metavar="ENDPOINT", default=None,
              help="Running soil server to use instead of the run's own.")
@click.option("--wait-for-servers", "wait", type=click.FloatRange(min=0), default=None,
              metavar="SECONDS", help="Wait up to SECONDS for remote servers to answer hello.")
@click.option("--reference", "references", multiple=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Results file of a reference run to report errors against (repeatable).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar on stderr [default: when stderr is a terminal].")
@with_client_security_options
@click.pass_context
def resume_command(ctx: click.Context, results: Path, vehicle_endpoint: str | None,
                   soil_endpoint: str | None, wait: float | None,
                   references: tuple[Path, ...], progress: bool | None,
                   curve_secret_key: Path | None, curve_server_keys: tuple[str, ...]) -> None:
    """Continue a killed run (its results file) from its last checkpoint."""
    from railcosim.protocol.testing import ServerStartError

    from .resume import resume_run

    security = dict(client_security(curve_secret_key, curve_server_keys, ["vehicle", "soil"]))
    with interrupt_signals():
        try:
            result, rep = resume_run(results, vehicle_endpoint=vehicle_endpoint,
                                     soil_endpoint=soil_endpoint, progress=progress,
                                     security=security, wait=wait, references=references)
        except (CheckpointError, ResultsResumeError) as exc:
            raise click.UsageError(f"cannot resume {results}: {exc.message}") from None
        except ResultsFileError as exc:  # locked by a run still writing it
            raise click.UsageError(refusal_message(exc)) from None
        except RunInterrupted as exc:
            click.echo(interrupt_message(exc, results), err=True)
            ctx.exit(exc.exit_status)
        except (CosimError, ServerStartError) as exc:
            raise click.ClickException(
                f"resumed co-simulation failed: {exc} (results: {results})") from None
    click.echo(rep.format())
    click.echo(f"  results: {results}")
    if result.verdict is not None and not result.verdict.stable:
        ctx.exit(EXIT_UNSTABLE)
