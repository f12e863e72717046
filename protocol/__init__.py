"""railcosim wire protocol: messages, codec, runtime, client, Solver contract.

Imports no physics. See PROTOCOL.md for the normative specification.

The names below are loaded lazily (PEP 562): a physics package that imports
``railcosim.protocol.solver`` or ``railcosim.protocol.errors`` must not pull in ZeroMQ through
this ``__init__`` (physics knows no ZeroMQ).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SolverClient": "client",
    "Timeouts": "client",
    "gather": "client",
    "PROTOCOL_VERSION": "codec",
    "Limits": "codec",
    "Endpoint": "endpoint",
    "Reply": "endpoint",
    "StepStats": "endpoint",
    "LocalEndpoint": "local",
    "SolverRuntime": "runtime",
    "State": "runtime",
    "SolverServer": "server",
    "InputSignal": "signals",
    "Capabilities": "solver",
    "ConfigureResult": "solver",
    "CouplingSpec": "solver",
    "Interface": "solver",
    "OutputInfo": "solver",
    "Solver": "solver",
    "StepResult": "solver",
    "Heartbeat": "transport",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'railcosim.protocol' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
