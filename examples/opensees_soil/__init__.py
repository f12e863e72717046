"""opensees_soil: a soil server backed by OpenSees, written as a third party would.

It uses only the public protocol SDK (``railcosim.protocol.solver``, ``railcosim.protocol.signals``,
``railcosim.protocol.errors``, ``railcosim.protocol.schema``, ``railcosim.protocol.serve_cli``)
and PROTOCOL.md, none of the built-in ``soil_server``, and computes a 3D soil
half model with OpenSees (OpenSeesPy): 8-node bricks, Lysmer dashpots, rigid
sleeper footprints, HHT-alpha. Its configure ``model`` is its own (JSON Schema
in hello: ``material``, ``box``, ``footprint``, ``analysis``,
``memory_limit``, ``receivers``); the coupling points come from the upper
solver, as configure's ``coupling.interface``. Served from a checkout of the
repository::

    pip install 'railcosim[opensees]'        # OpenSeesPy; Debian also needs libblas3
    python -m examples.opensees_soil --bind tcp://127.0.0.1:5602
    railcosim check tcp://127.0.0.1:5602     # the conformance kit
    railcosim run examples/opensees_soil/ci.toml --soil-solver opensees

One concept a file:

=============  ===============================================================
parameters.py  the model's JSON Schema, and its parse into frozen dataclasses
geometry.py    the box under the coupling points: faces, masses, dashpots,
               footprints, receivers
domain.py      the OpenSees model: commands, analysis, loads, readers
memory.py      memory estimate checked at validate and configure
solver.py      OpenSeesSoilSolver: the protocol Solver (X-T and X-X, lower role)
cli.py         the serve command (``railcosim.protocol.serve_cli.make_serve_command``)
ci.toml        the CI scenario with a ``[soil]`` section in this server's schema
=============  ===============================================================

docs/writing-a-soil-solver.md walks through it as the example of writing your
own soil solver.
"""
