"""The contract for anyone writing a solver: the :class:`Solver` base class.

A solver is a plain Python object. The server runtime (``railcosim.protocol.server``)
wraps it, speaks ZeroMQ and msgpack, enforces the state machine and turns
exceptions into error replies; the solver itself never sees a socket.
Third-party solvers in other languages implement the same rules directly
against PROTOCOL.md.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .errors import (
    BadShape,
    Divergence,
    Interrupted,
    InvalidArgument,
    NonFinite,
    SolverFailure,
    StateError,
    Unsupported,
)
from .finite import all_finite
from .signals import MAX_ORDER, InputSignal
from .state_tree import check_like, decode, encode
from .variables import VARIABLES, variable_shape

__all__ = [
    "COUPLING_KEYS",
    "COUPLING_ROLES",
    "STATE_FORMAT",
    "STATE_FORMAT_VERSION",
    "Capabilities",
    "ConfigureResult",
    "CouplingSpec",
    "Interface",
    "OutputInfo",
    "Solver",
    "StepResult",
    "check_role_variables",
    "check_step_time",
    "configure_fingerprint",
]

COUPLING_ROLES = ("upper", "lower")


@dataclass(frozen=True)
class Capabilities:
    """What a solver declares in ``hello`` (PROTOCOL.md §5.1).

    ``coupling`` maps a coupling type ("x-t", "x-x") to the roles the solver
    can play in it ("upper" = owns the sleepers/vehicle side, "lower" = owns
    the ground). ``rollback`` is True when save/restore is exact; ``checkpoint`` (1.4)
    when a saved state can also be exported and imported into another session or process
    (PROTOCOL.md §5.11; it needs ``rollback``).
    ``model_schema``: the JSON Schema of the configure ``model`` map
    (:mod:`railcosim.protocol.schema`), None when the solver publishes none.
    """

    name: str
    version: str
    coupling: Mapping[str, tuple[str, ...]]
    input_orders: tuple[int, ...] = (0, 1, 2)
    rollback: bool = True
    description: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    model_schema: Mapping[str, Any] | None = None
    checkpoint: bool = False

    def __post_init__(self) -> None:
        if self.checkpoint and not self.rollback:
            raise ValueError("Capabilities: checkpoint=True needs rollback=True (an exported "
                             "state is a saved one)")

    def to_wire(self) -> dict[str, Any]:
        out = {
            "name": self.name,
            "version": self.version,
            "coupling": {k: list(v) for k, v in self.coupling.items()},
            "input_orders": list(self.input_orders),
            "rollback": self.rollback,
            "checkpoint": self.checkpoint,
            "description": self.description,
            "extra": dict(self.extra),
        }
        if self.model_schema is not None:
            out["model_schema"] = dict(self.model_schema)
        return out


@dataclass(frozen=True, eq=False)
class Interface:
    """The coupling points as the upper solver declares them and the lower one receives
    them (PROTOCOL.md §5.2): what the two sides must agree on, said once.

    ``coordinates`` (n_points, 3), m: x along the track (0 at the middle point), y from
    the track centre line, z up (0 at the ground surface). ``kind``: what each point is
    ("sleeper"). ``spacing`` (m): the pitch along x when the points are equally spaced,
    else None. ``element``: the coupling element at every point (``stiffness`` N/m,
    ``damping`` N s/m), which a lower solver that owns its own copy of it (X-X) uses.
    """

    coordinates: np.ndarray
    kind: str = "point"
    spacing: float | None = None
    element: Mapping[str, float] = field(default_factory=dict)

    def __eq__(self, other: object) -> bool:  # the coordinates are an array
        return (isinstance(other, Interface) and self.kind == other.kind
                and self.spacing == other.spacing and dict(self.element) == dict(other.element)
                and np.array_equal(self.coordinates, other.coordinates))

    __hash__ = None  # type: ignore[assignment]  # mutable array inside: not hashable

    @property
    def n_points(self) -> int:
        return int(self.coordinates.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """x of every point (m)."""
        return self.coordinates[:, 0]

    def to_wire(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "kind": self.kind,
            "coordinates": [[float(c) for c in row] for row in self.coordinates],
            "element": {k: float(v) for k, v in self.element.items()},
        }
        if self.spacing is not None:
            out["spacing"] = float(self.spacing)
        return out

    @classmethod
    def from_wire(cls, d: Any, path: str = "coupling.interface") -> Interface:
        if not isinstance(d, Mapping):
            raise InvalidArgument(path, f"must be a map, got {type(d).__name__}")
        unknown = sorted(set(d) - {"kind", "coordinates", "spacing", "element"})
        if unknown:
            raise InvalidArgument(f"{path}.{unknown[0]}",
                                  "unknown key; known: ['coordinates', 'element', 'kind', "
                                  "'spacing']")
        rows = d.get("coordinates")
        if not (isinstance(rows, list) and rows and all(
                isinstance(r, list) and len(r) == 3 and all(
                    isinstance(c, int | float) and not isinstance(c, bool) for c in r)
                for r in rows)):
            raise InvalidArgument(f"{path}.coordinates",
                                  "must be a non-empty list of [x, y, z] numbers (m)")
        coords = np.array(rows, dtype=np.float64)
        if not all_finite(coords):
            raise NonFinite(f"{path}.coordinates", "contains NaN or infinity")
        kind = d.get("kind", "point")
        if not isinstance(kind, str):
            raise InvalidArgument(f"{path}.kind", f"must be a string, got {kind!r}")
        spacing = d.get("spacing")
        if spacing is not None and (isinstance(spacing, bool) or not isinstance(
                spacing, int | float) or not (math.isfinite(spacing) and spacing > 0)):
            raise InvalidArgument(f"{path}.spacing", f"must be a number > 0 m, got {spacing!r}")
        element = d.get("element", {})
        if not isinstance(element, Mapping):
            raise InvalidArgument(f"{path}.element", f"must be a map, got {element!r}")
        for k, v in element.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InvalidArgument(f"{path}.element.{k}", f"must be a finite number, got {v!r}")
        return cls(coords, kind, None if spacing is None else float(spacing),
                   {str(k): float(v) for k, v in element.items()})


@dataclass(frozen=True)
class CouplingSpec:
    """What the master tells a solver about its place in the coupling.

    ``inputs``: variables it will receive every step; ``outputs``: variables
    it must return every step (initialize and step replies); ``input_order``:
    the polynomial order of the inputs (0 = ZOH). ``n_points`` is None when the
    solver derives the number of coupling points from its own model.
    ``interface``: the coupling points the other side declared (the lower solver
    receives the upper's), None when there are none to pass on. The defaults are for
    Python callers; on the wire every key but ``interface`` is required (:meth:`from_wire`).
    """

    type: str
    role: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    input_order: int = 0
    n_points: int | None = None
    interface: Interface | None = None

    def to_wire(self) -> dict[str, Any]:
        out = {
            "type": self.type,
            "role": self.role,
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "input_order": self.input_order,
            "n_points": self.n_points,
        }
        if self.interface is not None:
            out["interface"] = self.interface.to_wire()
        return out

    @classmethod
    def from_wire(cls, d: Mapping[str, Any]) -> CouplingSpec:
        """Parse configure's (or validate's) ``coupling`` map (PROTOCOL.md §5.2).

        Every key of :data:`COUPLING_KEYS` is required, ``n_points`` with nil allowed: a
        default would let a master that forgot ``input_order`` run at order 0 without
        anyone noticing. Keys of later minor versions are ignored (§12); ``interface``
        is optional (1.2)."""
        missing = [key for key in COUPLING_KEYS if key not in d]
        if missing:
            raise InvalidArgument(
                f"coupling.{missing[0]}",
                f"required; a coupling description holds {list(COUPLING_KEYS)} "
                "(n_points may be nil)",
            )
        return cls(
            type=_wire_str(d, "type"),
            role=_wire_str(d, "role"),
            inputs=_wire_names(d, "inputs"),
            outputs=_wire_names(d, "outputs"),
            input_order=_wire_count(d, "input_order", 0),
            n_points=None if d["n_points"] is None else _wire_count(d, "n_points", 1),
            interface=(None if d.get("interface") is None
                       else Interface.from_wire(d["interface"])),
        )


#: The keys every wire coupling description holds (PROTOCOL.md §5.2).
COUPLING_KEYS = ("type", "role", "inputs", "outputs", "input_order", "n_points")


def _wire_str(d: Mapping[str, Any], key: str) -> str:
    v = d[key]
    if not isinstance(v, str):
        raise InvalidArgument(f"coupling.{key}", f"must be a string, got {v!r}")
    return v


def _wire_count(d: Mapping[str, Any], key: str, lowest: int) -> int:
    # Counts must be integers on the wire: int() would truncate 2.7 to 2, take True for 1
    # and overflow on infinity.
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise InvalidArgument(f"coupling.{key}", f"must be an integer, got {v!r}")
    if v < lowest:
        raise InvalidArgument(f"coupling.{key}", f"must be >= {lowest}, got {v}")
    return v


def _wire_names(d: Mapping[str, Any], key: str) -> tuple[str, ...]:
    # A coupling without inputs or outputs couples nothing; a string would be taken
    # letter by letter; a repeated name is a master bug.
    names = d[key]
    if not (isinstance(names, list) and names and all(isinstance(x, str) for x in names)):
        raise InvalidArgument(
            f"coupling.{key}", f"must be a non-empty list of variable names, got {names!r}"
        )
    if len(set(names)) != len(names):
        raise InvalidArgument(f"coupling.{key}", f"names a variable twice: {names!r}")
    return tuple(names)


def check_role_variables(
    coupling: CouplingSpec,
    takes: Collection[str],
    provides: Collection[str],
    solver: str,
    *,
    needs_every_input: bool = True,
) -> None:
    """What one role of a solver exchanges, refused by the rule of PROTOCOL.md §5.2.

    ``takes``/``provides``: the catalogue variables the solver can take as inputs and
    return as outputs in ``coupling``'s type and role. A variable outside them is
    UNSUPPORTED (403) at its indexed field (``coupling.inputs[1]``), the same for an input
    as for an output, so a master reads one answer for "this solver cannot do that";
    names outside the catalogue never get here (:meth:`Solver._check_coupling` refuses
    them with INVALID_ARGUMENT at the same field). With ``needs_every_input`` an input
    of ``takes`` left out is INVALID_ARGUMENT naming ``coupling.inputs``: the solver
    cannot run without it.
    """
    for key, names, allowed, verb in (("inputs", coupling.inputs, takes, "takes"),
                                      ("outputs", coupling.outputs, provides, "provides")):
        for i, name in enumerate(names):
            if name not in allowed:
                raise Unsupported(
                    f"coupling.{key}[{i}]",
                    f"{solver} as {coupling.role!r} in {coupling.type!r} {verb} "
                    f"{sorted(allowed)}, not {name!r}",
                )
    left_out = [name for name in takes if name not in coupling.inputs]
    if needs_every_input and left_out:
        raise InvalidArgument(
            "coupling.inputs",
            f"{solver} as {coupling.role!r} in {coupling.type!r} needs inputs {left_out}, "
            f"got {list(coupling.inputs)}",
        )


@dataclass(frozen=True)
class OutputInfo:
    """Description of one output array: shape (``-1`` = varies per step) and unit."""

    shape: tuple[int, ...]
    unit: str
    description: str = ""

    def to_wire(self) -> dict[str, Any]:
        return {"shape": list(self.shape), "unit": self.unit, "description": self.description}


@dataclass(frozen=True)
class ConfigureResult:
    """What ``_configure_impl`` returns.

    ``n_points``: number of coupling points; ``point_positions``: their
    abscissa along the track (m), so the master can check both sides agree;
    ``outputs``: every output array the solver will return (coupling variables
    and monitored ones); ``info``: free-form facts for the results metadata
    (DOF count, static-equilibrium statement, microstep, ...); ``interface``:
    the coupling points this solver declares (an upper solver does, so the lower
    one can build its side of the interface from them), or None.
    """

    n_points: int
    outputs: Mapping[str, OutputInfo]
    point_positions: np.ndarray | None = None
    info: Mapping[str, Any] = field(default_factory=dict)
    interface: Interface | None = None


@dataclass
class StepResult:
    """What ``_step_impl`` returns: outputs at t+H and step statistics."""

    outputs: dict[str, np.ndarray]
    microsteps: int = 1
    iterations: int = 0
    stats: dict[str, Any] = field(default_factory=dict)


#: The layout of the states :meth:`Solver.export_state` writes (PROTOCOL.md §5.11): the
#: meta of :mod:`railcosim.protocol.state_tree`, this version of it.
STATE_FORMAT = "railcosim.state-tree"
STATE_FORMAT_VERSION = 1

#: Array names of the saved outputs in an exported state (the inner state's: ``s.<i>``).
_OUTPUTS_PREFIX = "o."
_INNER_PREFIX = "s."


def configure_fingerprint(model: Mapping[str, Any], coupling: CouplingSpec) -> str:
    """A digest of what a configure built (its ``model`` and ``coupling``): an exported
    state is imported only into a session whose configure has the same (PROTOCOL.md §5.11).
    SHA-256 of the canonical JSON of both (sorted keys; floats by their shortest repr, so
    equal values give equal digests)."""
    text = json.dumps({"model": model, "coupling": coupling.to_wire()}, sort_keys=True,
                      separators=(",", ":"), default=repr, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def check_step_time(t: float, H: float) -> None:
    """INVALID_ARGUMENT naming ``H`` for a step a solver cannot represent in double
    precision: one whose end ``t + H`` overflows, or an H that does not move the time
    (subnormal, or ``t + H == t``). The common part of a solver's own step checks."""
    if not math.isfinite(t + H):
        raise InvalidArgument("H", f"the step ends at t + H = {t!r} + {H!r} s, past the "
                              "largest double")
    if abs(H) < sys.float_info.min or t + H == t:
        raise InvalidArgument("H", f"{H!r} s is below the time resolution at t = {t!r} s "
                              "(subnormal, or t + H == t)")


def _time_matches(a: float, b: float) -> bool:
    d = a - b
    return d == 0.0 or abs(d) <= 1e-9 * max(1.0, abs(a), abs(b))


class Solver(ABC):
    """Base class of every solver served over the railcosim protocol.

    The public methods (``configure``, ``initialize``, ``step``, ``save``,
    ``restore``, ``outputs``, ``finalize``) do the bookkeeping (argument checks,
    time keeping, counters, wall time); subclasses implement the ``_*_impl``
    hooks. Rules for writers of a solver:

    1. Declare what you can do in :attr:`capabilities` — coupling types and
       the role you play in each ("upper" owns the sleepers and, in X-T, the
       ballast element; "lower" owns the ground), input polynomial orders,
       whether save/restore is exact. The master refuses any configuration
       that needs more, before any work starts.
    2. ``_configure_impl(model, coupling)`` receives the model parameters (a
       plain mapping of msgpack values, SI units) and a :class:`CouplingSpec`.
       Validate every parameter there and raise :class:`InvalidArgument`
       naming the parameter (dotted path, e.g. ``"model.rail.E"``) and its
       allowed range. Refuse a catalogue variable your role cannot take or provide
       with :func:`check_role_variables` (UNSUPPORTED at ``coupling.inputs[i]``;
       unknown names never reach you). Allocate everything the hot loop needs. Return
       a :class:`ConfigureResult` listing every output you will return.
    3. ``_initialize_impl(t0)`` puts the model in its initial state (for the
       railway: the static equilibrium of step 0) and returns the outputs at
       ``t0``. Coupling outputs are relative to that state. No input has arrived
       yet: an output that depends on an input uses the input's value at ``t0``
       as your model knows it (zero, relative to a static equilibrium).
    4. ``_step_impl(t, H, inputs)`` advances from ``t`` to exactly ``t + H``.
       ``inputs`` maps each input variable to an :class:`InputSignal`;
       evaluate it at your own microstep times (``signal.evaluate(tau, out)``).
       Return a :class:`StepResult` with every declared output at ``t + H``.
       Microsteps must end exactly on ``t + H``. An output that depends directly on
       an input (the upper's ballast force on the ground motion) uses the input
       polynomial's value at ``t + H``, ``signal.evaluate(t + H)``.
    5. Units are SI and signs are those of ``railcosim.protocol.variables``: motion
       positive upward, ballast force on the lower subsystem positive
       downward, both relative to the static state.
    6. If you cannot advance (Newton failure, tolerance not met, divergence),
       raise :class:`SolverFailure` (or :class:`Divergence`) with ``t`` and the
       reason, and leave the state exactly as it was before the step: the
       runtime keeps answering and the master decides.
    7. ``_save_impl()`` returns an object holding the complete state (copies,
       not views); ``_restore_impl(state)`` puts it back so that repeating a
       step after a restore is bit-identical. If you cannot, declare
       ``rollback=False``. Optionally, ``_save_into(previous)`` does the same
       reusing the buffers of ``previous``, a state this solver returned
       earlier that is being discarded (the runtime passes the state it
       overwrites under the same tag): large states then cost a copy, not an
       allocation; the default ignores ``previous`` and calls ``_save_impl()``.
    8. Never block forever, never print to stdout, log through ``logging``.
       Never mutate an array after returning it in outputs (the runtime may
       still be sending it).
    9. ``_finalize_impl()`` returns a small summary mapping (counters, totals)
       and releases large buffers.
    10. ``_validate_impl(model, coupling)`` checks a model (and, when not None,
       the coupling) exactly as ``_configure_impl`` does — the same errors with
       the same dotted fields — and returns what configure would (points,
       outputs, interface, info), without building the model's heavy parts and
       without changing the solver: a master checks a scenario with it before
       any session starts, even while another peer's session runs. Publish the
       model's JSON Schema as ``Capabilities.model_schema``
       (:mod:`railcosim.protocol.schema`); the conformance kit holds the two
       against each other. Optional: without it ``validate`` is UNSUPPORTED.
    11. Call :meth:`check_interrupted` between microsteps, and in any other loop that
       can run for more than a second (Newton iterations, assembly, a factorisation
       done in pieces). When the server process is told to stop (SIGTERM, SIGINT) the
       server calls :meth:`interrupt`, and your next check raises :class:`Interrupted`:
       the op is answered INTERRUPTED (503) and the process exits, instead of ignoring
       the signal until a step of minutes ends. The check is one attribute test (free in
       a hot loop). Your state after the raise does not matter: the session ends with the
       process. One compiled call that runs for minutes cannot be interrupted: split it
       into calls of a fraction of a second and check between them.
    12. Checkpoints (``checkpoint=True``, protocol 1.4): :meth:`export_state` turns a state
       ``save`` made into a msgpack-able meta map and arrays, and :meth:`import_state`
       turns those back into a state, refusing one of another solver, format or
       configure (INVALID_ARGUMENT naming ``args.state.<key>``). The inner part (what
       ``_save_impl`` returns) goes through ``_export_impl(inner) -> (meta, arrays)`` and
       ``_import_impl(meta, arrays) -> inner``; the defaults encode a tree of tuples,
       lists, dicts, arrays and plain values (:mod:`railcosim.protocol.state_tree`) and
       check an imported tree against the live state's shape (:func:`check_like`), so a
       solver whose state is such a tree gets checkpoints by declaring them. The state
       must be complete: everything a step reads that an earlier step changed. What
       configure rebuilds (factorisations, caches) need not be in it.
    """

    #: Set by subclasses, or override the property.
    CAPABILITIES: ClassVar[Capabilities]

    #: Set once by :meth:`interrupt`; a class default, so that it exists even for a subclass
    #: whose ``__init__`` forgets to call this one's.
    _interrupted: bool = False

    def __init__(self) -> None:
        self.time: float | None = None
        self.coupling: CouplingSpec | None = None
        self.config: ConfigureResult | None = None
        self.last_outputs: dict[str, np.ndarray] = {}
        self._input_shapes: dict[str, tuple[int, ...]] = {}
        self.counters: dict[str, float] = {}
        self._reset_counters()
        self._fingerprint = ""  # of the configure that built the model (rule 12)

    # ---- declared capabilities ------------------------------------------------

    @property
    def capabilities(self) -> Capabilities:
        return self.CAPABILITIES

    # ---- stopping the process (rule 11) ----------------------------------------

    def interrupt(self) -> None:
        """Make the next :meth:`check_interrupted` raise (the server calls it on SIGTERM,
        SIGINT or :meth:`~railcosim.protocol.server.SolverServer.close`; safe from a signal
        handler or another thread: it sets one attribute)."""
        self._interrupted = True

    @property
    def interrupted(self) -> bool:
        """True once the server process has been told to stop."""
        return self._interrupted

    def check_interrupted(self) -> None:
        """Raise :class:`Interrupted` if the server process has been told to stop (rule 11):
        call it between microsteps."""
        if self._interrupted:
            raise Interrupted(
                "interrupted: the server was told to stop (signal) and exits after this reply",
                t=self.time,
            )

    # ---- public bookkeeping methods (called by the runtime) -------------------

    def configure(self, model: Mapping[str, Any], coupling: CouplingSpec) -> ConfigureResult:
        self._check_coupling(coupling)
        result = self._configure_impl(model, coupling)
        self._check_result(result, coupling)
        self.coupling = coupling
        self.config = result
        self._fingerprint = configure_fingerprint(model, coupling)
        # What every step's inputs must look like, computed once (the per-step check compares).
        self._input_shapes = {v: variable_shape(v, result.n_points) for v in coupling.inputs}
        self.time = None
        self.last_outputs = {}
        self._reset_counters()
        return result

    def validate(self, model: Mapping[str, Any],
                 coupling: CouplingSpec | None = None) -> ConfigureResult:
        """Check ``model`` (and ``coupling`` when given) as :meth:`configure` would and say
        what configure would answer, changing nothing (rule 10)."""
        if coupling is not None:
            self._check_coupling(coupling)
        result = self._validate_impl(model, coupling)
        if coupling is not None:
            self._check_result(result, coupling)
        return result

    def _check_coupling(self, coupling: CouplingSpec) -> None:
        """The coupling against the declared capabilities and the variable catalogue, before
        the solver sees it (PROTOCOL.md §5.2)."""
        self._check_capabilities(coupling)
        self._check_variable_names(coupling)

    def _check_capabilities(self, coupling: CouplingSpec) -> None:
        """Type, role and input order outside the capabilities: UNSUPPORTED (403)."""
        caps = self.capabilities
        roles = caps.coupling.get(coupling.type)
        if roles is None:
            raise Unsupported(
                "coupling.type",
                f"solver {caps.name!r} does not support coupling type {coupling.type!r}; "
                f"it supports {sorted(caps.coupling)}",
            )
        if coupling.role not in roles:
            raise Unsupported(
                "coupling.role",
                f"solver {caps.name!r} cannot play role {coupling.role!r} in "
                f"{coupling.type!r}; it can play {list(roles)}",
            )
        if coupling.input_order not in caps.input_orders:
            raise Unsupported(
                "coupling.input_order",
                f"input order {coupling.input_order} not in declared {list(caps.input_orders)}",
            )

    @staticmethod
    def _check_variable_names(coupling: CouplingSpec) -> None:
        """A name outside the catalogue (PROTOCOL.md §6): INVALID_ARGUMENT at its indexed
        field. What the role can take or provide is the solver's to say
        (:func:`check_role_variables`: UNSUPPORTED at the same field)."""
        for key, names in (("inputs", coupling.inputs), ("outputs", coupling.outputs)):
            for i, name in enumerate(names):
                if name not in VARIABLES:
                    raise InvalidArgument(
                        f"coupling.{key}[{i}]",
                        f"unknown coupling variable {name!r}; known: {sorted(VARIABLES)}",
                    )

    def _check_result(self, result: ConfigureResult, coupling: CouplingSpec) -> None:
        missing = [n for n in coupling.outputs if n not in result.outputs]
        if missing:
            raise SolverFailure(f"solver does not provide required outputs {missing}")
        if coupling.n_points is not None and result.n_points != coupling.n_points:
            raise InvalidArgument(
                "coupling.n_points",
                f"master expects {coupling.n_points} coupling points, model has {result.n_points}",
            )

    def initialize(self, t0: float) -> dict[str, np.ndarray]:
        self._require_configured("initialize")
        if not math.isfinite(t0):
            raise NonFinite("t0", f"must be finite, got {t0!r}")
        outputs = self._initialize_impl(float(t0))
        self._check_outputs(outputs, float(t0))
        self.time = float(t0)
        self.last_outputs = outputs
        return outputs

    def step(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult:
        coupling = self.coupling
        if coupling is None or self.config is None or self.time is None:
            coupling = self._require_running("step")  # raises, naming what is missing
        now = self._check_step_args(t, H)
        self._check_inputs(coupling, inputs, t, H)
        self.check_interrupted()
        wall0 = time.perf_counter()
        result = self._step_impl(now, float(H), inputs)
        wall = time.perf_counter() - wall0
        t_new = now + H
        self._check_outputs(result.outputs, t_new)
        self.time = t_new
        self.last_outputs = result.outputs
        self.counters["steps"] += 1
        self.counters["microsteps"] += result.microsteps
        self.counters["iterations"] += result.iterations
        self.counters["wall_time"] += wall
        result.stats.setdefault("wall_time", wall)
        return result

    def save(self, reuse: Any = None) -> Any:
        """The complete state (rule 7). ``reuse``: a state this solver's ``save`` returned
        before that the caller discards now; its buffers may be overwritten and returned."""
        self._require_running("save")
        if not self.capabilities.rollback:
            raise Unsupported("save", "this solver declared rollback=False")
        inner = self._save_impl() if reuse is None else self._save_into(reuse[3])
        return (self.time, dict(self.last_outputs), dict(self.counters), inner)

    def restore(self, state: Any) -> None:
        self._require_running("restore")
        if not self.capabilities.rollback:
            raise Unsupported("restore", "this solver declared rollback=False")
        t, outputs, counters, inner = state
        self._restore_impl(inner)
        self.time = t
        self.last_outputs = dict(outputs)
        self.counters = dict(counters)

    def export_state(self, state: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """``(meta, arrays)`` of a state :meth:`save` returned (rule 12, PROTOCOL.md §5.11)."""
        self._require_checkpoint("export")
        t, outputs, counters, inner = state
        out_meta, out_arrays = encode(dict(outputs), prefix=_OUTPUTS_PREFIX,
                                      path="state.outputs")
        inner_meta, inner_arrays = self._export_impl(inner)
        clash = sorted(set(out_arrays) & set(inner_arrays))
        if clash or any(n.startswith(_OUTPUTS_PREFIX) for n in inner_arrays):
            raise SolverFailure(f"_export_impl named arrays {sorted(inner_arrays)} in the "
                                f"saved outputs' namespace {_OUTPUTS_PREFIX!r}")
        caps = self.capabilities
        meta = {
            "format": STATE_FORMAT,
            "format_version": STATE_FORMAT_VERSION,
            "solver": caps.name,
            "solver_version": caps.version,
            "fingerprint": self._fingerprint,
            "t": float(t),
            "counters": dict(counters),
            "outputs": out_meta,
            "inner": inner_meta,
        }
        return meta, {**out_arrays, **inner_arrays}

    def import_state(self, meta: Mapping[str, Any],
                     arrays: Mapping[str, np.ndarray]) -> Any:
        """The state ``meta`` and ``arrays`` (an :meth:`export_state` of a session configured
        alike) describe, for :meth:`restore`; INVALID_ARGUMENT naming ``args.state.<key>`` or
        ``arrays.<name>`` for a malformed or foreign one (rule 12). Changes nothing."""
        self._require_checkpoint("import")
        caps = self.capabilities
        for key, want in (("format", STATE_FORMAT), ("format_version", STATE_FORMAT_VERSION),
                          ("solver", caps.name)):
            got = meta.get(key)
            if got != want or type(got) is not type(want):
                raise InvalidArgument(f"args.state.{key}", f"must be {want!r} (this server's "
                                      f"{key}), got {got!r}")
        if meta.get("fingerprint") != self._fingerprint:
            raise InvalidArgument("args.state.fingerprint", "the state is of a session "
                                  "configured otherwise (another model or coupling): a state "
                                  "is imported only into a session of the same configure")
        t = meta.get("t")
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            raise InvalidArgument("args.state.t", f"must be a finite number (s), got {t!r}")
        counters = meta.get("counters")
        if not (isinstance(counters, Mapping) and set(counters) == set(self.counters) and all(
                isinstance(v, int | float) and not isinstance(v, bool)
                for v in counters.values())):
            raise InvalidArgument("args.state.counters", f"must map {sorted(self.counters)} "
                                  f"to numbers, got {counters!r}")
        out_arrays = {k: a for k, a in arrays.items() if k.startswith(_OUTPUTS_PREFIX)}
        inner_arrays = {k: a for k, a in arrays.items() if not k.startswith(_OUTPUTS_PREFIX)}
        outputs = decode(meta.get("outputs"), out_arrays, path="args.state.outputs")
        if not isinstance(outputs, dict) or set(outputs) != set(self.last_outputs) or not all(
                isinstance(a, np.ndarray) for a in outputs.values()):
            raise InvalidArgument("args.state.outputs", f"must map the outputs "
                                  f"{sorted(self.last_outputs)} to arrays")
        inner = self._import_impl(meta.get("inner"), inner_arrays)
        return (float(t), outputs, dict(counters), inner)

    def _require_checkpoint(self, op: str) -> None:
        self._require_running(op)
        if not self.capabilities.checkpoint:
            raise Unsupported(op, "this solver declared checkpoint=False")

    def outputs(self) -> dict[str, np.ndarray]:
        self._require_running("outputs")
        return self.last_outputs

    def finalize(self) -> dict[str, Any]:
        summary = dict(self.counters)
        if self.config is not None:
            summary.update(self._finalize_impl())
        self.time = None
        return summary

    # ---- hooks ----------------------------------------------------------------

    @abstractmethod
    def _configure_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec
    ) -> ConfigureResult: ...

    def _validate_impl(
        self, model: Mapping[str, Any], coupling: CouplingSpec | None
    ) -> ConfigureResult:
        raise Unsupported("validate", f"{type(self).__name__} does not implement validate")

    @abstractmethod
    def _initialize_impl(self, t0: float) -> dict[str, np.ndarray]: ...

    @abstractmethod
    def _step_impl(self, t: float, H: float, inputs: Mapping[str, InputSignal]) -> StepResult: ...

    def _save_impl(self) -> Any:
        raise Unsupported("save", f"{type(self).__name__} does not implement save/restore")

    def _restore_impl(self, state: Any) -> None:
        raise Unsupported("restore", f"{type(self).__name__} does not implement save/restore")

    def _save_into(self, previous: Any) -> Any:
        """``_save_impl()`` reusing ``previous``'s buffers where it can (rule 7)."""
        return self._save_impl()

    def _export_impl(self, inner: Any) -> tuple[Any, dict[str, np.ndarray]]:
        """``(meta, arrays)`` of the inner state ``_save_impl`` made (rule 12); arrays named
        ``s.<i>``. The default encodes a tree (:func:`railcosim.protocol.state_tree.encode`)."""
        return encode(inner, prefix=_INNER_PREFIX, path="state.inner")

    def _import_impl(self, meta: Any, arrays: Mapping[str, np.ndarray]) -> Any:
        """The inner state of an exported one (rule 12). The default decodes the tree and
        holds it against the live state's (:func:`railcosim.protocol.state_tree.check_like`):
        the same containers, keys, array shapes and dtypes, or INVALID_ARGUMENT naming the
        first difference."""
        tree = decode(meta, arrays, path="args.state.inner")
        check_like(tree, self._save_impl(), path="args.state.inner")
        return tree

    def _finalize_impl(self) -> dict[str, Any]:
        return {}

    # ---- helpers --------------------------------------------------------------

    def _reset_counters(self) -> None:
        self.counters = {"steps": 0, "microsteps": 0, "iterations": 0, "wall_time": 0.0}

    def _require_configured(self, op: str) -> CouplingSpec:
        if self.coupling is None or self.config is None:
            raise StateError(f"{op} before configure")
        return self.coupling

    def _require_running(self, op: str) -> CouplingSpec:
        coupling = self._require_configured(op)
        if self.time is None:
            raise StateError(f"{op} before initialize")
        return coupling

    def _check_step_args(self, t: float, H: float) -> float:
        """``t`` and ``H`` of a step (PROTOCOL.md §5.4); the solver's time, which the step
        starts from (never the request's ``t``: the time is accumulated, so a master's
        rounding never enters it)."""
        if not (math.isfinite(t) and math.isfinite(H)):
            raise NonFinite("t" if not math.isfinite(t) else "H", "must be finite")
        if not H > 0.0:
            raise InvalidArgument("H", f"macro step must be > 0, got {H!r}")
        now = float(self.time)  # type: ignore[arg-type]  # _require_running checked it
        if not _time_matches(t, now):
            raise InvalidArgument(
                "t", f"step starts at t = {t!r} but the solver is at t = {now!r}"
            )
        return now

    def _check_inputs(
        self, coupling: CouplingSpec, inputs: Mapping[str, InputSignal], t: float, H: float
    ) -> None:
        shapes = self._input_shapes
        if inputs.keys() != shapes.keys():
            # The first name out of place, so that the error names one array.
            extra = [n for n in inputs if n not in shapes]
            name = extra[0] if extra else next(n for n in shapes if n not in inputs)
            why = "is not a configured input" if extra else "is missing"
            raise InvalidArgument(
                f"inputs.{name}",
                f"{why}: every step carries exactly the inputs of coupling.inputs "
                f"{list(coupling.inputs)}, got {list(inputs)}",
            )
        for name, sig in inputs.items():
            want = shapes[name]
            if sig.shape != want:
                raise BadShape(
                    f"inputs.{name}", f"expected shape {want} per sample, got {tuple(sig.shape)}"
                )
            self._check_order(sig.order)
            if not (sig.finite or all_finite(sig.samples)):
                raise NonFinite(f"inputs.{name}", "contains NaN or infinity")
            if not (_time_matches(sig.t, t) and _time_matches(sig.H, H)):
                raise InvalidArgument(f"inputs.{name}", "signal interval differs from the step")

    def _check_order(self, order: int) -> None:
        """A step's input order outside ``capabilities.input_orders``: UNSUPPORTED."""
        orders = self.capabilities.input_orders
        if order > MAX_ORDER or order not in orders:
            raise Unsupported("order", f"input order {order} not in declared {list(orders)}")

    def _check_outputs(self, outputs: Mapping[str, np.ndarray], t: float) -> None:
        required = self.coupling.outputs if self.coupling is not None else ()
        for name in required:
            if name not in outputs:
                raise SolverFailure(f"solver did not return required output {name!r}", t=t)
        for name, arr in outputs.items():
            a = arr if type(arr) is np.ndarray else np.asarray(arr)
            if a.dtype.kind == "f" and not all_finite(a):
                # The run cannot go on from a non-finite state; say which output and when.
                raise Divergence(f"output {name!r} is not finite", t=t, output=name)
