"""``railcosim serve oscillator`` / ``python -m railcosim.oscillator_server``: serve one mass.

The role (upper = mass 1, lower = mass 2) is chosen by the master at
configure time, so the same command serves either mass.
"""

from __future__ import annotations

from railcosim.protocol.serve_cli import make_serve_command

from .solver import OscillatorSolver

__all__ = ["serve_command"]

serve_command = make_serve_command(
    "oscillator",
    OscillatorSolver,
    "Serve one mass of the two-mass oscillator benchmark (exact integration; "
    "the master picks the mass through the coupling role).",
)
