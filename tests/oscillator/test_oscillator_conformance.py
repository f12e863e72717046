"""The oscillator server passes the conformance kit (``railcosim check``), using the
configure example it advertises in capabilities.extra["conformance"]."""

from __future__ import annotations

import sys

from click.testing import CliRunner
from railcosim.protocol.testing import spawn_server
from railcosim.railway.cli import main


def test_oscillator_server_is_conformant():
    argv = [sys.executable, "-m", "railcosim.oscillator_server", "--log-level", "WARNING"]
    with spawn_server(argv, timeout=60.0) as (endpoint, _):
        r = CliRunner().invoke(main, ["check", endpoint])
    assert r.exit_code == 0, r.output
    # every rule ran (the advertised example payload was used) and passed
    assert " 0 failed, 0 skipped" in r.output, r.output
    assert not [ln for ln in r.output.splitlines() if ln.startswith(("FAIL", "SKIP"))]
