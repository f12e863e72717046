"""vehicle_server: the vehicle/track (upper) subsystem of the paper as a protocol server.

Physics (no ZeroMQ here): :mod:`~vehicle_server.parameters` (paper defaults,
validation), :mod:`~vehicle_server.track` (rail beam elements, railpads,
sleepers, ballast), :mod:`~vehicle_server.contact` (Hertz, Hermite shape
functions), :mod:`~vehicle_server.profile` (rail irregularity),
:mod:`~vehicle_server.banded` (banded kernels), :mod:`~vehicle_server.integrator`
(adaptive Newmark), :mod:`~vehicle_server.statics` (step 0),
:mod:`~vehicle_server.model` (the assembled model; public linear matrices),
:mod:`~vehicle_server.solver` (the :class:`~protocol.solver.Solver`).
Serving: :mod:`~vehicle_server.cli`, ``python -m vehicle_server``.
"""
