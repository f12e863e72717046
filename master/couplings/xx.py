"""X-X (displacement/displacement) coupling, paper §3 Eq. (5a)-(5b), Figs. 5 and 8.

::

    upper (vehicle / mass 1)                 lower (soil / mass 2)
      owns a ballast element      <-- ground_motion [q_g, dq_g] ---   owns its own copy
      reports ballast_force       --- sleeper_motion [q_s, dq_s] -->  reports soil_ballast_force

Both sides receive motion and each owns a copy of the coupling element; the
two ballast forces differ (action-reaction is violated by O(coupling error))
and both are recorded.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

from .base import CouplingType, Link, PowerTerm

__all__ = ["XX"]


class XX(CouplingType):
    NAME = "x-x"
    LINKS = (
        Link("lower", "ground_motion", "upper"),
        Link("upper", "sleeper_motion", "lower"),
    )
    MONITORED: ClassVar[Mapping[str, tuple[str, ...]]] = {
        "upper": ("ballast_force",),
        "lower": ("soil_ballast_force",),
    }
    POWER: ClassVar[Mapping[str, PowerTerm]] = {
        "upper": PowerTerm(("ballast_force", "output"), ("ground_motion", "input"),
                           element=(("ground_motion", "input"), ("sleeper_motion", "output"))),
        # lower: its own copy's force, between its ground and the sleeper motion it
        # received, on its own ground motion (the copy's energy is the upper's element's)
        "lower": PowerTerm(("soil_ballast_force", "output"), ("ground_motion", "output"),
                           element=(("ground_motion", "output"), ("sleeper_motion", "input"))),
    }
