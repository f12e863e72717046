"""Coupling types: which outputs of each solver become which inputs of the other.

A coupling type (paper §3; Busch 2016) is data plus a few checks:

* :attr:`CouplingType.LINKS`: each (source role, variable, target role) — an
  output of one solver that is the input of the other;
* :attr:`CouplingType.MONITORED`: further outputs each role must return
  (for the results and the energy monitor), never inputs;
* :attr:`CouplingType.POWER`: for each role, which force and which motion
  (own output or received input) give the power exchanged through the
  coupling element *as that side sees it*, and whether the side computes that
  force itself with the element (the energy residual monitor).

Public methods do the bookkeeping and checks, hooks (``_*_impl``) the
type-specific part; most types need no hook at all.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from railcosim.protocol.errors import CapabilityMismatch
from railcosim.protocol.finite import DOT_LIMIT
from railcosim.protocol.solver import COUPLING_ROLES, CouplingSpec
from railcosim.protocol.variables import VARIABLES, variable_shape

__all__ = ["CouplingType", "Link", "PowerTerm", "SolverInfo"]


@dataclass(frozen=True)
class Link:
    """Output ``variable`` of role ``source`` is the input of role ``target``."""

    source: str
    variable: str
    target: str


@dataclass(frozen=True)
class PowerTerm:
    """Power through the coupling element as seen by one side.

    P = sum_points force * velocity, with ``force`` a force variable
    (positive downward on the lower subsystem) and ``velocity`` a motion
    variable [q, dq/dt] (positive upward) whose motion the force works on; each is
    taken from the side's own ``"output"`` or received ``"input"``.

    ``element``: the side computes the force itself, with the coupling element
    (the stiffness k and damping d of the upper's declared interface) between two
    motions, (lower end, upper end): f = k (q_lower - q_upper) + d (v_lower - v_upper).
    The energy monitor (:mod:`railcosim.master.energy`) then integrates the spring part
    on the displacement the side uses and the damper part on its velocity channel,
    jumps of a held displacement included. None: the force is ``force`` as it is.
    """

    force: tuple[str, str]  # (variable, "input" | "output")
    velocity: tuple[str, str]
    element: tuple[tuple[str, str], tuple[str, str]] | None = None


@dataclass(frozen=True)
class SolverInfo:
    """What the master learnt about one solver from hello and configure."""

    role: str
    server: str  # endpoint name
    address: str
    capabilities: Mapping[str, Any]  # Capabilities.to_wire() form
    n_points: int | None = None
    point_positions: np.ndarray | None = None

    def describe(self) -> str:
        caps = self.capabilities
        return (
            f"server {self.server!r} ({caps.get('name', '?')} {caps.get('version', '?')} "
            f"at {self.address})"
        )


class CouplingType:
    """Base of the coupling strategies (see module doc)."""

    NAME: ClassVar[str]
    LINKS: ClassVar[tuple[Link, ...]]
    MONITORED: ClassVar[Mapping[str, tuple[str, ...]]]
    POWER: ClassVar[Mapping[str, PowerTerm]]
    #: Relative tolerance on point positions when both sides report them.
    POSITION_TOL: ClassVar[float] = 1e-6

    # ---- what flows where ---------------------------------------------------------

    def inputs(self, role: str) -> tuple[str, ...]:
        self._check_role(role)
        return tuple(link.variable for link in self.LINKS if link.target == role)

    def outputs(self, role: str) -> tuple[str, ...]:
        """Outputs role must return: its links' variables, then monitored ones."""
        self._check_role(role)
        sent = [link.variable for link in self.LINKS if link.source == role]
        return tuple(sent + [v for v in self.MONITORED.get(role, ()) if v not in sent])

    def sources(self, role: str) -> dict[str, str]:
        """input variable of ``role`` -> the role that produces it."""
        self._check_role(role)
        return {link.variable: link.source for link in self.LINKS if link.target == role}

    def spec(self, role: str, order: int, n_points: int | None = None) -> CouplingSpec:
        """The :class:`CouplingSpec` role is configured with."""
        return CouplingSpec(
            type=self.NAME,
            role=role,
            inputs=self.inputs(role),
            outputs=self.outputs(role),
            input_order=order,
            n_points=n_points,
        )

    # ---- checks at configure time -------------------------------------------------

    def check_capabilities(self, solvers: Mapping[str, SolverInfo], order: int) -> None:
        """One :class:`CapabilityMismatch` naming both sides if they cannot play their roles."""
        problems = []
        for role in COUPLING_ROLES:
            info = solvers[role]
            caps = info.capabilities
            roles = list((caps.get("coupling") or {}).get(self.NAME, ()))
            if role not in roles:
                have = {k: list(v) for k, v in (caps.get("coupling") or {}).items()}
                problems.append(
                    f"{info.describe()} cannot play role {role!r} in {self.NAME!r} "
                    f"(it declares {have})"
                )
            if order not in list(caps.get("input_orders", ())):
                problems.append(
                    f"{info.describe()} does not take input order {order} "
                    f"(it declares {list(caps.get('input_orders', ()))})"
                )
        problems += self._check_capabilities_impl(solvers, order)
        if problems:
            raise CapabilityMismatch(
                f"coupling {self.NAME!r} with input order {order} cannot be set up between "
                f"{solvers['upper'].describe()} as upper and {solvers['lower'].describe()} "
                f"as lower: " + "; ".join(problems),
                op="configure",
            )

    def check_points(self, solvers: Mapping[str, SolverInfo], hint: str = "") -> None:
        """Both sides must have the same coupling points (count; positions if both give them).

        ``hint``: what to do about a mismatch, added to the message."""
        up, lo = solvers["upper"], solvers["lower"]
        tail = f"; {hint}" if hint else ""
        if up.n_points != lo.n_points:
            raise CapabilityMismatch(
                f"coupling {self.NAME!r}: {up.describe()} (upper) has {up.n_points} coupling "
                f"points but {lo.describe()} (lower) has {lo.n_points}{tail}",
                op="configure",
            )
        if up.point_positions is not None and lo.point_positions is not None:
            worst = self.position_mismatch(up.point_positions, lo.point_positions)
            if worst is not None:
                a = np.asarray(up.point_positions, dtype=float).ravel()
                scale = max(1.0, float(np.max(np.abs(a), initial=0.0)))
                raise CapabilityMismatch(
                    f"coupling {self.NAME!r}: coupling point positions differ between "
                    f"{up.describe()} (upper) and {lo.describe()} (lower) by up to {worst:.3g} m "
                    f"(tolerance {self.POSITION_TOL * scale:.3g} m){tail}",
                    op="configure",
                )

    def position_mismatch(self, upper: np.ndarray, lower: np.ndarray) -> float | None:
        """None when the two sides' point positions agree to :attr:`POSITION_TOL` (relative
        to the upper's largest |x|, at least 1 m), else the largest difference (m; inf for
        another number of points)."""
        a = np.asarray(upper, dtype=float).ravel()
        b = np.asarray(lower, dtype=float).ravel()
        scale = max(1.0, float(np.max(np.abs(a), initial=0.0)))
        if a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=self.POSITION_TOL * scale):
            return None
        return float(np.max(np.abs(a - b))) if a.shape == b.shape else math.inf

    def check_outputs(
        self, role: str, arrays: Mapping[str, np.ndarray], n_points: int
    ) -> str | None:
        """None if ``arrays`` hold every required output of ``role`` in the right shape."""
        for name, want in self._expected_shapes(role, n_points):
            a = arrays.get(name)
            if a is None:
                return f"reply lacks required output {name!r}"
            got = np.shape(a)
            if got != want:
                return f"output {name!r} has shape {got}, expected {want}"
        return None

    def _expected_shapes(self, role: str, n_points: int) -> tuple[tuple[str, tuple], ...]:
        # Called for every reply: computed once per (role, n_points).
        cache = self.__dict__.setdefault("_shape_cache", {})
        key = (role, n_points)
        if key not in cache:
            cache[key] = tuple((v, variable_shape(v, n_points)) for v in self.outputs(role))
        return cache[key]

    # ---- energy monitor -----------------------------------------------------------

    def interface_power(
        self, role: str, inputs: Mapping[str, np.ndarray], outputs: Mapping[str, np.ndarray]
    ) -> float:
        """Power (W) through the coupling element as seen by ``role`` (:class:`PowerTerm`)."""
        self._check_role(role)
        return self._power_impl(role, inputs, outputs)

    def _power_impl(
        self, role: str, inputs: Mapping[str, np.ndarray], outputs: Mapping[str, np.ndarray]
    ) -> float:
        term = self.POWER[role]
        src = {"input": inputs, "output": outputs}
        f = np.asarray(src[term.force[1]][term.force[0]]).reshape(-1)
        v = np.asarray(src[term.velocity[1]][term.velocity[0]])[..., 1].reshape(-1)
        # Both read the strided rate column in place (no temporary of n points). A short
        # dot product is one single-threaded BLAS call (about a quarter of einsum's time
        # for 81 points); a long one may be handed to BLAS worker threads,
        # which einsum never uses.
        if f.size <= DOT_LIMIT:
            return float(f.dot(v))
        return float(np.einsum("i,i->", f, v))

    # ---- hooks --------------------------------------------------------------------

    def _check_capabilities_impl(self, solvers: Mapping[str, SolverInfo], order: int) -> list[str]:
        """Extra type-specific problems (none by default)."""
        return []

    # ---- helpers ------------------------------------------------------------------

    def _check_role(self, role: str) -> None:
        if role not in COUPLING_ROLES:
            raise ValueError(f"unknown role {role!r}; roles are {list(COUPLING_ROLES)}")

    @classmethod
    def describe(cls) -> str:
        lines = [f"{cls.NAME}:"]
        for link in cls.LINKS:
            unit = VARIABLES[link.variable].unit
            lines.append(f"  {link.source} --{link.variable} [{unit}]--> {link.target}")
        return "\n".join(lines)
