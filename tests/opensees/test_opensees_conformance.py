"""The OpenSees soil server passes the conformance kit for everything it declares.

``railcosim check`` (railcosim.protocol.conformance.run_checks) against a fresh server
process, once with the configure payload the server advertises (X-T, three coupling
points in ``coupling.interface``) and once in X-X with the same points. The
server declares ``rollback = false`` (OpenSees has no exact in-memory restore),
so rule R1 must be the only one skipped, and only after the kit has seen
``save`` refused with UNSUPPORTED; the validate and schema rules run (the
server publishes ``model_schema`` and implements validate).
"""

from __future__ import annotations

import pytest
from opensees_cases import XX, needs_opensees, spawn_opensees
from railcosim.protocol.conformance import RULES, run_checks
from railcosim.protocol.solver import CouplingSpec

pytestmark = needs_opensees


def _payload() -> dict:
    # The server's advertised model and points, read from the package as a third party's
    # user would.
    from examples.opensees_soil.solver import CONFORMANCE_INTERFACE, CONFORMANCE_MODEL

    return {"model": CONFORMANCE_MODEL,
            "coupling": CouplingSpec(*XX, interface=CONFORMANCE_INTERFACE)}


@pytest.mark.parametrize("xx", [False, True], ids=["advertised-x-t", "x-x"])
def test_conformance_kit_passes_what_is_declared(xx):
    with spawn_opensees() as (endpoint, _proc):
        results = run_checks(endpoint, timeout=60.0, **(_payload() if xx else {}))
    failed = [r.line() for r in results if not r.passed and not r.skipped]
    skipped = {r.rule_id: r.reason for r in results if r.skipped}
    assert not failed, "\n".join(failed)
    assert set(skipped) == {"R1"}, skipped
    assert "UNSUPPORTED" in skipped["R1"] and "rollback=False" in skipped["R1"]
    assert len(results) == len(RULES)
