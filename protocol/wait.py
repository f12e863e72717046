"""``railcosim wait``: block until solver servers answer ``hello``, with one deadline.

Start order is not readiness: a server container may be up long before its
solver has imported and bound its socket (or its host name resolves). A
master started beside its servers (docker-compose, a batch script) runs
``railcosim wait tcp://vehicle:5601 tcp://soil:5602 --timeout 120`` first::

    railcosim wait vehicle=tcp://vehicle:5601 soil=tcp://soil:5602 --timeout 120 \\
        && railcosim run ...

Each server gets a fresh client per attempt (a refused connection is retried
by ZeroMQ; a server that is not there yet simply does not answer), until it
answers or the deadline passes. A failed handshake (CURVE: wrong key) is not
retried: it will not fix itself. ``hello`` changes nothing on a server but
NEW -> GREETED (PROTOCOL.md §5.1), so waiting is harmless to a busy one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import Any

import click

from .client import SolverClient, Timeouts
from .errors import ServerUnreachable, SetupError
from .logsafe import printable
from .security import client_security, with_client_security_options
from .transport import SocketSecurity

__all__ = ["parse_named_endpoints", "wait_command", "wait_for_servers"]

log = logging.getLogger(__name__)

ATTEMPT_TIMEOUT = 2.0  # s: one hello; the whole wait is bounded by the caller's timeout


def wait_for_servers(
    endpoints: Mapping[str, str],
    timeout: float,
    *,
    security: Mapping[str, SocketSecurity | None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Hello every ``name -> endpoint`` until all answered; name -> hello result.

    Raises :class:`ServerUnreachable` naming the first server that did not
    answer within ``timeout`` seconds, or whose handshake failed.
    """
    deadline = time.monotonic() + timeout
    out: dict[str, dict[str, Any]] = {}
    for name, endpoint in endpoints.items():
        sec = (security or {}).get(name)
        attempts = 0
        while True:
            attempts += 1
            left = deadline - time.monotonic()
            limit = max(0.05, min(ATTEMPT_TIMEOUT, left))
            client = SolverClient(endpoint, name, timeouts=Timeouts(connect=limit), security=sec)
            try:
                out[name] = dict(client.hello().result)
                break
            except ServerUnreachable as exc:
                handshake_failed = client.lost is not None
                if handshake_failed or time.monotonic() >= deadline:
                    why = exc.message if handshake_failed else "no answer to hello"
                    raise ServerUnreachable(
                        f"not ready after {timeout:g} s ({attempts} attempt(s)): {why}",
                        server=name,
                        endpoint=endpoint,
                        op="hello",
                    ) from None
                log.debug("%s at %s not ready yet (attempt %d)", name, endpoint, attempts)
            finally:
                client.close()
    return out


def parse_named_endpoints(values: tuple[str, ...]) -> dict[str, str]:
    """``NAME=ENDPOINT`` or ``ENDPOINT`` (named after itself) -> {name: endpoint}."""
    out: dict[str, str] = {}
    for value in values:
        name, sep, endpoint = value.partition("=")
        if not sep:
            name, endpoint = value, value
        if "://" not in endpoint or not name:
            raise click.BadParameter(
                f"{value!r}: expected [NAME=]ENDPOINT such as vehicle=tcp://vehicle:5601",
                param_hint="ENDPOINT",
            )
        if name in out:
            raise click.BadParameter(f"{name!r} given twice", param_hint="ENDPOINT")
        out[name] = endpoint
    return out



@click.command("wait")
@click.argument("endpoints", nargs=-1, required=True, metavar="[NAME=]ENDPOINT...")
@click.option(
    "--timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=60.0,
    show_default=True,
    help="Give up after this many seconds (all servers together).",
)
@with_client_security_options
def wait_command(
    endpoints: tuple[str, ...],
    timeout: float,
    curve_secret_key: Any,
    curve_server_keys: tuple[str, ...],
) -> None:
    """Wait until every server answers hello (exit 1 naming the first that does not)."""
    named = parse_named_endpoints(endpoints)
    security = client_security(curve_secret_key, curve_server_keys, list(named))
    t0 = time.monotonic()
    try:
        hellos = wait_for_servers(named, timeout, security=security)
    except SetupError as exc:
        raise click.ClickException(str(exc)) from exc
    for name, result in hellos.items():
        caps = result.get("capabilities") or {}
        said = (printable(caps.get("name", "?")), printable(caps.get("version", "?")),
                printable(result.get("state")))  # the server's words: one line each
        click.echo(f"ready: {name} at {named[name]}: {said[0]} {said[1]}, state {said[2]}")
    click.echo(f"all {len(hellos)} server(s) ready after {time.monotonic() - t0:.1f} s")
