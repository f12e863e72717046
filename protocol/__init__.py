"""railcosim wire protocol: messages, codec, runtime, client, Solver contract.

Imports no physics. See PROTOCOL.md for the normative specification.
"""

PROTOCOL_VERSION = (1, 0)
