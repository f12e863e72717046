"""The OpenSees model of the soil box, built and driven through OpenSeesPy.

OpenSees keeps one global domain per process (OpenSeesPy's module state), so
one :class:`OpenSeesDomain` lives at a time; building a new one wipes the
old. The model, command by command (OpenSees command manual):

* ``model basic -ndm 3 -ndf 3``; one ``node`` per grid node (tag = node
  number + 1) with ``mass`` = rho x tributary volume in x, y, z: lumped mass,
  because ``stdBrick`` would build a consistent mass matrix (the element's
  material density is therefore 0);
* ``nDMaterial ElasticIsotropic 1 E nu 0`` and one ``stdBrick`` per element
  (8-node trilinear hexahedron, 2x2x2 Gauss points: exact for the box's
  rectangular elements);
* ``rayleigh 0 0 beta 0``: C = beta*K_init (= beta*K, linear elastic); the
  stiffness-proportional factor on K_init rather than on the current tangent
  because OpenSees forms the current tangent of every element in every step
  for the latter (4-5x slower per step, same numbers for an elastic soil);
* ``fix``: the symmetry planes (normal component) and fixed faces;
* Lysmer-Kuhlemeyer dashpots: one ``zeroLength`` element per node of an
  absorbing face, from a fixed anchor node at the same place, with
  ``uniaxialMaterial Elastic 0 c`` (a pure dashpot) in each direction;
* rigid surfaces: ``equalDOF centre node 3`` for every other footprint
  node (vertical motion tied, horizontal free);
* X-X: the soil's copy of the ballast element (the interface's coupling
  element), a ``zeroLength`` with
  ``uniaxialMaterial Elastic k_b d_b`` from the centre node to a far node
  held at rest; the sleeper's motion q_s reaches the soil through the
  element as the equivalent nodal force k_b q_s + d_b dq_s/dt on the centre
  node (the same equations as moving the far node). Moving the far node by
  an imposed-displacement pattern instead would need a new pattern every
  macro step, and OpenSees renumbers and refactorises the whole system when
  a pattern holding ``sp`` constraints changes (1.0 s instead of 0.08 s per
  step at 5k DOF, and NaN with ``-factorOnce``); ``setNodeDisp`` on the
  fixed far node is overwritten by the constraint handler;
* loads: one ``Plain`` pattern with a ``Constant`` series holding the
  vertical force on each centre node, re-created before every microstep;
* analysis: ``RCM`` numberer, a sparse direct ``system`` (SparseSPD by
  default, :data:`~examples.opensees_soil.parameters.LINEAR_SOLVERS`),
  ``algorithm Linear -factorOnce`` (the effective matrix is factorised at
  the first microstep and reused; a new microstep size builds the analysis
  anew), ``integrator HHT (1+alpha)`` or ``Newmark 0.5 0.25`` for alpha = 0,
  ``analysis Transient``. Constraints: ``Transformation`` (exact), except
  with SparseSPD, which returns a wrong solution with it (0.13 % off at the
  first step of a 3-sleeper model with equalDOF; SuperLU and ProfileSPD
  agree with the built-in soil to 1e-16 there): ``Penalty`` with a factor
  1e8 x the largest diagonal of the effective matrix (agreement 2e-7).

Same process caveat: OpenSees' SparseSPD segfaults when Intel MKL (pypardiso)
is loaded in the same process; this server never loads it.
"""

from __future__ import annotations

import logging
import os
import tempfile

import numpy as np
from railcosim.protocol.errors import SolverFailure

from .geometry import Box
from .parameters import LINEAR_SOLVERS, OpenSeesSoilParameters

__all__ = ["OpenSeesDomain", "opensees"]

log = logging.getLogger(__name__)


def opensees():  # type: ignore[no-untyped-def]
    """The OpenSeesPy module (imported on first use: the package imports without it)."""
    import openseespy.opensees as ops

    return ops


#: Systems that need the Penalty handler: with Transformation (equalDOF) OpenSees' symmetric
#: sparse solvers return a wrong solution (module docstring); with Penalty they agree with the
#: built-in soil to 2e-7 (tests/opensees).
PENALTY_SYSTEMS = ("SparseSPD", "SparseSYM")
#: Penalty factor relative to the largest diagonal of the effective matrix: the constraint is
#: violated by ~1/PENALTY_RATIO of the motion, and 1e8 leaves 8 digits of the solve.
PENALTY_RATIO = 1e8
_BRICK = 1  # nDMaterial tag
_PATTERN = 1
_SERIES = 1
#: OpenSees brick node order (bottom face counter-clockwise, then top) in the box's local
#: numbering a + 2b + 4c.
_BRICK_ORDER = (0, 1, 3, 2, 4, 5, 7, 6)


class OpenSeesDomain:
    """The soil box as an OpenSees domain; ``ballast`` = (k_b, d_b) adds the X-X element."""

    def __init__(
        self,
        params: OpenSeesSoilParameters,
        box: Box,
        ballast: tuple[float, float] | None = None,
        log_dir: str | None = None,
    ):
        self.ops = opensees()
        self.params = params
        self.box = box
        self.ballast = ballast
        self._log_dir = tempfile.mkdtemp(prefix="opensees-soil-", dir=log_dir)
        self.log_path = os.path.join(self._log_dir, "opensees.log")
        self.dt: float | None = None
        self.system_size = 0
        self.centre_tags = [int(t) for t in box.footprints.centre + 1]
        self.receiver_tags = [int(t) for t in box.receivers.nodes + 1]
        self._call(self._build)

    # ---- errors ------------------------------------------------------------------

    def log_tail(self, since: int = 0, n: int = 2000) -> str:
        """OpenSees' messages (its ``opserr`` log) from byte ``since``, at most the last ``n``."""
        try:
            with open(self.log_path, "rb") as fh:
                fh.seek(since)
                text = fh.read().decode(errors="replace")
        except OSError:
            return ""
        text = text.replace("Process 0 Terminating", "").strip()
        return text[-n:] or "(OpenSees logged nothing)"

    def log_size(self) -> int:
        try:
            return os.path.getsize(self.log_path)
        except OSError:
            return 0

    def _call(self, fn, *args):  # type: ignore[no-untyped-def]
        """Run ``fn``; an OpenSees error becomes a SolverFailure quoting what OpenSees logged."""
        since = self.log_size()
        try:
            return fn(*args)
        except Exception as exc:
            if type(exc).__name__ != "OpenSeesError":
                raise
            raise SolverFailure(f"OpenSees refused a command: {self.log_tail(since)}") from exc

    # ---- model -------------------------------------------------------------------

    def _build(self) -> None:
        ops, box, p = self.ops, self.box, self.params
        ops.wipe()
        ops.logFile(self.log_path, "-noEcho")
        ops.model("basic", "-ndm", 3, "-ndf", 3)
        nx, ny, nz = box.n
        xa, ya, za = (box.axis(d) for d in range(3))
        mass = box.lumped_mass(p.material.rho)
        node, add_mass = ops.node, ops.mass
        tag = 1
        for k in range(nz):
            for j in range(ny):
                for i in range(nx):
                    node(tag, float(xa[i]), float(ya[j]), float(za[k]))
                    m = float(mass[k, j, i])
                    add_mass(tag, m, m, m)
                    tag += 1
        self._fix(box.fixed_mask())
        ops.nDMaterial("ElasticIsotropic", _BRICK, p.material.E, p.material.nu, 0.0)
        self._dashpots()
        self._bricks()
        self._rigid_surfaces()
        if self.ballast is not None:
            self._ballast_elements(*self.ballast)
        # C = beta*K_init on the bricks; the zeroLength elements are created with
        # -doRayleigh 0, so the dashpots and the ballast copy get no beta term.
        ops.rayleigh(0.0, 0.0, p.material.beta, 0.0)
        ops.timeSeries("Constant", _SERIES)
        ops.pattern("Plain", _PATTERN, _SERIES)

    def _fix(self, mask: np.ndarray) -> None:
        """One ``fix`` per constrained grid node with its three flags."""
        flags = mask.reshape(-1, 3)
        for n in np.nonzero(flags.any(axis=1))[0]:
            f = flags[n]
            self.ops.fix(int(n) + 1, int(f[0]), int(f[1]), int(f[2]))

    def _dashpots(self) -> None:
        """Anchor nodes and zeroLength dashpots on the absorbing faces."""
        ops, box = self.ops, self.box
        c = box.dashpots(self.params.material).reshape(-1, 3)
        nodes = np.nonzero(c.any(axis=1))[0]
        coords = np.stack(np.meshgrid(box.axis(2), box.axis(1), box.axis(0), indexing="ij"), -1)
        coords = coords.reshape(-1, 3)[:, ::-1]
        materials: dict[float, int] = {}
        first_anchor = box.n_nodes + 1
        first_element = box.n_elements + 1
        for q, n in enumerate(nodes):
            anchor = first_anchor + q
            x, y, z = (float(v) for v in coords[n])
            ops.node(anchor, x, y, z)
            ops.fix(anchor, 1, 1, 1)
            mats, dirs = [], []
            for comp in range(3):
                coef = float(c[n, comp])
                if coef == 0.0:
                    continue
                mt = materials.get(coef)
                if mt is None:
                    mt = len(materials) + 10
                    ops.uniaxialMaterial("Elastic", mt, 0.0, coef)
                    materials[coef] = mt
                mats.append(mt)
                dirs.append(comp + 1)
            ops.element("zeroLength", first_element + q, anchor, int(n) + 1, "-mat", *mats,
                        "-dir", *dirs, "-doRayleigh", 0)
        self._n_dashpots = int(nodes.size)
        self._next_material = len(materials) + 10

    def _bricks(self) -> None:
        ops, box = self.ops, self.box
        nx, ny, nz = box.n
        offs = [(c * ny + b) * nx + a for c in (0, 1) for b in (0, 1) for a in (0, 1)]
        order = [offs[q] for q in _BRICK_ORDER]
        element = ops.element
        tag = 1
        for k in range(nz - 1):
            for j in range(ny - 1):
                base = (k * ny + j) * nx + 1
                for i in range(nx - 1):
                    b0 = base + i
                    element("stdBrick", tag, *(b0 + o for o in order), _BRICK)
                    tag += 1

    def _rigid_surfaces(self) -> None:
        fp = self.box.footprints
        for r in range(fp.n):
            centre = int(fp.centre[r]) + 1
            for n in fp.nodes_of(r):
                if int(n) + 1 != centre:
                    self.ops.equalDOF(centre, int(n) + 1, 3)

    def _ballast_elements(self, k: float, d: float) -> None:
        ops, fp = self.ops, self.box.footprints
        mt = self._next_material
        ops.uniaxialMaterial("Elastic", mt, float(k), float(d))
        # Tags: grid nodes 1..N, dashpot anchors N+1..N+A, then these far nodes.
        first_far = self.box.n_nodes + self._n_dashpots + 1
        first_element = self.box.n_elements + self._n_dashpots + 1
        for r in range(fp.n):
            far = first_far + r
            x, y, z = ops.nodeCoord(self.centre_tags[r])
            ops.node(far, x, y, z)
            ops.fix(far, 1, 1, 1)
            ops.element("zeroLength", first_element + r, far, self.centre_tags[r], "-mat", mt,
                        "-dir", 3, "-doRayleigh", 0)

    # ---- analysis ----------------------------------------------------------------

    def _analysis(self, dt: float) -> None:
        ops, integ = self.ops, self.params.analysis
        ops.wipeAnalysis()
        ops.constraints(*self.constraint_handler(dt))
        ops.numberer("RCM")
        ops.system(*LINEAR_SOLVERS[integ.linear_solver])
        ops.algorithm("Linear", "-factorOnce")
        if integ.alpha == 0.0:
            ops.integrator("Newmark", 0.5, 0.25)
        else:
            ops.integrator("HHT", 1.0 + integ.alpha)
        ops.analysis("Transient")
        self.dt = dt

    def constraint_handler(self, dt: float) -> tuple[str | float, ...]:
        """``constraints`` arguments: Transformation (exact), or Penalty for the systems of
        :data:`PENALTY_SYSTEMS` with alpha = PENALTY_RATIO x the largest diagonal of the
        effective matrix, estimated as m_max / (beta_N dt^2) + E h_max."""
        system = LINEAR_SOLVERS[self.params.analysis.linear_solver][0]
        if system not in PENALTY_SYSTEMS:
            return ("Transformation",)
        a = self.params.analysis.alpha
        beta_n = 0.25 * (1.0 - a) ** 2
        m_max = float(self.box.lumped_mass(self.params.material.rho).max())
        diag = m_max / (beta_n * dt * dt) + self.params.material.E * max(self.box.h)
        return ("Penalty", PENALTY_RATIO * diag, PENALTY_RATIO * diag)

    def set_vertical_forces(self, upward: np.ndarray) -> None:
        """The vertical force (N, upward) on each rigid surface for the next microstep."""
        self._call(self._set_forces, upward)

    def _set_forces(self, upward: np.ndarray) -> None:
        ops = self.ops
        ops.remove("loadPattern", _PATTERN)
        ops.pattern("Plain", _PATTERN, _SERIES)
        load = ops.load
        for tag, f in zip(self.centre_tags, upward.tolist(), strict=True):
            load(tag, 0.0, 0.0, f)

    def advance(self, dt: float) -> bool:
        """One microstep of size ``dt``; False if OpenSees' analysis failed."""
        if self.dt is None or dt != self.dt:
            # -factorOnce keeps the factor of the first step: a new dt needs a new analysis.
            self._call(self._analysis, dt)
        rc = self._call(self.ops.analyze, 1, dt)
        if self.system_size == 0:
            self.system_size = int(self.ops.systemSize())
        return rc == 0

    def set_time(self, t: float) -> None:
        self._call(self.ops.setTime, t)

    # ---- readers -------------------------------------------------------------------

    def rigid_motion(self) -> np.ndarray:
        """(n, 2) [vertical displacement, velocity] of each rigid surface's centre node."""
        disp, vel = self.ops.nodeDisp, self.ops.nodeVel
        return np.array([[disp(t, 3), vel(t, 3)] for t in self.centre_tags])

    def receiver_velocity(self) -> np.ndarray:
        """(n_receivers, 3) velocities of the receiver nodes."""
        vel = self.ops.nodeVel
        return np.array([vel(t) for t in self.receiver_tags])

    def info(self) -> dict[str, object]:
        integ = self.params.analysis
        ops_alpha = 1.0 + integ.alpha
        return {
            "engine": "OpenSees (OpenSeesPy)",
            "opensees_version": str(self.ops.version()),
            "element": "stdBrick + ElasticIsotropic, lumped nodal mass",
            "damping": "rayleigh 0 0 beta 0 (beta*K_init) + zeroLength Lysmer dashpots",
            "integrator": "Newmark 0.5 0.25" if integ.alpha == 0.0 else f"HHT {ops_alpha:g}",
            "alpha": integ.alpha,
            "newmark_gamma": 0.5 - integ.alpha,
            "newmark_beta": 0.25 * (1.0 - integ.alpha) ** 2,
            "system": " ".join(str(a) for a in LINEAR_SOLVERS[integ.linear_solver]),
            "constraints": " ".join(f"{v:g}" if isinstance(v, float) else str(v)
                                    for v in self.constraint_handler(self.dt or 1.0)),
            "numberer": "RCM",
            "dashpot_elements": self._n_dashpots,
        }

    def close(self) -> None:
        """Wipe the OpenSees domain (releases its memory) and remove the log directory."""
        try:
            self.ops.wipe()
        finally:
            for name in os.listdir(self._log_dir):
                os.unlink(os.path.join(self._log_dir, name))
            os.rmdir(self._log_dir)
