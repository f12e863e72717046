"""railcosim wire protocol: messages, codec, runtime, client, Solver contract.

Imports no physics. See PROTOCOL.md for the normative specification.
"""

from .client import SolverClient, Timeouts, gather
from .codec import PROTOCOL_VERSION, Limits
from .endpoint import Endpoint, Reply, StepStats
from .local import LocalEndpoint
from .runtime import SolverRuntime, State
from .server import SolverServer
from .signals import InputSignal
from .solver import Capabilities, ConfigureResult, CouplingSpec, OutputInfo, Solver, StepResult
from .transport import Heartbeat

__all__ = [
    "PROTOCOL_VERSION",
    "Capabilities",
    "ConfigureResult",
    "CouplingSpec",
    "Endpoint",
    "Heartbeat",
    "InputSignal",
    "Limits",
    "LocalEndpoint",
    "OutputInfo",
    "Reply",
    "Solver",
    "SolverClient",
    "SolverRuntime",
    "SolverServer",
    "State",
    "StepResult",
    "StepStats",
    "Timeouts",
    "gather",
]
