"""The assembled vehicle/track model: linear matrices, contact geometry, kernel data.

This is also the public, pure-Python view of the upper subsystem for anyone
who needs its equations without the server (e.g. a monolithic vehicle + soil
reference)::

    from railcosim.vehicle_server.model import VehicleModel
    m = VehicleModel.from_mapping({"sleeper": {"n_coupling": 21}})
    M, C, K = m.M, m.C, m.K            # scipy.sparse CSR, n_dof x n_dof
    f_g = m.f_gravity                   # weights (N), downward negative
    m.dofs.coupling_dof                 # DOF of each coupling sleeper (n_c,)
    m.point_positions                   # their x (m)
    m.ground_k, m.ground_d              # n_dof x n_c: ballast load of the ground motion
    idx, val = m.contact_vector(t)      # g at time t: delta = val . q[idx] + r(x_c)
    m.hertz_force(delta)                # f = k_Hz delta^1.5 (0 if delta <= 0)
    st = m.static_state()               # step 0: static equilibrium, q (n_dof,)

The equations of motion in absolute displacements (upward, from the unloaded
state) are

    M q'' + C q' + K q = f_g + ground_k q_g + ground_d q_g' - g(t) f_c,

with q_g, q_g' the ground motion of the coupling sleepers (absolute = relative
to static, since the soil is held fixed at step 0) and g(t) the contact vector
at x_c(t) = x0 + v0 (t - t0). The ballast force on the soil (down +) of
coupling sleeper i is k_b (q_g,i - q_s,i) + d_b (q_g,i' - q_s,i'); the solver
reports it minus its static value. A soil model coupled monolithically to
this one replaces the prescribed q_g by its own surface DOFs and adds the
ballast force to them.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from railcosim.protocol.errors import SolverFailure

from .banded import KD, band_cholesky, to_rows
from .contact import contact_vector, hertz_force
from .integrator import (
    F_DB,
    F_KB,
    F_KHZ,
    F_LE,
    F_LOAD,
    F_NTOL,
    F_SPEED,
    F_T0,
    F_TOL,
    F_X0,
    F_XEND,
    F_XSTART,
    I_ADAPT,
    I_BUDGET,
    I_MAXH,
    I_MINH,
    I_MODE,
    I_NEL,
    I_NMAX,
    I_WHEEL,
    MODE_HERTZ,
    MODE_MOVING_FORCE,
    KernelData,
)
from .parameters import VehicleParams
from .profile import profile_table, profile_value, rail_profile
from .track import DofMap, TrackMatrices, assemble

__all__ = ["VehicleModel"]


class VehicleModel:
    """Model ``params`` assembled: matrices, DOF map, contact geometry, kernel data."""

    def __init__(self, params: VehicleParams):
        self.params = params
        self.track: TrackMatrices = assemble(params)
        samples, self.unevenness = rail_profile(params)
        #: The superposed profile samples the spline is built from (None: smooth rail).
        self.profile_samples = samples
        self.profile = profile_table(samples)
        self.x0 = params.start_position

    @classmethod
    def from_mapping(cls, model: Mapping[str, Any]) -> VehicleModel:
        return cls(VehicleParams.from_mapping(model))

    # ---- the linear equations ----

    @property
    def M(self) -> sp.csr_matrix:  # noqa: N802 (the paper's symbol)
        return self.track.M

    @property
    def C(self) -> sp.csr_matrix:  # noqa: N802 (the paper's symbol)
        return self.track.C

    @property
    def K(self) -> sp.csr_matrix:  # noqa: N802 (the paper's symbol)
        return self.track.K

    @property
    def f_gravity(self) -> np.ndarray:
        return self.track.f_gravity

    @property
    def ground_k(self) -> sp.csr_matrix:
        return self.track.ground_k

    @property
    def ground_d(self) -> sp.csr_matrix:
        return self.track.ground_d

    @property
    def dofs(self) -> DofMap:
        return self.track.dofs

    @property
    def n_dof(self) -> int:
        return self.track.dofs.n_dof

    @property
    def point_positions(self) -> np.ndarray:
        """x of the coupling sleepers (m)."""
        return self.dofs.sleeper_x[self.dofs.coupling].copy()

    # ---- contact geometry ----

    def wheel_position(self, t: float, t0: float = 0.0) -> float:
        """x_c(t) = x0 + v0 (t - t0)."""
        return self.x0 + self.params.wheelset.speed * (t - t0)

    def contact_vector(self, t: float, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """DOF indices and values of g at time t (delta = g . q + r)."""
        return contact_vector(self.dofs, self.wheel_position(t, t0))

    def rail_profile(self, x: float) -> float:
        return float(profile_value(float(x), *self.profile))

    def hertz_force(self, delta: float) -> float:
        return float(hertz_force(float(delta), self.params.contact.k_hz))

    def rail_deflection(self, q: np.ndarray, x: float) -> float:
        """w(x) of the rail in state q (Hermite interpolation)."""
        idx, val = contact_vector(self.dofs, x)
        return float(val[:4] @ q[idx[:4]])

    def static_state(self):
        """Step 0: the static equilibrium (see :mod:`railcosim.vehicle_server.statics`)."""
        from .statics import static_equilibrium

        return static_equilibrium(self)

    # ---- compiled-kernel data ----

    @cached_property
    def kernel_data(self) -> KernelData:
        p = self.params
        tr = self.track
        dm = tr.dofs
        Mb, Cb, Kb = (to_rows(A) for A in (tr.M, tr.C, tr.K))
        Mfac = np.zeros((dm.n_dof, KD + 1))
        if not band_cholesky(Mb, Mfac):  # masses > 0 are checked: only rounding gets here
            raise SolverFailure(
                "the mass matrix is not positive definite in double precision: the rail, "
                "sleeper and wheel masses span too many orders of magnitude")
        w = np.ones(dm.n_dof)
        w[dm.rail_theta] = dm.element_length
        fpar = np.zeros(12)
        fpar[F_X0] = self.x0
        fpar[F_SPEED] = p.wheelset.speed
        fpar[F_T0] = 0.0
        fpar[F_XSTART] = dm.x_start
        fpar[F_XEND] = dm.x_end
        fpar[F_LE] = dm.element_length
        fpar[F_KHZ] = p.contact.k_hz
        fpar[F_LOAD] = p.static_wheel_load
        fpar[F_KB] = p.ballast.k
        fpar[F_DB] = p.ballast.d
        fpar[F_TOL] = p.integrator.tolerance
        fpar[F_NTOL] = p.integrator.newton_tolerance
        ipar = np.zeros(8, dtype=np.int64)
        ipar[I_NEL] = dm.n_elements
        ipar[I_MODE] = MODE_HERTZ if p.contact.model == "hertz" else MODE_MOVING_FORCE
        ipar[I_MAXH] = p.integrator.max_halvings
        ipar[I_MINH] = p.integrator.min_halvings
        ipar[I_ADAPT] = int(p.integrator.adaptive)
        ipar[I_NMAX] = p.integrator.newton_max_iterations
        ipar[I_WHEEL] = dm.wheel
        ipar[I_BUDGET] = p.integrator.max_microsteps
        levels = p.integrator.max_halvings + 1
        return KernelData(
            Mb=Mb,
            Cb=Cb,
            Kb=Kb,
            Mfac=Mfac,
            f_gravity=tr.f_gravity.copy(),
            rail_dofs=np.ascontiguousarray(np.stack([dm.rail_w, dm.rail_theta], axis=1)),
            coupling_dofs=dm.coupling_dof.copy(),
            err_weight=w,
            prof_x=self.profile[0],
            prof_c=self.profile[1],
            fpar=fpar,
            ipar=ipar,
            lfac=np.zeros((levels, dm.n_dof, KD + 1)),
            lfac_h=np.zeros(levels),
            work=np.zeros((8, dm.n_dof)),
        )
