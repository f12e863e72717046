"""The soil server as a subprocess (``python -m railcosim.soil_server``) passes the conformance kit.

The kit configures the server with the small model the server advertises in
``capabilities.extra.conformance`` (3 sleepers, X-T) and checks every rule of
PROTOCOL.md against the live process; a second run checks X-X the same way.
"""

from __future__ import annotations

import sys

import pytest
from railcosim.protocol.conformance import run_checks
from railcosim.protocol.solver import CouplingSpec
from railcosim.protocol.testing import spawn_server
from railcosim.soil_server.solver import CONFORMANCE_MODEL

SERVER = [sys.executable, "-m", "railcosim.soil_server", "--log-level", "WARNING"]


@pytest.mark.parametrize(
    "coupling",
    [
        None,  # the advertised payload (X-T)
        CouplingSpec("x-x", "lower", ("sleeper_motion",), ("ground_motion", "soil_ballast_force")),
    ],
)
def test_conformance_kit_passes(coupling):
    with spawn_server(SERVER, timeout=120.0) as (endpoint, _proc):
        kw = {} if coupling is None else {"model": CONFORMANCE_MODEL, "coupling": coupling}
        results = run_checks(endpoint, timeout=60.0, **kw)
    failed = [r.line() for r in results if not r.passed and not r.skipped]
    skipped = [r.line() for r in results if r.skipped]
    assert not failed, "\n".join(failed)
    assert not skipped, "\n".join(skipped)
