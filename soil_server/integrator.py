"""What both soil integrators share: the forcing interface, the step record, the base class.

An integrator advances the semi-discrete system of :class:`~railcosim.soil_server.system.SoilSystem`
(plus, in X-X, a spring ``k_extra`` and damper ``d_extra`` on each rigid DOF: the
soil's copy of the ballast element) from t to exactly t + H in equal
microsteps, asking a :class:`Forcing` for the external vertical force on each
rigid surface at every microstep time it needs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .parameters import IntegratorParameters
from .system import SoilSystem

__all__ = ["Forcing", "Integrator", "StepRecord", "copy_state"]


class Forcing(Protocol):
    """External force on the rigid surfaces as a function of time."""

    def rigid_force(self, tau: float, out: np.ndarray) -> None:
        """Write the upward force (N) on each rigid DOF at time ``tau`` into ``out`` (n,)."""


@dataclass
class StepRecord:
    """What one macro step produced besides the state: microsteps and receiver samples."""

    microsteps: int
    receiver_times: np.ndarray
    receiver_velocity: np.ndarray


class Integrator(ABC):
    """Base class: state buffers and their save/restore live in the subclass."""

    kind: str = ""

    def __init__(
        self,
        system: SoilSystem,
        params: IntegratorParameters,
        k_extra: np.ndarray,
        d_extra: np.ndarray,
    ):
        self.system = system
        self.params = params
        self.k_extra = np.ascontiguousarray(k_extra, dtype=np.float64)
        self.d_extra = np.ascontiguousarray(d_extra, dtype=np.float64)
        self.sample_every = system.params.receivers.sample_every
        self.count = 0  # microsteps since reset (receiver sampling phase)

    @property
    @abstractmethod
    def dt(self) -> float:
        """The microstep the integrator aims for (a macro step uses H / ceil(H / dt))."""

    def microsteps(self, H: float) -> int:
        return max(1, int(np.ceil(H / self.dt * (1.0 - 1e-12))))

    def _sample_buffers(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        every = self.sample_every
        n_samples = (self.count + n) // every - self.count // every
        nrec = self.system.receivers.n
        return np.empty(n_samples), np.empty((n_samples, nrec, 3))

    @abstractmethod
    def reset(self) -> None:
        """Back to rest (u = v = 0)."""

    @abstractmethod
    def advance(self, t: float, H: float, forcing: Forcing,
                check: Callable[[], None] | None = None) -> StepRecord:
        """Advance from t to t + H; on divergence raise Divergence with the state unchanged.
        ``check`` is called before every microstep and may raise (a stop request): the
        state is then put back as it was too."""

    @abstractmethod
    def ground_motion(self, t: float, forcing: Forcing | None) -> np.ndarray:
        """(n, 2) [q, dq/dt] of each rigid surface at the current time t."""

    @abstractmethod
    def displacement(self) -> np.ndarray:
        """Full displacement field (3, nz, ny, nx) at the current time (a copy)."""

    @abstractmethod
    def velocity(self) -> np.ndarray:
        """Full velocity field (3, nz, ny, nx) at the current time (a copy)."""

    @abstractmethod
    def save(self, reuse: Any = None) -> Any:
        """The complete state (copies). ``reuse``: a state this integrator saved before,
        being discarded: its buffers may be overwritten and returned."""

    @abstractmethod
    def restore(self, state: Any) -> None: ...

    def info(self) -> dict[str, Any]:
        return {"integrator": self.kind, "microstep": self.dt}


def copy_state(live: tuple[np.ndarray, ...], reuse: Any = None) -> list[np.ndarray]:
    """Copies of the ``live`` state arrays, written into ``reuse`` (the arrays of a state
    being discarded) when those are shaped, typed and writeable alike, else new ones."""
    if (isinstance(reuse, list | tuple) and len(reuse) == len(live) and all(
            isinstance(d, np.ndarray) and d.shape == x.shape and d.dtype == x.dtype
            and d.flags.writeable for d, x in zip(reuse, live, strict=True))):
        for d, x in zip(reuse, live, strict=True):
            np.copyto(d, x)
        return list(reuse)
    return [a.copy() for a in live]
