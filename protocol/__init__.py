"""railcosim wire protocol: messages, codec, runtime, client, Solver contract.

Imports no physics. See PROTOCOL.md for the normative specification.
"""

from .codec import PROTOCOL_VERSION, Limits
from .endpoint import Endpoint, Reply, StepStats
from .local import LocalEndpoint
from .runtime import SolverRuntime, State
from .signals import InputSignal
from .solver import Capabilities, ConfigureResult, CouplingSpec, OutputInfo, Solver, StepResult

__all__ = [
    "PROTOCOL_VERSION",
    "Capabilities",
    "ConfigureResult",
    "CouplingSpec",
    "Endpoint",
    "InputSignal",
    "Limits",
    "LocalEndpoint",
    "OutputInfo",
    "Reply",
    "Solver",
    "SolverRuntime",
    "State",
    "StepResult",
    "StepStats",
]
