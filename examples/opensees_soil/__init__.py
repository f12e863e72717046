"""opensees_soil: a soil server backed by OpenSees, written as a third party would.

It uses only the public protocol SDK (``railcosim.protocol.solver``, ``railcosim.protocol.signals``,
``railcosim.protocol.errors``, ``railcosim.protocol.serve_cli``) and PROTOCOL.md, none of the
built-in ``soil_server``, and computes the same soil model with OpenSees
(OpenSeesPy): 8-node bricks, Lysmer dashpots, rigid sleeper footprints,
HHT-alpha. Served from a checkout of the repository::

    pip install 'railcosim[opensees]'        # OpenSeesPy; Debian also needs libblas3
    python -m examples.opensees_soil --bind tcp://*:5602
    railcosim check tcp://127.0.0.1:5602     # the conformance kit

One concept a file:

=============  ===============================================================
parameters.py  configure ``model`` mapping -> frozen dataclasses (same schema)
geometry.py    the box, faces, lumped masses, dashpots, footprints, receivers
domain.py      the OpenSees model: commands, analysis, loads, readers
memory.py      memory estimate checked at configure
solver.py      OpenSeesSoilSolver: the protocol Solver (X-T and X-X, lower role)
cli.py         the serve command (``railcosim.protocol.serve_cli.make_serve_command``)
=============  ===============================================================

docs/writing-a-soil-solver.md walks through it as the example of writing your
own soil solver.
"""
