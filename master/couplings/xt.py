"""X-T (displacement/force) coupling, paper §3 Eq. (3a)-(4), Fig. 4.

::

    upper (vehicle / mass 1)                 lower (soil / mass 2)
      owns the ballast element    <-- ground_motion [q_g, dq_g] ---
      f = kb (q_g - q_s) + ...    --- ballast_force f_s/g ------->  applies f

The upper side receives the ground motion, owns the coupling element and
sends the force it computes; the lower side applies that force.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

from .base import CouplingType, Link, PowerTerm

__all__ = ["XT"]


class XT(CouplingType):
    NAME = "x-t"
    LINKS = (
        Link("lower", "ground_motion", "upper"),
        Link("upper", "ballast_force", "lower"),
    )
    MONITORED: ClassVar[Mapping[str, tuple[str, ...]]] = {"upper": ("sleeper_motion",)}
    POWER: ClassVar[Mapping[str, PowerTerm]] = {
        # upper: its own element's force, between the ground motion it received and its
        # own sleeper, on that received ground motion
        "upper": PowerTerm(("ballast_force", "output"), ("ground_motion", "input"),
                           element=(("ground_motion", "input"), ("sleeper_motion", "output"))),
        # lower: the force it received times its own ground velocity
        "lower": PowerTerm(("ballast_force", "input"), ("ground_motion", "output")),
    }
