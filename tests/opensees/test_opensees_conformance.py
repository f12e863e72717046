"""The OpenSees soil server passes the conformance kit for everything it declares.

``railcosim check`` (railcosim.protocol.conformance.run_checks) against a fresh server
process, once with the configure payload the server advertises (X-T) and
once in X-X. The server declares ``rollback = false`` (OpenSees has no exact
in-memory restore), so rule R1 must be the only one skipped, and only after
the kit has seen ``save`` refused with UNSUPPORTED.
"""

from __future__ import annotations

import pytest
from opensees_cases import XX, coupling, needs_opensees, spawn_opensees
from railcosim.protocol.conformance import RULES, run_checks

pytestmark = needs_opensees


def _model():
    # The server's advertised model, read from the package as a third party's user would.
    from examples.opensees_soil.solver import CONFORMANCE_MODEL

    return CONFORMANCE_MODEL


@pytest.mark.parametrize("spec", [None, XX], ids=["advertised-x-t", "x-x"])
def test_conformance_kit_passes_what_is_declared(spec):
    with spawn_opensees() as (endpoint, _proc):
        kw = {} if spec is None else {"model": _model(), "coupling": coupling(spec)}
        results = run_checks(endpoint, timeout=60.0, **kw)
    failed = [r.line() for r in results if not r.passed and not r.skipped]
    skipped = {r.rule_id: r.reason for r in results if r.skipped}
    assert not failed, "\n".join(failed)
    assert set(skipped) == {"R1"}, skipped
    assert "UNSUPPORTED" in skipped["R1"] and "rollback=False" in skipped["R1"]
    assert len(results) == len(RULES)
