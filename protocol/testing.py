"""Test helpers: start a solver server subprocess on an ephemeral loopback port.

:func:`spawn_server` runs a serve command (anything built with
:func:`railcosim.protocol.serve_cli.make_serve_command`) with ``--bind
tcp://127.0.0.1:*``, ``--ready-file`` and ``--parent-pid`` (this process: the
one a server with ``--exit-with-parent`` dies with), waits until the endpoint is written
and the server answers ``ping``, yields ``(endpoint, process)``, and stops and
reaps the process on exit whatever happened: SIGTERM first (a serve command
stops at once on it, interrupting the op in progress, and closes its sockets),
SIGKILL after :data:`STOP_GRACE` seconds. A server started with CURVE options
needs ``security`` (a client hook, :class:`railcosim.protocol.security.CurveClient`)
for that readiness ping.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import zmq

from .codec import decode_reply, encode_request
from .transport import Heartbeat, SocketSecurity, make_dealer

__all__ = ["STOP_GRACE", "ServerStartError", "ping_raw", "spawn_server", "stop_process"]

#: s a spawned server has to exit after SIGTERM before it is killed.
STOP_GRACE = 3.0


class ServerStartError(RuntimeError):
    """The server process did not come up; the message holds the end of its stderr."""


def ping_raw(
    endpoint: str,
    timeout: float,
    context: zmq.Context | None = None,
    *,
    security: SocketSecurity | None = None,
) -> bool:
    """True when a ``ping`` to ``endpoint`` is answered within ``timeout`` seconds."""
    ctx = context or zmq.Context.instance()
    sock = make_dealer(ctx, endpoint, heartbeat=Heartbeat(), security=security)
    try:
        sock.send_multipart(encode_request(1, "ping"))
        if not sock.poll(int(timeout * 1000)):
            return False
        return decode_reply(sock.recv_multipart()).ok
    finally:
        sock.close(0)


def _tail(path: Path, n: int = 4000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


@contextlib.contextmanager
def spawn_server(
    argv: Sequence[str],
    timeout: float = 20.0,
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | Path | None = None,
    security: SocketSecurity | None = None,
    log_file: str | Path | None = None,
    bind: str = "tcp://127.0.0.1:*",
) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """Start ``argv + [--bind BIND, --ready-file F, --parent-pid PID]``; yield (endpoint,
    Popen). ``PID`` is this process's: a server started with ``--exit-with-parent`` exits
    when this process is gone, also when it goes before the server has finished starting.

    ``timeout`` bounds the start (import time included). The server's stderr
    goes to ``log_file`` (default: a temporary file), whose tail is in the
    :class:`ServerStartError` if it does not come up. ``bind`` defaults to a
    free loopback port; a fixed one lets a test restart a server at the same
    address.
    """
    with tempfile.TemporaryDirectory(prefix="railcosim-srv-") as tmp:
        ready = Path(tmp) / "endpoint"
        errlog = Path(log_file) if log_file is not None else Path(tmp) / "stderr.log"
        cmd = [*argv, "--bind", bind, "--ready-file", str(ready), "--parent-pid",
               str(os.getpid())]
        with open(errlog, "wb") as err:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
                env=None if env is None else dict(env),
                cwd=cwd,
            )
        try:
            endpoint = _wait_ready(proc, ready, errlog, timeout, security)
            yield endpoint, proc
        finally:
            stop_process(proc)


def stop_process(proc: subprocess.Popen[bytes], grace: float = STOP_GRACE) -> None:
    """SIGTERM, then SIGKILL if ``proc`` has not exited within ``grace`` s; reaped."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
    proc.wait(timeout=10)


def _wait_ready(
    proc: subprocess.Popen[bytes],
    ready: Path,
    errlog: Path,
    timeout: float,
    security: SocketSecurity | None,
) -> str:
    deadline = time.monotonic() + timeout
    while not ready.exists():
        if proc.poll() is not None:
            raise ServerStartError(
                f"server {proc.args!r} exited with {proc.returncode} before binding:\n"
                f"{_tail(errlog)}"
            )
        if time.monotonic() > deadline:
            raise ServerStartError(f"server did not bind within {timeout} s:\n{_tail(errlog)}")
        time.sleep(0.02)
    endpoint = ready.read_text().strip()
    while not ping_raw(
        endpoint, timeout=max(0.1, min(1.0, deadline - time.monotonic())), security=security
    ):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise ServerStartError(f"server at {endpoint} does not answer ping:\n{_tail(errlog)}")
    return endpoint
