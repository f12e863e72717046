"""Memory an OpenSees model of the box takes, estimated before it is built.

Two parts, calibrated on this package's models (resident-set growth measured
with /proc/self/status, soft soil, 0.6 m elements, SparseSPD):

* the domain (nodes, stdBrick elements with their 8 material points and
  cached K_init, dashpot elements, constraints): 9.4 kB per brick at 14,850
  DOF (25 kB at 4,374 DOF, where fixed costs dominate), so 10 kB per brick;
* the factorised effective matrix: sparse Cholesky of a 3D grid grows like
  N^(4/3) (nested-dissection-like orderings); measured 23.3 and 23.7 x N^(4/3)
  12-byte entries at 4,374 and 14,850 DOF, so 25 x N^(4/3) x 12 bytes.

The estimate is what ``configure`` (and ``validate``) checks against ``memory_limit``
(default 80 % of the available memory) before OpenSees allocates anything.
"""

from __future__ import annotations

from .geometry import Box

__all__ = ["BYTES_PER_BRICK", "FACTOR_COEFFICIENT", "memory_estimate"]

BYTES_PER_BRICK = 10e3
FACTOR_COEFFICIENT = 25.0


def memory_estimate(box: Box) -> float:
    """Bytes the OpenSees model of ``box`` will hold once its matrix is factorised."""
    n = float(box.n_dofs)
    return BYTES_PER_BRICK * box.n_elements + 12.0 * FACTOR_COEFFICIENT * n ** (4.0 / 3.0)
