"""The conformance kit (``railcosim check``) passes against a running vehicle server.

The server is a real subprocess (``python -m railcosim.vehicle_server``) on an
ephemeral loopback port; the kit configures it with the small payload the
vehicle advertises in ``capabilities.extra.conformance`` and drives every
rule of PROTOCOL.md §13.
"""

from __future__ import annotations

import sys

from railcosim.protocol.conformance import RULES, run_checks
from railcosim.protocol.testing import spawn_server


def test_conformance_kit_passes_against_the_vehicle_server():
    argv = [sys.executable, "-m", "railcosim.vehicle_server"]
    with spawn_server(argv, timeout=120) as (ep, _proc):
        results = run_checks(ep, timeout=60)
    assert [r.rule_id for r in results] == list(RULES)
    bad = [r.line() for r in results if not r.passed or r.skipped]
    assert not bad, bad
