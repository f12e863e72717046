"""Mapping registry: ``MAPPINGS[name]`` is the class that maps between non-matching
coupling points (:mod:`.base`); :data:`NO_MAPPING` allows none (points must match)."""

from .base import CouplingMap, MappingError, PointMapping, Points, is_force
from .linear import Linear
from .nearest import Nearest

MAPPINGS: dict[str, type[PointMapping]] = {"nearest": Nearest, "linear": Linear}

#: The ``mapping`` choice that maps nothing: two sides whose points differ are refused.
NO_MAPPING = "none"

__all__ = ["MAPPINGS", "NO_MAPPING", "CouplingMap", "Linear", "MappingError", "Nearest",
           "PointMapping", "Points", "is_force"]
