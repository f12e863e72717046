"""The solver servers of one run: spawned locally, or remote ones already running.

:func:`solver_endpoints` yields ``role -> connected client`` for a set of
:class:`ServerSpec`. A spec without an address is spawned here as a
subprocess on a free loopback port (:func:`railcosim.protocol.testing.spawn_server`,
with ``--exit-with-parent`` so it cannot outlive this master); all spawned
servers start at the same time (their imports dominate the start). When the
block ends normally they are shut down politely; in every case (error,
Ctrl-C) they are killed and reaped, so no process is left behind. A remote
server is only connected to, and left running: it belongs to whoever
started it. ``wait`` (s) first waits for every remote server to answer
``hello`` (:func:`railcosim.protocol.wait.wait_for_servers`), for start-up ordering.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import sys
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from railcosim.protocol.endpoint import Endpoint
from railcosim.protocol.transport import SocketSecurity

__all__ = ["ServerSpec", "server_argv", "solver_endpoints"]

log = logging.getLogger(__name__)


def server_argv(module: str, log_level: str = "WARNING") -> list[str]:
    """``python -m <module>`` as a server this master owns (dies with it)."""
    return [sys.executable, "-m", module, "--log-level", log_level, "--exit-with-parent"]


@dataclass(frozen=True)
class ServerSpec:
    """One solver: its ``name`` (in messages), its ``address`` (None: spawn ``argv``),
    its environment overrides and log file when spawned, its CURVE hook when remote."""

    name: str
    argv: tuple[str, ...]
    address: str | None = None
    env: Mapping[str, str] = field(default_factory=dict)
    log_file: Path | None = None
    security: SocketSecurity | None = None


def _spawn_all(
    stack: contextlib.ExitStack, specs: Mapping[str, ServerSpec], start_timeout: float
) -> dict[str, str]:
    """Start every spec without an address at once; role -> bound endpoint."""
    from railcosim.protocol.testing import spawn_server

    local = {r: s for r, s in specs.items() if s.address is None}
    if not local:
        return {}
    starts = {}
    for role, spec in local.items():
        env = {**os.environ, **spec.env} if spec.env else None
        starts[role] = spawn_server(
            list(spec.argv), start_timeout, env=env, log_file=spec.log_file
        )
    addresses: dict[str, str] = {}
    failure: BaseException | None = None
    with ThreadPoolExecutor(len(starts)) as pool:
        futures = {r: pool.submit(cm.__enter__) for r, cm in starts.items()}
        for role, fut in futures.items():
            try:
                addresses[role] = fut.result()[0]
                stack.push(starts[role])  # entered: killed + reaped when the stack unwinds
            except Exception as exc:  # the others are still cleaned up
                failure = failure or exc
    if failure is not None:
        raise failure
    for role, address in addresses.items():
        log.info("spawned %s server at %s", local[role].name, address)
    return addresses


@contextlib.contextmanager
def solver_endpoints(
    specs: Mapping[str, ServerSpec],
    *,
    connect_timeout: float = 10.0,
    step_timeout: float = 600.0,
    wait: float | None = None,
    start_timeout: float = 60.0,
    heartbeat_timeout: float | None = None,
    spin_wait: float | None = None,
) -> Iterator[dict[str, Endpoint]]:
    """Connected clients ``role -> SolverClient`` for ``specs`` (module doc).

    ``connect_timeout`` bounds the handshake (an unreachable address fails with
    :class:`railcosim.protocol.errors.ServerUnreachable` naming it within that time);
    ``step_timeout`` every later call but configure/initialize, which get
    the larger of it and two minutes (a large soil assembles and factorises).
    ``heartbeat_timeout`` (s, default the protocol's 2 s): silence after which a
    connection counts as lost, on the clients and on the servers spawned here
    (``--heartbeat-timeout``); a remote server keeps its own setting.
    ``spin_wait`` (s, default :data:`railcosim.protocol.spin.DEFAULT_SPIN_BUDGET`): how
    long the clients may busy-wait for a fast server's reply (0: never).
    """
    from railcosim.protocol.client import SolverClient, Timeouts
    from railcosim.protocol.spin import SpinWait
    from railcosim.protocol.transport import Heartbeat
    from railcosim.protocol.wait import wait_for_servers

    spin = SpinWait() if spin_wait is None else SpinWait.checked(spin_wait)
    heartbeat = None
    if heartbeat_timeout is not None:
        heartbeat = Heartbeat.for_timeout(heartbeat_timeout)
        flag = ("--heartbeat-timeout", repr(float(heartbeat_timeout)))
        specs = {r: s if s.address is not None else dataclasses.replace(s, argv=(*s.argv, *flag))
                 for r, s in specs.items()}

    setup = max(step_timeout, 120.0)
    timeouts = Timeouts(
        connect=connect_timeout,
        step=step_timeout,
        default=max(10.0, connect_timeout),
        per_op={"configure": setup, "initialize": setup, "finalize": max(60.0, connect_timeout),
                "export": setup, "import": setup},
    )
    remote = {s.name: s.address for s in specs.values() if s.address is not None}
    if wait is not None and remote:
        log.info("waiting up to %g s for %s", wait, remote)
        wait_for_servers(remote, wait, security={s.name: s.security for s in specs.values()})
    with contextlib.ExitStack() as stack:
        spawned = _spawn_all(stack, specs, start_timeout)
        eps: dict[str, Endpoint] = {}
        for role, spec in specs.items():
            address = spec.address or spawned[role]
            client = SolverClient(
                address, spec.name, timeouts=timeouts, heartbeat=heartbeat, spin_wait=spin,
                security=spec.security if spec.address is not None else None,
            )
            stack.callback(client.close)
            eps[role] = client
        # The spawned servers are stopped by the stack (SIGTERM, then SIGKILL): a server
        # takes ``shutdown`` only from its session's owner, and the run has ended its
        # sessions by now.
        yield eps
