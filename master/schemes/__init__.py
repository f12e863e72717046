"""Scheme registry: ``SCHEMES[name]`` is the scheme class."""

from .base import Scheme
from .gauss_seidel import GaussSeidel
from .jacobi import Jacobi

SCHEMES: dict[str, type[Scheme]] = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel}

__all__ = ["SCHEMES", "GaussSeidel", "Jacobi", "Scheme"]
