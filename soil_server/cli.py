"""``railcosim serve soil`` / ``python -m railcosim.soil_server``: serve the 3D FE soil
(lower subsystem).

``--memory-cap BYTES`` bounds the memory any peer's model may take on this server (the
soil refuses a larger mesh at validate and configure, from its estimate, before building
anything); without it the bound is 80 % of the memory available at each configure. A
model's ``mesh.memory_limit`` can only lower the bound, never raise it.

``--snapshot-root DIR`` is where a model's ParaView snapshots may go
(``snapshots.directory`` is relative to it; a peer cannot make the server write
elsewhere); the working directory by default.
"""

from __future__ import annotations

from pathlib import Path

import click
from railcosim.protocol.serve_cli import make_serve_command

from .solver import SoilSolver

__all__ = ["serve_command"]

serve_command = make_serve_command(
    "soil",
    SoilSolver,
    "Serve the 3D finite-element soil (lower subsystem): X-T (ballast_force in) or X-X "
    "(sleeper_motion in, own ballast element); explicit matrix-free or HHT-alpha integration.",
    params=[
        click.Option(
            ["--memory-cap"],
            type=click.FloatRange(min=0, min_open=True),
            default=None,
            metavar="BYTES",
            help="Most memory (bytes) a model may take on this server, whatever its "
            "mesh.memory_limit [default: 80 % of the memory available at configure].",
        ),
        click.Option(
            ["--snapshot-root"],
            type=click.Path(file_okay=False, path_type=Path),
            default=None,
            metavar="DIR",
            help="The directory ParaView snapshots go under: a model's snapshots.directory "
            "is relative to it and cannot leave it [default: the working directory].",
        ),
    ],
)
