"""Scenario files: TOML parsed once, at the edge, into frozen dataclasses.

A scenario names everything one run (or one study) needs; SI units throughout
(s, m, kg, N, Pa), stated again in the shipped files' comments::

    [run]        coupling "x-t" | "x-x", scheme "jacobi" | "gauss-seidel",
                 order 0..2 (input extrapolation; 0 = the paper's ZOH),
                 macro_step H (s), t_end (s), t0 (s, default 0),
                 first "vehicle" | "soil" (Gauss-Seidel order), startup
                 "auto" | "iterate" | "reduced" (order-2 start,
                 railcosim.master.cosimulation), mapping "linear" | "nearest" |
                 "none" (coupling points of the soil's own, railcosim.master.mappings)
    [endpoints]  optional: vehicle, soil ("tcp://host:port"; absent = spawn
                 locally), connect_timeout, step_timeout, heartbeat_timeout (s),
                 spin_wait (s the master may busy-wait for a fast solver's
                 reply before blocking, or for a slow one's around when it
                 is due; 0 = never; railcosim.protocol.spin)
    [vehicle]    the vehicle server's configure ``model`` map, its own schema (the
                 bundled vehicle's: wheelset, contact, rail, railpad, sleeper,
                 ballast, integrator, gravity, profile; paper Tables 1-2 defaults)
    [soil]       the soil server's ``model`` map, its own schema (the bundled soil's:
                 material, a preset "soft" | "medium" | "hard" (Table 3) or a table
                 {E, nu, rho, beta}; mesh; footprint; integrator {kind "explicit" |
                 "hht", ...}; snapshots); each server publishes its schema in hello
    [outputs]    results (HDF5 path template), receiver_distances (m),
                 receiver_x (m), receiver_sample_every (soil microsteps),
                 ppv_csv, bands_csv, figures (optional paths)
    [iteration]  optional: iterate every macro step to convergence (implicit
                 coupling, railcosim.master.iteration.IterationConfig fields: acceleration
                 "constant" | "aitken" | "iqn-ils", max_iterations, tolerance,
                 absolute_tolerance, omega, require_convergence, reuse); absent = the
                 paper's explicit coupling
    [alarm]      optional: the instability alarm (railcosim.master.stability.AlarmCriteria
                 fields, plus enabled and keep_going)
    [study]      optional: the matrix of ``railcosim study`` (StudySpec)

Each solver owns its section: ``[vehicle]`` is the vehicle server's configure
``model`` map as written, ``[soil]`` the soil server's (its keys are the soil
solver's own: a third-party soil brings its own schema), plus one composition
rule: the soil's ``receivers`` come from ``[outputs]`` (receiver_distances,
receiver_x, receiver_sample_every). What both solvers share is said once and
negotiated at configure: the vehicle declares its coupling points (the
coupling-zone sleepers and their ballast element) and the soil builds its
interface from them, so ``[soil]`` does not repeat the sleepers or the ballast. A
soil may instead declare coupling points of its own (the bundled soil: a
``[soil.track]`` with n_coupling and spacing, X-T only); the engine then maps the
coupling variables between the two point sets (``[run] mapping``: "linear" along
the track by default, "nearest", or "none" to refuse points that differ).

Every error is a :class:`ScenarioError` (a :class:`railcosim.master.config.ConfigError`,
hence a :class:`railcosim.protocol.errors.SetupError`) that names the key in the
file's dotted form and, where the key or its table appears in the file, the
line: ``paper.toml:12: run.macro_step: must be > 0 s, got -0.001``.
tomllib gives no positions, so lines come from a scan of the source for
``[table]`` headers and ``key =`` lines (inline tables: the line of the
key holding them). The solver sections are checked by the solvers
themselves (``Solver.validate``: the same check as their configure, the
soil's geometry included): in this process for the bundled solvers that the
run spawns, so a bad parameter is reported before any process starts; over
the protocol (``validate``, then ``configure``) for a remote or third-party
solver, before any step, the error's field mapped back to its key and line
the same way (:meth:`Scenario.error_for`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import string
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

from railcosim.master.config import ConfigError, CosimConfig
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.mappings import MAPPINGS, NO_MAPPING
from railcosim.protocol.errors import CosimError, InvalidArgument
from railcosim.protocol.solver import ConfigureResult, Interface, Solver
from railcosim.protocol.spin import DEFAULT_SPIN_BUDGET, MAX_SPIN_BUDGET
from railcosim.protocol.transport import MAX_HEARTBEAT_TIMEOUT, MIN_HEARTBEAT_TIMEOUT
from railcosim.soil_server.parameters import SoilParameters
from railcosim.vehicle_server.parameters import VehicleParams

__all__ = [
    "AlarmSection",
    "EndpointsSection",
    "OutputsSection",
    "RunCase",
    "RunSection",
    "Scenario",
    "ScenarioError",
    "StudySpec",
    "load_scenario",
    "parse_scenario",
]

COUPLINGS = ("x-t", "x-x")
SCHEMES = ("jacobi", "gauss-seidel")
ORDERS = (0, 1, 2)
FIRST = {"vehicle": "upper", "soil": "lower"}
STARTUP = ("auto", "iterate", "reduced")
#: How coupling variables cross between non-matching interface points (master.mappings).
MAPPING_CHOICES = (*MAPPINGS, NO_MAPPING)
SOIL_PRESETS = ("soft", "medium", "hard")  # paper Table 3; railcosim.soil_server.parameters.PRESETS

#: Placeholders allowed in output path templates (:meth:`Scenario.path`): ``name`` is
#: :attr:`Scenario.run_name`, ``variant`` its suffix of the non-default options ("" for
#: the defaults), ``integrator`` the soil's, ``iteration`` the acceleration or "none".
PATH_FIELDS = ("scenario", "name", "coupling", "scheme", "macro_step", "soil", "order",
               "integrator", "iteration", "mapping", "variant")
#: The bundled soil's integrator when its section names none (its schema's default).
DEFAULT_SOIL_INTEGRATOR = "explicit"


class ScenarioError(ConfigError):
    """A scenario value is missing, unknown, of the wrong type or impossible.

    ``key`` is the dotted key (``run.macro_step``), ``file`` and ``line``
    where it was found (None when unknown), ``reason`` the bare message.
    """

    def __init__(
        self,
        message: str,
        *,
        key: str | None = None,
        file: str | None = None,
        line: int | None = None,
        **kw: Any,
    ):
        self.key = key
        self.file = file
        self.line = line
        self.reason = message
        where = ""
        if file is not None:
            where = f"{file}:{line}: " if line is not None else f"{file}: "
        text = f"{where}{key}: {message}" if key is not None else f"{where}{message}"
        super().__init__(text, **kw)

    def located(self, file: str | None, line: int | None) -> ScenarioError:
        """The same error with the file and line filled in."""
        return ScenarioError(
            self.reason,
            key=self.key,
            file=self.file if self.file is not None else file,
            line=self.line if self.line is not None else line,
        )


def _fail(key: str, message: str) -> ScenarioError:
    return ScenarioError(message, key=key)


# ---- where keys are in the source ------------------------------------------------

_KEY = r"(?:[A-Za-z0-9_-]+|\"[^\"]*\"|'[^']*')"
_DOTTED = rf"{_KEY}(?:\s*\.\s*{_KEY})*"
_HEADER_RE = re.compile(rf"^\s*\[\[?\s*({_DOTTED})\s*\]\]?\s*(?:#.*)?$")
_KEYLINE_RE = re.compile(rf"^\s*({_DOTTED})\s*=\s*(.*)$")
_INLINE_KEY_RE = re.compile(rf"[{{,]\s*({_DOTTED})\s*=")


def _split_dotted(text: str) -> list[str]:
    return [p.strip().strip("\"'") for p in re.findall(_KEY, text)]


class LineIndex:
    """Line numbers (1-based) of the tables and keys of a TOML source text."""

    def __init__(self, text: str):
        self.lines: dict[str, int] = {}
        table: list[str] = []
        in_string: str | None = None
        for no, raw in enumerate(text.splitlines(), start=1):
            if in_string is not None:  # inside a multi-line string: no keys here
                if raw.count(in_string) % 2 == 1:
                    in_string = None
                continue
            m = _HEADER_RE.match(raw)
            if m:
                table = _split_dotted(m.group(1))
                self.lines.setdefault(".".join(table), no)
                continue
            m = _KEYLINE_RE.match(raw)
            if not m:
                continue
            path = table + _split_dotted(m.group(1))
            self.lines.setdefault(".".join(path), no)
            rest = m.group(2)
            for quote in ('"""', "'''"):
                if rest.count(quote) % 2 == 1:
                    in_string = quote
            if rest.lstrip().startswith("{"):  # inline table: its keys are on this line
                for sub in _INLINE_KEY_RE.finditer(rest):
                    self.lines.setdefault(".".join(path + _split_dotted(sub.group(1))), no)

    def find(self, key: str) -> int | None:
        """Line of ``key``, else of the nearest enclosing table or key that is in the file.

        Array items (``study.soils[1]``) are found at their array's key.
        """
        parts = re.sub(r"\[\d+\]", "", key).split(".")
        while parts:
            line = self.lines.get(".".join(parts))
            if line is not None:
                return line
            parts.pop()
        return None


# ---- typed conversion of TOML values ------------------------------------------------


def _type_name(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int | float):
        return "a number"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def _unit(cls: type, name: str) -> str:
    u = getattr(cls, "UNITS", {}).get(name)
    return f" in {u}" if u else ""


def _as_float(cls: type, key: str, name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _fail(key, f"must be a number{_unit(cls, name)}, got {_type_name(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise _fail(key, f"must be finite, got {v!r}")
    return x


def _as_int(cls: type, key: str, name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(key, f"must be an integer{_unit(cls, name)}, got {_type_name(v)} ({v!r})")
    return int(v)


def _as_bool(cls: type, key: str, name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise _fail(key, f"must be true or false, got {_type_name(v)}")
    return v


def _as_str(cls: type, key: str, name: str, v: Any) -> str:
    if not isinstance(v, str):
        raise _fail(key, f"must be a string, got {_type_name(v)}")
    return v


def _as_float_list(cls: type, key: str, name: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, list):
        raise _fail(key, f"must be an array of numbers{_unit(cls, name)}, got {_type_name(v)}")
    return tuple(_as_float(cls, f"{key}[{i}]", name, x) for i, x in enumerate(v))


def _as_str_list(cls: type, key: str, name: str, v: Any) -> tuple[str, ...]:
    if not isinstance(v, list):
        raise _fail(key, f"must be an array of strings, got {_type_name(v)}")
    return tuple(_as_str(cls, f"{key}[{i}]", name, x) for i, x in enumerate(v))


def _as_float_table(cls: type, key: str, name: str, v: Any) -> Mapping[str, float]:
    if not isinstance(v, dict):
        raise _fail(key, f"must be a table of numbers, got {_type_name(v)}")
    return {str(k): _as_float(cls, f"{key}.{k}", name, x) for k, x in v.items()}


_CONVERTERS: dict[str, Callable[[type, str, str, Any], Any]] = {
    "float": _as_float,
    "float | None": _as_float,
    "int": _as_int,
    "bool": _as_bool,
    "str": _as_str,
    "str | None": _as_str,
    "tuple[float, ...]": _as_float_list,
    "tuple[str, ...]": _as_str_list,
    "Mapping[str, float]": _as_float_table,
}


def _build(cls: type, table: Any, prefix: str) -> Any:
    """``cls(**table)`` with unknown keys, missing required keys and types refused by name."""
    if not isinstance(table, dict):
        raise _fail(prefix, f"must be a table [{prefix}], got {_type_name(table)}")
    known = {f.name: f for f in fields(cls)}
    for k in table:
        if k not in known:
            raise _fail(f"{prefix}.{k}", f"unknown key; known keys of [{prefix}]: {sorted(known)}")
    kw: dict[str, Any] = {}
    for name, f in known.items():
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise _fail(f"{prefix}.{name}", f"required{_unit(cls, name)}, missing")
            continue
        kw[name] = _CONVERTERS[str(f.type)](cls, f"{prefix}.{name}", name, table[name])
    return cls(**kw)


def _check(ok: bool, key: str, message: str) -> None:
    if not ok:
        raise _fail(key, message)


def _choice(key: str, value: Any, allowed: tuple[Any, ...]) -> None:
    _check(value in allowed, key, f"must be one of {list(allowed)}, got {value!r}")


def _steps(span: float, H: float) -> int | None:
    """Number of macro steps if ``span`` is an integer multiple of ``H``, else None (also
    when the quotient is not finite: ``H`` so small that ``span / H`` overflows)."""
    n = span / H
    if not math.isfinite(n):
        return None
    return round(n) if abs(n - round(n)) <= 1e-9 * max(1.0, n) and round(n) >= 1 else None


#: The most macro steps a run takes unless told otherwise (``[run] max_steps``,
#: ``--max-steps``): ten times the paper's longest run (0.7 s at 1e-4 s is 7,000) a
#: hundred times over. A mistyped H (``-H 1e-12``) would otherwise start a run of 10^12
#: steps without a word.
DEFAULT_MAX_STEPS = 1_000_000


# ---- sections -------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSection:
    """[run]: coupling type, scheme, input order, time grid (required keys have no default)."""

    UNITS: ClassVar[dict[str, str]] = {"macro_step": "s", "t_end": "s", "t0": "s"}

    coupling: str
    scheme: str
    order: int
    macro_step: float
    t_end: float
    t0: float = 0.0
    first: str = "vehicle"
    startup: str = "auto"
    mapping: str = "linear"
    max_steps: int = DEFAULT_MAX_STEPS
    checkpoint_every: int = 0  # macro steps between checkpoints, 0: none (railway.runs)

    def __post_init__(self) -> None:
        _check(self.checkpoint_every >= 0, "run.checkpoint_every",
               f"must be >= 0 macro steps (0: no checkpoints), got {self.checkpoint_every!r}")
        _choice("run.coupling", self.coupling, COUPLINGS)
        _choice("run.mapping", self.mapping, MAPPING_CHOICES)
        _choice("run.scheme", self.scheme, SCHEMES)
        _choice("run.order", self.order, ORDERS)
        for name in ("macro_step", "t_end", "t0"):
            v = getattr(self, name)
            _check(math.isfinite(v), f"run.{name}", f"must be a finite number of s, got {v!r}")
        _check(self.macro_step > 0.0, "run.macro_step", f"must be > 0 s, got {self.macro_step!r}")
        _check(self.t_end > self.t0, "run.t_end",
               f"must be > t0 = {self.t0!r} s, got {self.t_end!r}")
        _check(self.max_steps >= 1, "run.max_steps", f"must be >= 1, got {self.max_steps!r}")
        span = self.t_end - self.t0
        n = span / self.macro_step
        if not n <= self.max_steps * (1 + 1e-9):  # NaN and inf too
            raise _fail(
                "run.macro_step",
                f"t_end - t0 = {span!r} s at macro_step = {self.macro_step!r} s is "
                f"{n:.3g} macro steps, over run.max_steps = {self.max_steps}: check H and "
                "t_end, or raise the limit (--max-steps, [run] max_steps)",
            )
        if _steps(span, self.macro_step) is None:
            raise _fail(
                "run.macro_step",
                f"t_end - t0 = {span!r} s is not an integer multiple of "
                f"macro_step = {self.macro_step!r} s",
            )
        _choice("run.first", self.first, tuple(FIRST))
        _choice("run.startup", self.startup, STARTUP)

    @property
    def n_steps(self) -> int:
        return _steps(self.t_end - self.t0, self.macro_step) or 0


_ADDRESS_RE = re.compile(r"^tcp://(?:[A-Za-z0-9_.-]+|\[[0-9A-Fa-f:.]+\]|\*):(\d{1,5})$")


def _address(key: str, value: str | None) -> None:
    if value is None:
        return
    if value.startswith("ipc://") and len(value) > len("ipc://"):
        return
    m = _ADDRESS_RE.match(value)
    _check(m is not None and 1 <= int(m.group(1)) <= 65535, key,
           f"must be 'tcp://host:port' (port 1-65535) or 'ipc://path', got {value!r}")


@dataclass(frozen=True)
class EndpointsSection:
    """[endpoints]: remote solver servers; an absent address means spawn locally."""

    UNITS: ClassVar[dict[str, str]] = {"connect_timeout": "s", "step_timeout": "s",
                                       "heartbeat_timeout": "s", "spin_wait": "s"}

    vehicle: str | None = None
    soil: str | None = None
    connect_timeout: float = 10.0
    step_timeout: float = 600.0
    heartbeat_timeout: float = 2.0
    spin_wait: float = DEFAULT_SPIN_BUDGET

    def __post_init__(self) -> None:
        _address("endpoints.vehicle", self.vehicle)
        _address("endpoints.soil", self.soil)
        for name in ("connect_timeout", "step_timeout", "heartbeat_timeout"):
            v = getattr(self, name)
            _check(v > 0.0, f"endpoints.{name}", f"must be > 0 s, got {v!r}")
        hb = self.heartbeat_timeout
        _check(MIN_HEARTBEAT_TIMEOUT <= hb <= MAX_HEARTBEAT_TIMEOUT,
               "endpoints.heartbeat_timeout",
               f"must be in {MIN_HEARTBEAT_TIMEOUT}..{MAX_HEARTBEAT_TIMEOUT} s, got {hb!r}")
        sw = self.spin_wait
        _check(0.0 <= sw <= MAX_SPIN_BUDGET, "endpoints.spin_wait",
               f"must be in 0..{MAX_SPIN_BUDGET} s (0 = never busy-wait), got {sw!r}")


def _path_template(key: str, value: str | None) -> None:
    if value is None:
        return
    _check(bool(value.strip()), key, "must not be empty")
    try:
        names = [f for _, f, _, _ in string.Formatter().parse(value) if f is not None]
    except ValueError as exc:
        raise _fail(key, f"bad path template {value!r}: {exc}") from None
    bad = [n for n in names if n not in PATH_FIELDS]
    _check(not bad, key, f"unknown placeholder(s) {bad} in {value!r}; allowed: {list(PATH_FIELDS)}")


@dataclass(frozen=True)
class OutputsSection:
    """[outputs]: the results file, the receiver line, optional derived files.

    Path templates may use {scenario}, {name}, {coupling}, {scheme},
    {macro_step}, {soil}, {order}, {integrator}, {iteration}, {mapping},
    {variant} (:data:`PATH_FIELDS`); relative paths are relative to the working
    directory of the command. Receivers sit on the ground surface at
    (receiver_x, d, 0) for each distance d (m) from the track centre line,
    sampled every ``receiver_sample_every`` soil microsteps.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "receiver_distances": "m",
        "receiver_x": "m",
        "receiver_sample_every": "soil microsteps",
    }

    results: str
    receiver_distances: tuple[float, ...] = tuple(float(d) for d in range(21))
    receiver_x: float = 0.0
    receiver_sample_every: int = 1
    ppv_csv: str | None = None
    bands_csv: str | None = None
    figures: str | None = None

    def __post_init__(self) -> None:
        for name in ("results", "ppv_csv", "bands_csv", "figures"):
            _path_template(f"outputs.{name}", getattr(self, name))
        d = self.receiver_distances
        _check(len(d) >= 1, "outputs.receiver_distances", "needs at least one distance")
        _check(all(x >= 0.0 for x in d), "outputs.receiver_distances",
               f"distances from the track centre line must be >= 0 m, got {list(d)}")
        _check(all(b > a for a, b in itertools.pairwise(d)), "outputs.receiver_distances",
               f"must be strictly increasing, got {list(d)}")
        _check(self.receiver_sample_every >= 1, "outputs.receiver_sample_every",
               f"must be >= 1, got {self.receiver_sample_every!r}")


@dataclass(frozen=True)
class IterationSection:
    """[iteration]: iterative coupling; the fields of
    :class:`railcosim.master.iteration.IterationConfig`."""

    acceleration: str = "iqn-ils"
    max_iterations: int = 20
    tolerance: float = 1e-8
    absolute_tolerance: float = 1e-12
    omega: float = 0.5
    require_convergence: bool = True
    reuse: int = 0

    def __post_init__(self) -> None:
        try:
            self.config()
        except ConfigError as exc:  # "iteration.<key>: ..." from IterationConfig
            key, _, msg = str(exc).partition(": ")
            raise _fail(key, msg) from None

    def config(self) -> Any:
        """The :class:`railcosim.master.iteration.IterationConfig` of this section."""
        from railcosim.master.iteration import IterationConfig

        return IterationConfig(**{f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class AlarmSection:
    """[alarm]: the instability alarm (railcosim.master.stability); keys beyond ``enabled`` and
    ``keep_going`` are :class:`railcosim.master.stability.AlarmCriteria` fields."""

    UNITS: ClassVar[dict[str, str]] = {"window": "s", "min_rate": "1/s"}

    enabled: bool = True
    keep_going: bool = False
    window: float | None = None
    window_steps: int = 200
    blocks: int = 10
    growth_factor: float = 100.0
    min_rate: float = 0.0
    min_r2: float = 0.9
    max_curvature: float = 0.15
    persistence: int = 3
    energy_bound: float = 0.5
    floors: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "floors", MappingProxyType(dict(self.floors)))
        try:
            self.criteria()
        except ScenarioError:
            raise
        except ConfigError as exc:  # "alarm.<key>: ..." from AlarmCriteria
            key, _, msg = str(exc).partition(": ")
            raise _fail(key, msg) from None

    def criteria(self) -> Any:
        """The :class:`railcosim.master.stability.AlarmCriteria` of this section."""
        from railcosim.master.stability import AlarmCriteria

        kw = {f.name: getattr(self, f.name) for f in fields(AlarmCriteria)}
        return AlarmCriteria(**kw)


@dataclass(frozen=True)
class RunCase:
    """One run of a study: the scenario with its coupling, scheme, H and soil set."""

    name: str
    coupling: str
    scheme: str
    macro_step: float
    soil: str
    scenario: Scenario
    is_reference: bool = False


@dataclass(frozen=True)
class StudySpec:
    """[study]: the matrix of ``railcosim study`` and its references.

    Defaults: the paper's matrix (§5-7), X-T/X-X x Jacobi/Gauss-Seidel x
    H = 1e-3/1e-4 s x soft/medium/hard soil, plus per soil the paper's
    reference (Gauss-Seidel, X-T, H = 1e-4 s; already in the default matrix)
    and, when ``monolithic``, the monolithic solution of the same
    discretisation. ``jobs``: runs at once (0 = as many as the cores allow).
    """

    UNITS: ClassVar[dict[str, str]] = {"macro_steps": "s", "reference_macro_step": "s"}

    couplings: tuple[str, ...] = COUPLINGS
    schemes: tuple[str, ...] = SCHEMES
    macro_steps: tuple[float, ...] = (1e-3, 1e-4)
    soils: tuple[str, ...] = SOIL_PRESETS
    reference_coupling: str = "x-t"
    reference_scheme: str = "gauss-seidel"
    reference_macro_step: float = 1e-4
    monolithic: bool = True
    jobs: int = 0

    def __post_init__(self) -> None:
        for name, allowed in (("couplings", COUPLINGS), ("schemes", SCHEMES),
                              ("soils", SOIL_PRESETS)):
            values = getattr(self, name)
            _check(len(values) >= 1, f"study.{name}", "needs at least one entry")
            for i, v in enumerate(values):
                _choice(f"study.{name}[{i}]", v, allowed)
            _check(len(set(values)) == len(values), f"study.{name}",
                   f"has duplicates: {list(values)}")
        _check(len(self.macro_steps) >= 1, "study.macro_steps", "needs at least one entry")
        for i, h in enumerate(self.macro_steps):
            _check(h > 0.0, f"study.macro_steps[{i}]", f"must be > 0 s, got {h!r}")
        _choice("study.reference_coupling", self.reference_coupling, COUPLINGS)
        _choice("study.reference_scheme", self.reference_scheme, SCHEMES)
        _check(self.reference_macro_step > 0.0, "study.reference_macro_step",
               f"must be > 0 s, got {self.reference_macro_step!r}")
        _check(self.jobs >= 0, "study.jobs", f"must be >= 0 (0 = auto), got {self.jobs!r}")

    def expand(self, scenario: Scenario) -> tuple[RunCase, ...]:
        """Every run of the matrix (soil, coupling, scheme, H order), then any reference
        not already in it; each a scenario with those four set and re-validated."""
        span = scenario.run.t_end - scenario.run.t0
        for i, h in enumerate(self.macro_steps):
            if _steps(span, h) is None:
                raise _fail(f"study.macro_steps[{i}]",
                            f"t_end - t0 = {span!r} s is not an integer multiple of {h!r} s")
        if _steps(span, self.reference_macro_step) is None:
            raise _fail("study.reference_macro_step",
                        f"t_end - t0 = {span!r} s is not an integer multiple of "
                        f"{self.reference_macro_step!r} s")
        ref = (self.reference_coupling, self.reference_scheme, self.reference_macro_step)
        cases: list[RunCase] = []
        seen: set[tuple[str, str, str, float]] = set()

        def add(soil: str, coupling: str, scheme: str, h: float) -> None:
            key = (soil, coupling, scheme, h)
            if key in seen:
                return
            seen.add(key)
            sc = scenario.with_overrides(coupling=coupling, scheme=scheme, macro_step=h,
                                         soil=soil)
            cases.append(RunCase(sc.run_name, coupling, scheme, h, soil, sc,
                                 (coupling, scheme, h) == ref))

        for soil in self.soils:
            for coupling, scheme, h in itertools.product(
                self.couplings, self.schemes, self.macro_steps
            ):
                add(soil, coupling, scheme, h)
        for soil in self.soils:
            add(soil, *ref)
        return tuple(cases)


# ---- the scenario -------------------------------------------------------------------------

#: [soil] keys the application fills in itself (module doc), with where they are set.
_SOIL_DERIVED = {
    "receivers": "receivers are set in [outputs] (receiver_distances, receiver_x, "
    "receiver_sample_every)",
}
_SECTIONS = ("run", "endpoints", "vehicle", "soil", "outputs", "iteration", "alarm", "study")
_REQUIRED = ("run", "vehicle", "soil", "outputs")


def _freeze(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return MappingProxyType({str(k): _freeze(v) for k, v in obj.items()})
    if isinstance(obj, list | tuple):
        return tuple(_freeze(v) for v in obj)
    return obj


def _thaw(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {k: _thaw(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return [_thaw(v) for v in obj]
    return obj


def _fmt_h(h: float) -> str:
    return f"{h:g}"


@dataclass(frozen=True)
class Scenario:
    """One parsed scenario. ``vehicle_model`` / ``soil_model``: the configure ``model``
    maps (module doc); ``vehicle`` / ``soil``: the bundled solvers' parsed parameters and
    ``soil_dofs`` the soil mesh's DOF count, when this process checked them (None / 0
    for a remote or third-party solver, which checks its own model at set-up);
    ``soil_solver``: which soil server the run spawns (``runs.SOIL_SOLVERS``)."""

    name: str
    run: RunSection
    endpoints: EndpointsSection
    outputs: OutputsSection
    alarm: AlarmSection
    study: StudySpec
    vehicle_model: Mapping[str, Any]
    soil_section: Mapping[str, Any]
    soil_model: Mapping[str, Any]
    vehicle: Any = field(default=None, repr=False)
    soil: Any = field(default=None, repr=False)
    soil_dofs: int = 0
    source: str | None = None
    text: str | None = field(default=None, repr=False)
    iteration: IterationSection | None = None  # None: explicit coupling (the paper's)
    soil_solver: str = "builtin"

    def error_for(self, exc: CosimError) -> ScenarioError | None:
        """The scenario error behind a solver's set-up refusal (a ``validate`` or
        ``configure`` error naming a field of its model), located at its key and line;
        None when the error is not about this scenario's sections."""
        field_name = exc.details.get("field")
        role = {v: k for k, v in ROLE_SECTIONS.items()}.get(exc.server or "")
        if exc.op not in ("validate", "configure") or role is None or not isinstance(
                field_name, str):
            return None
        key = scenario_key(role, field_name)
        if key is None:
            return None
        found = ScenarioError(f"{exc.message.partition(': ')[2] or exc.message} "
                              f"(refused by the {exc.server} server)", key=key)
        line = LineIndex(self.text).find(key) if self.text is not None else None
        return found.located(self.source, line)

    @property
    def soil_name(self) -> str:
        """The material preset name, or "custom"."""
        m = self.soil_section.get("material", "medium")
        return m if isinstance(m, str) else "custom"

    @property
    def soil_integrator(self) -> str:
        """The soil's integrator kind as the scenario sets it (its default if unset)."""
        integ = self.soil_section.get("integrator")
        kind = integ.get("kind") if isinstance(integ, Mapping) else None
        return str(kind) if kind is not None else DEFAULT_SOIL_INTEGRATOR

    @property
    def variant(self) -> str:
        """The run's options beyond soil, coupling, scheme and H that change its results,
        as name suffixes; "" with the defaults (see :attr:`run_name`)."""
        r = self.run
        parts = []
        if r.order != 0:
            parts.append(f"k{r.order}")
        if r.order >= 2 and r.startup == "reduced":  # "auto" and "iterate" start alike
            parts.append("reduced-start")
        if r.scheme == "gauss-seidel" and r.first != "vehicle":
            parts.append(f"{r.first}-first")
        if r.mapping not in ("linear", NO_MAPPING):  # "none" maps nothing or is refused
            parts.append(f"{r.mapping}-mapping")
        if self.iteration is not None:
            parts.append(self.iteration.acceleration)
        if self.soil_integrator != DEFAULT_SOIL_INTEGRATOR:
            parts.append(self.soil_integrator)
        if self.soil_solver != "builtin":
            parts.append(self.soil_solver)
        return "".join(f"-{p}" for p in parts)

    @property
    def run_name(self) -> str:
        """``<soil>-<coupling>-<scheme>-H<H>`` plus :attr:`variant`: one name per set of
        options that gives other results, so runs of one scenario with other flags never
        share a default results file (``railcosim run ci.toml`` and ``... --order 2``:
        ``soft-x-t-gauss-seidel-H0.001`` and ``...-H0.001-k2``).

        The suffixes come only for values other than the defaults — order 0, the
        "auto" start, the vehicle first, the linear mapping, explicit coupling (no
        iteration), the soil's explicit integrator, the bundled soil — so the names of
        default runs, which the documentation and earlier results use, stay what they
        were. Left out: what does not change the values computed (endpoints, timeouts,
        spin wait; ``keep_going`` only decides how far an unstable run is recorded, and
        the file's status says which), and what is the scenario file's own (mesh,
        t_end, iteration tolerances: another file, another run, whose results are still
        never overwritten unasked, :mod:`railcosim.master.results`).
        """
        r = self.run
        return (f"{self.soil_name}-{r.coupling}-{r.scheme}-H{_fmt_h(r.macro_step)}"
                f"{self.variant}")

    def path(self, template: str | None) -> Path | None:
        """An output path template filled in for this run (:data:`PATH_FIELDS`)."""
        if template is None:
            return None
        r = self.run
        return Path(template.format(
            scenario=self.name, name=self.run_name, coupling=r.coupling, scheme=r.scheme,
            macro_step=_fmt_h(r.macro_step), soil=self.soil_name, order=r.order,
            integrator=self.soil_integrator, mapping=r.mapping, variant=self.variant,
            iteration="none" if self.iteration is None else self.iteration.acceleration,
        ))

    @property
    def results_path(self) -> Path:
        p = self.path(self.outputs.results)
        if p is None:  # outputs.results is required; kept for the type checker
            raise _fail("outputs.results", "missing")
        return p

    def cosim_config(self) -> CosimConfig:
        """The run loop's configuration (railcosim.master.config.CosimConfig)."""
        r = self.run
        return CosimConfig(
            t_end=r.t_end, H=r.macro_step, t0=r.t0, coupling=r.coupling, scheme=r.scheme,
            order=r.order, first=FIRST[r.first], startup=r.startup, mapping=r.mapping,
            iteration=None if self.iteration is None else self.iteration.config(),
            models={"upper": _thaw(self.vehicle_model), "lower": _thaw(self.soil_model)},
        )

    def with_overrides(
        self,
        *,
        coupling: str | None = None,
        scheme: str | None = None,
        macro_step: float | None = None,
        order: int | None = None,
        soil: str | None = None,
        soil_integrator: str | None = None,
        vehicle_endpoint: str | None = None,
        soil_endpoint: str | None = None,
        heartbeat_timeout: float | None = None,
        spin_wait: float | None = None,
        iteration: str | None = None,
        results: str | None = None,
        soil_solver: str | None = None,
        max_steps: int | None = None,
    ) -> Scenario:
        """A copy with command-line overrides applied and re-validated."""
        run_kw: dict[str, Any] = {k: v for k, v in (("coupling", coupling), ("scheme", scheme),
                                    ("macro_step", macro_step), ("order", order),
                                    ("max_steps", max_steps))
                  if v is not None}
        ep_kw: dict[str, Any] = {
            k: v for k, v in (("vehicle", vehicle_endpoint), ("soil", soil_endpoint),
                              ("heartbeat_timeout", heartbeat_timeout),
                              ("spin_wait", spin_wait))
            if v is not None
        }
        try:
            new_run = dataclasses.replace(self.run, **run_kw)
            new_ep = dataclasses.replace(self.endpoints, **ep_kw)
            new_out = (self.outputs if results is None
                       else dataclasses.replace(self.outputs, results=results))
            new_it = self.iteration
            if iteration == "none":
                new_it = None
            elif iteration is not None:  # an acceleration: the section's other keys kept
                base = self.iteration or IterationSection()
                new_it = dataclasses.replace(
                    base, acceleration=iteration,
                    reuse=base.reuse if iteration == "iqn-ils" else 0)
        except ScenarioError as exc:
            raise exc.located(self.source, None) from None
        soil_section = dict(_thaw(self.soil_section))
        if soil is not None:
            if soil not in SOIL_PRESETS:
                raise ScenarioError(f"must be one of {list(SOIL_PRESETS)}, got {soil!r}",
                                    key="soil.material", file=self.source)
            soil_section["material"] = soil
        if soil_integrator is not None:  # checked by the soil itself in _assemble
            soil_section["integrator"] = {**dict(soil_section.get("integrator") or {}),
                                          "kind": soil_integrator}
        try:
            return _assemble(self.name, self.source, self.text, new_run, new_ep, new_out,
                             self.alarm, self.study, _thaw(self.vehicle_model), soil_section,
                             new_it, self.soil_solver if soil_solver is None else soil_solver)
        except ScenarioError as exc:
            raise exc.located(self.source, None) from None

    def to_mapping(self) -> dict[str, Any]:
        """Plain data for the results file's metadata."""
        out: dict[str, Any] = {"name": self.name, "source": self.source}
        for sec in ("run", "endpoints", "outputs", "alarm", "study"):
            out[sec] = {f.name: _thaw(getattr(getattr(self, sec), f.name))
                        for f in fields(getattr(self, sec))}
        out["iteration"] = (None if self.iteration is None else
                            {f.name: getattr(self.iteration, f.name)
                             for f in fields(self.iteration)})
        out["vehicle"] = _thaw(self.vehicle_model)
        out["soil"] = _thaw(self.soil_model)
        out["soil_dofs"] = self.soil_dofs
        return out


# ---- parsing ----------------------------------------------------------------------------------


def load_scenario(path: str | Path, *, soil_solver: str = "builtin",
                  vehicle_endpoint: str | None = None,
                  soil_endpoint: str | None = None) -> Scenario:
    """Read and parse a scenario file. ``soil_solver``: the soil server the run spawns;
    ``vehicle_endpoint`` / ``soil_endpoint``: running servers instead of ``[endpoints]``.
    They decide which sections are checked here: those of the bundled solvers the run
    spawns (module doc); the others' at set-up."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario: {exc.strerror or exc}", file=str(p)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:  # TOML is UTF-8 (TOML 1.0): say where it is not
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ScenarioError(f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                            f"{exc.start}): a scenario is a TOML file, which is UTF-8",
                            file=str(p), line=line) from None
    return parse_scenario(text, source=str(p), name=p.stem, soil_solver=soil_solver,
                          vehicle_endpoint=vehicle_endpoint, soil_endpoint=soil_endpoint)


def parse_scenario(text: str, *, source: str | None = None, name: str | None = None,
                   soil_solver: str = "builtin", vehicle_endpoint: str | None = None,
                   soil_endpoint: str | None = None) -> Scenario:
    """Parse scenario ``text`` (``source``: its file name, for messages; the other
    arguments as in :func:`load_scenario`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ScenarioError(f"not valid TOML: {exc}", file=source,
                            line=int(m.group(1)) if m else None) from None
    index = LineIndex(text)
    try:
        remote = {k: v for k, v in (("vehicle", vehicle_endpoint), ("soil", soil_endpoint))
                  if v is not None}
        return _parse(data, index, source, text, name or "scenario", soil_solver, remote)
    except ScenarioError as exc:
        raise exc.located(source, index.find(exc.key) if exc.key else None) from None


def _parse(data: dict[str, Any], index: LineIndex, source: str | None, text: str,
           name: str, soil_solver: str, remote: Mapping[str, str]) -> Scenario:
    for key in data:
        if key not in _SECTIONS:
            raise _fail(key, f"unknown section; known sections: {list(_SECTIONS)}")
    for key in _REQUIRED:
        if key not in data:
            raise _fail(key, f"missing section [{key}]")
    run = _build(RunSection, data["run"], "run")
    endpoints = _build(EndpointsSection, data.get("endpoints", {}), "endpoints")
    if remote:
        endpoints = dataclasses.replace(endpoints, **remote)
    outputs = _build(OutputsSection, data["outputs"], "outputs")
    alarm = _build(AlarmSection, data.get("alarm", {}), "alarm")
    iteration = (_build(IterationSection, data["iteration"], "iteration")
                 if "iteration" in data else None)
    study = _build(StudySpec, data.get("study", {}), "study")
    vehicle = data["vehicle"]
    if not isinstance(vehicle, dict):
        raise _fail("vehicle", f"must be a table [vehicle], got {_type_name(vehicle)}")
    soil = data["soil"]
    if not isinstance(soil, dict):
        raise _fail("soil", f"must be a table [soil], got {_type_name(soil)}")
    for key in soil:
        if key in _SOIL_DERIVED:
            raise _fail(f"soil.{key}", f"not set here: {_SOIL_DERIVED[key]}")
    sc = _assemble(name, source, text, run, endpoints, outputs, alarm, study, vehicle, soil,
                   iteration, soil_solver)
    if "study" in data:  # refuse a matrix the time grid cannot carry, before anything runs
        study.expand(sc)  # (the default matrix is checked by `railcosim study` itself)
    return sc


#: Scenario keys of the fields a solver names in its errors, by role: the model's keys
#: are the section's, except those the application composes (module doc).
_FIELD_KEYS = {
    "upper": (("model", "vehicle"),),
    "lower": (
        ("model.receivers.distances", "outputs.receiver_distances"),
        ("model.receivers.x", "outputs.receiver_x"),
        ("model.receivers.sample_every", "outputs.receiver_sample_every"),
        ("model.receivers", "outputs.receiver_distances"),
        ("model", "soil"),
        # The soil refusing the vehicle's coupling points: they come from its sleepers.
        ("coupling.interface.element", "vehicle.ballast"),
        ("coupling.interface.coordinates", "vehicle.sleeper.n_coupling"),
        ("coupling.interface", "vehicle.sleeper"),
    ),
}
#: Solver fields whose every part is the one scenario key they map to.
_WHOLE_KEYS = frozenset({"coupling.interface.coordinates"})
#: The server name each role gets when this application runs it (runs.SERVER_MODULES).
ROLE_SECTIONS = {"upper": "vehicle", "lower": "soil"}


def scenario_key(role: str, field_name: str) -> str | None:
    """The scenario key of a field a solver in ``role`` names (``model.rail.E`` ->
    ``vehicle.rail.E``), None for fields that are not the scenario's."""
    for src, dst in _FIELD_KEYS[role]:
        if field_name == src or field_name.startswith(src + ".") or field_name.startswith(
                src + "["):
            if src in _WHOLE_KEYS:  # one point's coordinates come from the sleeper count
                return dst
            return dst + field_name[len(src):]
    return None


def _solver_error(role: str, exc: InvalidArgument) -> ScenarioError:
    key = scenario_key(role, exc.field)
    message = exc.message.partition(": ")[2] or exc.message
    if key is None:  # about the coupling, not about the section: say which solver
        return ScenarioError(f"{ROLE_SECTIONS[role]} solver refused {exc.field}: {message}",
                             key=ROLE_SECTIONS[role])
    return _fail(key, message)


def _validate(role: str, solver: Solver, model: Mapping[str, Any], coupling: str, order: int,
              interface: Interface | None = None) -> ConfigureResult:
    """``solver.validate`` (the same check as its configure), errors as ScenarioErrors."""
    spec = COUPLING_TYPES[coupling]().spec(role, order)
    if interface is not None:
        spec = dataclasses.replace(spec, interface=interface)
    try:
        return solver.validate(model, spec)
    except InvalidArgument as exc:
        raise _solver_error(role, exc) from None


def _soil_model(soil: Mapping[str, Any], outputs: OutputsSection) -> dict[str, Any]:
    """The soil's configure model: its section as written, the receivers from [outputs]."""
    model = {k: _thaw(v) for k, v in soil.items()}
    model["receivers"] = {
        "distances": list(outputs.receiver_distances),
        "x": outputs.receiver_x,
        "sample_every": outputs.receiver_sample_every,
    }
    return model


def _assemble(
    name: str,
    source: str | None,
    text: str | None,
    run: RunSection,
    endpoints: EndpointsSection,
    outputs: OutputsSection,
    alarm: AlarmSection,
    study: StudySpec,
    vehicle: Mapping[str, Any],
    soil: Mapping[str, Any],
    iteration: IterationSection | None = None,
    soil_solver: str = "builtin",
) -> Scenario:
    """Compose the solvers' models, have the bundled ones the run spawns check theirs
    (module doc), and build the Scenario."""
    vehicle_model = _thaw(vehicle)
    soil_model = _soil_model(soil, outputs)
    vp = sp = None
    dofs = 0
    interface = None
    if endpoints.vehicle is None:  # the bundled vehicle, spawned by the run
        from railcosim.vehicle_server.solver import VehicleSolver

        checked = _validate("upper", VehicleSolver(), vehicle_model, run.coupling, run.order)
        interface = checked.interface
        vp = VehicleParams.from_mapping(vehicle_model)
        _check_wheel_stays_on_rail(vp, run)
    if endpoints.soil is None and soil_solver == "builtin" and interface is not None:
        from railcosim.soil_server.solver import SoilSolver

        checked = _validate("lower", SoilSolver(), soil_model, run.coupling, run.order,
                            interface)
        dofs = int(checked.info.get("dofs", 0))
        sp = SoilParameters.from_mapping(soil_model, interface=interface)
    return Scenario(
        name=name,
        run=run,
        endpoints=endpoints,
        outputs=outputs,
        alarm=alarm,
        study=study,
        vehicle_model=_freeze(vehicle_model),
        soil_section=_freeze(dict(soil)),
        soil_model=_freeze(soil_model),
        vehicle=vp,
        soil=sp,
        soil_dofs=dofs,
        source=source,
        text=text,
        iteration=iteration,
        soil_solver=soil_solver,
    )


def _check_wheel_stays_on_rail(vp: Any, run: RunSection) -> None:
    """The wheel must still be on the rail at t_end (else the vehicle fails mid-run)."""
    x_end = vp.start_position + vp.wheelset.speed * (run.t_end - run.t0)
    _, x_hi = vp.rail_extent
    if x_end > x_hi:
        raise _fail(
            "run.t_end",
            f"the wheel (from x = {vp.start_position:g} m at {vp.wheelset.speed:g} m/s) would "
            f"reach x = {x_end:.4g} m, beyond the rail's end at {x_hi:g} m; "
            f"t_end must be <= {run.t0 + (x_hi - vp.start_position) / vp.wheelset.speed:.4g} s",
        )
