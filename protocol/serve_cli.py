"""``serve`` commands for solver packages: one factory, the same options everywhere.

Each solver package builds its command with :func:`make_serve_command` and
exposes it both as ``railcosim serve <name>`` and as ``python -m <package>``::

    serve = make_serve_command("oscillator", OscillatorSolver, "Serve one oscillator mass.")
    if __name__ == "__main__":
        serve()

Standard options: ``--bind`` (default ``tcp://*:5601``), ``--ready-file``
(receives the bound endpoint once the socket is bound, written atomically;
with ``--bind tcp://127.0.0.1:*`` that is how a parent learns the port),
``--log-level``, ``--idle-timeout``, ``--exit-after-session``,
``--exit-with-parent``, ``--max-message-bytes``, and CurveZMQ security
(:mod:`railcosim.protocol.security`):
``--curve-secret-key`` (the server's ``.key_secret``) with
``--curve-clients-dir`` (the public keys of the masters allowed in).
Logging goes to stderr; stdout stays unused.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click

from .codec import Limits
from .security import server_security, server_security_options
from .server import SolverServer
from .solver import Solver
from .transport import MAX_HEARTBEAT_TIMEOUT, MIN_HEARTBEAT_TIMEOUT, Heartbeat

__all__ = ["make_serve_command", "write_ready_file"]

log = logging.getLogger(__name__)

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def write_ready_file(path: Path, endpoint: str) -> None:
    """Write ``endpoint`` to ``path`` atomically (a reader never sees a partial line)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(endpoint + "\n")
    os.replace(tmp, path)


def _serve(
    solver_factory: Callable[..., Solver], opts: dict[str, Any], solver_kwargs: dict[str, Any]
) -> None:
    # Keys are checked before anything else (and before the possibly slow solver is
    # built): a typo in a path fails at once, as a usage error naming the file.
    security = server_security(opts["curve_secret_key"], opts["curve_clients_dir"])
    # force: under ``railcosim serve`` the group has configured logging already, and
    # this command's --log-level must still apply.
    logging.basicConfig(
        level=opts["log_level"].upper(),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s",
        force=True,
    )
    solver = solver_factory(**solver_kwargs)
    server = SolverServer(
        solver,
        opts["bind"],
        limits=Limits(max_message_bytes=opts["max_message_bytes"]),
        idle_timeout=opts["idle_timeout"],
        on_session_end="exit" if opts["exit_after_session"] else "accept",
        security=security,
        exit_with_parent=opts["exit_with_parent"],
        heartbeat=Heartbeat.for_timeout(opts["heartbeat_timeout"]),
    )

    def _stop(signum: int, frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        server.close()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    if opts["ready_file"] is not None:
        write_ready_file(opts["ready_file"], server.endpoint)
    server.serve_forever()


def make_serve_command(
    name: str,
    solver_factory: Callable[..., Solver],
    help: str | None = None,
    *,
    params: Sequence[click.Parameter] = (),
) -> click.Command:
    """A click command serving ``solver_factory(**solver_options)``.

    ``params`` are extra click options for the solver; their values are
    passed to ``solver_factory`` as keyword arguments.
    """
    own = {p.name for p in params}

    def callback(**kwargs: Any) -> None:
        solver_kwargs = {k: v for k, v in kwargs.items() if k in own}
        opts = {k: v for k, v in kwargs.items() if k not in own}
        _serve(solver_factory, opts, solver_kwargs)

    standard: list[click.Parameter] = [
        click.Option(
            ["--bind"],
            default="tcp://*:5601",
            show_default=True,
            help="ZeroMQ endpoint to bind (tcp://127.0.0.1:* for a free port).",
        ),
        click.Option(
            ["--ready-file"],
            type=click.Path(dir_okay=False, path_type=Path),
            default=None,
            help="Write the bound endpoint here once listening.",
        ),
        click.Option(
            ["--log-level"],
            type=click.Choice(LOG_LEVELS, case_sensitive=False),
            default="INFO",
            show_default=True,
        ),
        click.Option(
            ["--idle-timeout"],
            type=click.FloatRange(min=0, min_open=True),
            default=300.0,
            show_default=True,
            help="Seconds after which an idle session may be taken by a new master.",
        ),
        click.Option(
            ["--exit-after-session"],
            is_flag=True,
            default=False,
            help="Exit once a session is finalized (instead of accepting the next).",
        ),
        click.Option(
            ["--exit-with-parent"],
            is_flag=True,
            default=False,
            help="Exit when the parent process dies (for servers a master spawns itself).",
        ),
        click.Option(
            ["--heartbeat-timeout"],
            type=click.FloatRange(min=MIN_HEARTBEAT_TIMEOUT, max=MAX_HEARTBEAT_TIMEOUT),
            default=Heartbeat().timeout,
            show_default=True,
            help="Seconds of silence after which a master's connection counts as lost "
            "(ZMTP heartbeat; advertised in hello). Raise it on hosts starved of CPU.",
        ),
        click.Option(
            ["--max-message-bytes"],
            type=click.IntRange(min=1024),
            default=Limits().max_message_bytes,
            show_default=True,
            help="Largest request accepted (advertised in hello).",
        ),
        *server_security_options(),
    ]
    return click.Command(name, callback=callback, params=[*standard, *params], help=help)
