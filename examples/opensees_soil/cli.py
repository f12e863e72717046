"""``python -m examples.opensees_soil``: serve the OpenSees soil (lower subsystem)."""

from __future__ import annotations

from railcosim.protocol.serve_cli import make_serve_command

from .solver import OpenSeesSoilSolver

__all__ = ["serve_command"]

serve_command = make_serve_command(
    "opensees",
    OpenSeesSoilSolver,
    "Serve the soil computed by OpenSees (OpenSeesPy): X-T (ballast_force in) or X-X "
    "(sleeper_motion in, own copy of the coupling element); rigid footprints at the coupling "
    "points the upper solver declares; HHT-alpha; no rollback.",
)
