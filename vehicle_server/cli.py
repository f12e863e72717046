"""``railcosim serve vehicle`` / ``python -m railcosim.vehicle_server``: serve the upper subsystem.

The coupling type (x-t or x-x) is chosen by the master at configure time;
the model parameters (paper defaults) travel in the configure ``model`` map
(see :mod:`railcosim.vehicle_server.parameters`).
"""

from __future__ import annotations

from railcosim.protocol.serve_cli import make_serve_command

from .solver import VehicleSolver

__all__ = ["serve_command"]

serve_command = make_serve_command(
    "vehicle",
    VehicleSolver,
    "Serve the vehicle/track (upper) subsystem: wheelset, Hertz contact, rail, railpads, "
    "sleepers and ballast (paper §2); X-T and X-X coupling as the upper role.",
)
