"""The two-mass oscillator: the exactly solvable co-simulation benchmark.

Two masses on springs, split at the coupling spring kc::

    ////  k1  [m1]  kc  [m2]  k2  ////
          x1 up        x2 up

Mass 1 plays the sleeper (role "upper", owns kc in X-T), mass 2 the ground
(role "lower"). Each :class:`~railcosim.oscillator_server.solver.OscillatorSolver`
integrates its own mass *exactly* over a macro step (the input is a
polynomial, so the augmented system is linear and autonomous), so a
co-simulation's error against :mod:`railcosim.oscillator_server.reference` is the
coupling error alone. Physics only: this package imports no ZeroMQ.
"""

from .params import OscillatorParams
from .reference import exact_solution

__all__ = ["OscillatorParams", "exact_solution"]
