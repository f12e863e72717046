"""Coupling types registry: ``COUPLING_TYPES[name]`` is the strategy class."""

from .base import CouplingType, Link, PowerTerm, SolverInfo
from .xt import XT
from .xx import XX

COUPLING_TYPES: dict[str, type[CouplingType]] = {"x-t": XT, "x-x": XX}

__all__ = ["COUPLING_TYPES", "XT", "XX", "CouplingType", "Link", "PowerTerm", "SolverInfo"]
