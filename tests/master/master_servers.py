"""Solver servers in their own processes for the master's socket tests.

Imported by name (``from master_servers import ...``; pytest puts this
folder on sys.path for its test modules). There is deliberately no
conftest.py here: several test folders may have one, and which module
``import conftest`` finds then depends on the collection order. Nor is tests/
a package (no ``__init__`` module there): a package named "master" there would
shadow the real one.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent

OSCILLATOR_ARGV = [sys.executable, "-m", "railcosim.oscillator_server", "--log-level", "WARNING"]
VARIANT_ARGV = [
    sys.executable,
    str(HERE / "oscillator_variants_server.py"),
    "--log-level",
    "WARNING",
]


@contextlib.contextmanager
def server_pair(upper_argv, lower_argv, *, step_timeout=20.0, lower_step_timeout=None):
    """Two servers in their own processes on ephemeral loopback ports, with clients.

    Yields ({role: SolverClient}, {role: Popen}); the processes are killed and
    reaped at the end whatever happened (railcosim.protocol.testing.spawn_server).
    """
    from railcosim.protocol.client import SolverClient, Timeouts
    from railcosim.protocol.testing import spawn_server

    with contextlib.ExitStack() as stack:
        eps, procs = {}, {}
        for role, name, argv, limit in (
            ("upper", "mass1", upper_argv, step_timeout),
            ("lower", "mass2", lower_argv, lower_step_timeout or step_timeout),
        ):
            address, proc = stack.enter_context(spawn_server(argv, timeout=60.0))
            client = SolverClient(address, name, timeouts=Timeouts(step=limit))
            stack.callback(client.close)
            eps[role], procs[role] = client, proc
        yield eps, procs


@pytest.fixture(scope="session")
def oscillator_servers():
    """Two healthy oscillator servers, shared by every socket test of the session.

    Test modules load this module as a plugin (``pytest_plugins =
    ["master_servers"]``), so there is one fixture definition and one pair.
    """
    with server_pair(OSCILLATOR_ARGV, OSCILLATOR_ARGV) as (eps, _):
        yield eps
