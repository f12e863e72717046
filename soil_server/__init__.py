"""soil_server: the 3D finite-element soil (lower subsystem), served as ``soil``.

One concept a file:

=================  ===========================================================
parameters.py      configure ``model`` mapping -> frozen dataclasses (presets),
                   the sleepers and ballast from the upper's coupling interface
schema.py          the ``model`` map's JSON Schema (``capabilities.model_schema``)
mesh.py            structured box of 8-node hexahedra (element-size rule; its size
                   in closed form, checked before anything is built)
element.py         trilinear hexahedron stiffness (sum-factorised) and mass
assembly.py        element-by-element K (reference), per-node-type tables, CSR
kernels.py         numba kernels: matrix-free K*w, explicit update, CSR build
boundary.py        symmetry planes, Lysmer-Kuhlemeyer dashpots
rigid_surface.py   sleeper footprints tied to one vertical DOF each
receivers.py       surface receivers (PPV line + mid-sleeper point)
system.py          SoilGeometry (what validate builds), SoilSystem: the
                   semi-discrete model, assembled M, C, K
integrator.py      the integrators' common interface (Forcing, StepRecord)
explicit.py        central differences, lumped mass, matrix-free (default)
hht.py             HHT-alpha, factorised once
linear_solver.py   PARDISO (pypardiso) or SuperLU
analytic.py        Pekeris (Lamb's problem, nu = 1/4), Boussinesq, rigid-rectangle stiffness
snapshots.py       surface velocity VTU files for ParaView (meshio)
solver.py          SoilSolver: the Solver served over the protocol
cli.py             ``railcosim serve soil`` / ``python -m railcosim.soil_server``
=================  ===========================================================

For a monolithic vehicle+soil reference, build the same model in-process and
take its assembled matrices (see :mod:`railcosim.soil_server.system`)::

    from railcosim.soil_server.parameters import SoilParameters
    from railcosim.soil_server.system import SoilSystem
    red = SoilSystem(SoilParameters.from_mapping(model)).reduced_matrices()
    # red.M, red.C, red.K (scipy CSR), red.rigid_dofs[i] = DOF of sleeper i's
    # rigid surface (upward), red.T / red.red_index: full field <-> reduced DOFs.
"""
