"""``railcosim serve soil`` / ``python -m railcosim.soil_server``: serve the 3D FE soil
(lower subsystem)."""

from __future__ import annotations

from railcosim.protocol.serve_cli import make_serve_command

from .solver import SoilSolver

__all__ = ["serve_command"]

serve_command = make_serve_command(
    "soil",
    SoilSolver,
    "Serve the 3D finite-element soil (lower subsystem): X-T (ballast_force in) or X-X "
    "(sleeper_motion in, own ballast element); explicit matrix-free or HHT-alpha integration.",
)
