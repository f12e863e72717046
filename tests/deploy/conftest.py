"""Fixtures of the deployment tests (helpers: deploy_support.py, imported by name)."""

from __future__ import annotations

import pytest
from deploy_support import KeyRing


@pytest.fixture(scope="session")
def keyring(tmp_path_factory) -> KeyRing:
    from railcosim.protocol.security import generate_keys

    root = tmp_path_factory.mktemp("keys")
    clients = root / "clients"
    for name in ("upper", "lower", "intruder"):
        generate_keys(name, root)
    generate_keys("master", clients)
    # The secret stays beside the public key here for the test's convenience; on real
    # hosts only master.key is copied into each server's clients directory.
    return KeyRing(root, clients)
