"""vehicle_server: the vehicle/track (upper) subsystem of the paper as a protocol server.

Physics (no ZeroMQ here): :mod:`~railcosim.vehicle_server.parameters` (paper defaults,
validation), :mod:`~railcosim.vehicle_server.schema` (the model's JSON Schema),
:mod:`~railcosim.vehicle_server.track` (rail beam elements, railpads,
sleepers, ballast), :mod:`~railcosim.vehicle_server.contact` (Hertz, Hermite shape
functions), :mod:`~railcosim.vehicle_server.profile` (rail irregularity),
:mod:`~railcosim.vehicle_server.banded` (banded kernels),
:mod:`~railcosim.vehicle_server.integrator`
(adaptive Newmark), :mod:`~railcosim.vehicle_server.statics` (step 0),
:mod:`~railcosim.vehicle_server.model` (the assembled model; public linear matrices),
:mod:`~railcosim.vehicle_server.solver` (the :class:`~railcosim.protocol.solver.Solver`).
Serving: :mod:`~railcosim.vehicle_server.cli`, ``python -m railcosim.vehicle_server``.
"""
