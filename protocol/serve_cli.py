"""``serve`` commands for solver packages: one factory, the same options everywhere.

Each solver package builds its command with :func:`make_serve_command` and
exposes it both as ``railcosim serve <name>`` and as ``python -m <package>``::

    serve = make_serve_command("oscillator", OscillatorSolver, "Serve one oscillator mass.")
    if __name__ == "__main__":
        serve()

Standard options: ``--bind`` (default ``tcp://127.0.0.1:5601``: this host
only), ``--ready-file`` (receives the bound endpoint once the socket is bound,
written atomically; with ``--bind tcp://127.0.0.1:*`` that is how a parent
learns the port), ``--log-level``, ``--idle-timeout``, ``--exit-after-session``,
``--exit-with-parent``, ``--allow-remote-shutdown``, ``--max-message-bytes``,
and CurveZMQ security (:mod:`railcosim.protocol.security`):
``--curve-secret-key`` (the server's ``.key_secret``) with
``--curve-clients-dir`` (the public keys of the masters allowed in).
Logging goes to stderr; stdout stays unused.

Safe defaults (docs/security.md): a bind beyond loopback (``tcp://*:5601``, a
host's address) without CURVE is a usage error unless ``--insecure`` says that
whoever can reach the port is trusted; ``shutdown`` from the network stops the
server only from the master that owns its session, or from anyone with
``--allow-remote-shutdown``. SIGTERM and SIGINT stop it at once: the op in
progress is interrupted at the solver's next check (Solver rule 11), answered
INTERRUPTED, and the process exits with status 0; a second signal ends the
process without waiting for a solver that does not check.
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
from .transport import MAX_HEARTBEAT_TIMEOUT, MIN_HEARTBEAT_TIMEOUT, Heartbeat, is_loopback

__all__ = ["make_serve_command", "write_ready_file"]

log = logging.getLogger(__name__)

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

DEFAULT_BIND = "tcp://127.0.0.1:5601"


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
    exposed = not is_loopback(opts["bind"])
    if exposed and security is None and not opts["insecure"]:
        raise click.UsageError(
            f"--bind {opts['bind']} listens beyond this host without CURVE: anyone who can "
            "reach the port could read and alter the traffic and use this server. Give "
            "--curve-secret-key and --curve-clients-dir, bind tcp://127.0.0.1:PORT, or pass "
            "--insecure if every host that can reach the port is trusted (docs/security.md)."
        )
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
        parent_pid=opts["parent_pid"],
        heartbeat=Heartbeat.for_timeout(opts["heartbeat_timeout"]),
        allow_remote_shutdown=opts["allow_remote_shutdown"],
    )
    if exposed and security is None:
        log.warning("--insecure: serving %s without CURVE", server.endpoint)
    _stop_on_signals(server)
    if opts["ready_file"] is not None:
        write_ready_file(opts["ready_file"], server.endpoint)
    server.serve_forever()


def _stop_on_signals(server: SolverServer) -> None:
    """SIGTERM/SIGINT: stop now, interrupting the op in progress (the handler runs in the
    main thread between two bytecodes of the solver's Python code, so its next check
    raises). The first signal restores the default action, so a second one ends the
    process even while a solver that never checks is still computing."""

    def _stop(signum: int, frame: Any) -> None:
        log.info("signal %d: stopping (the op in progress is interrupted; a second signal "
                 "ends the process at once)", signum)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        server.close()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)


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
            default=DEFAULT_BIND,
            show_default=True,
            help="ZeroMQ endpoint to bind (tcp://127.0.0.1:* for a free port; "
            "tcp://*:PORT for every interface, which needs CURVE or --insecure).",
        ),
        click.Option(
            ["--insecure"],
            is_flag=True,
            default=False,
            help="Allow a --bind beyond loopback without CURVE: every host that can reach "
            "the port is trusted (a private container network, say).",
        ),
        click.Option(
            ["--allow-remote-shutdown"],
            is_flag=True,
            default=False,
            help="Let any peer stop the server with the shutdown op while no master holds "
            "a session (the owner of a session always may; a signal always does).",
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
            ["--parent-pid"],
            type=click.IntRange(min=1),
            default=None,
            help="With --exit-with-parent: the pid of the process that spawned this server "
            "(default: the parent at start; a spawner passes its own, so that a server that "
            "starts after its spawner died exits at once).",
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
