"""``python -m examples.opensees_soil``: serve the OpenSees soil (lower subsystem)."""

from __future__ import annotations

import click
from railcosim.protocol.serve_cli import make_serve_command

from .solver import OpenSeesSoilSolver

__all__ = ["serve_command"]

serve_command = make_serve_command(
    "opensees",
    OpenSeesSoilSolver,
    "Serve the soil computed by OpenSees (OpenSeesPy): X-T (ballast_force in) or X-X "
    "(sleeper_motion in, own ballast element); HHT-alpha; no rollback.",
    params=[
        click.Option(
            ["--refuse-explicit", "explicit"],
            flag_value="refuse",
            default="hht",
            help="Refuse integrator.kind = 'explicit' (UNSUPPORTED) instead of integrating "
            "it by HHT-alpha with a warning.",
        )
    ],
)
