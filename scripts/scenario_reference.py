#!/usr/bin/env python3
"""Write docs/scenario-reference.md: every scenario key, its type, unit, default and range.

    python scripts/scenario_reference.py > docs/scenario-reference.md
    python scripts/scenario_reference.py --check     # exit 1 when the file is not current

Generated from the code, so it cannot drift from it:

* the application's sections ([run], [endpoints], [outputs], [iteration], [alarm],
  [study]): keys, types, defaults and units from the section classes of
  :mod:`railcosim.railway.scenario`; the allowed values below (:data:`RULES`) are built
  from the constants the parser checks against, and tests/test_scenario_reference.py
  gives the parser a value outside each stated range and asserts it is refused naming
  that key;
* [vehicle] and [soil]: the JSON Schemas the bundled solvers publish in hello
  (:data:`railcosim.vehicle_server.schema.MODEL_SCHEMA`,
  :data:`railcosim.soil_server.schema.MODEL_SCHEMA`), whose agreement with the solvers'
  own checks the conformance kit tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import inspect
import json
import math
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from railcosim.master.acceleration import ACCELERATIONS
from railcosim.protocol.spin import MAX_SPIN_BUDGET
from railcosim.protocol.transport import MAX_HEARTBEAT_TIMEOUT, MIN_HEARTBEAT_TIMEOUT
from railcosim.railway import scenario as sc
from railcosim.soil_server.schema import MODEL_SCHEMA as SOIL_SCHEMA
from railcosim.vehicle_server.schema import MODEL_SCHEMA as VEHICLE_SCHEMA

ROOT = Path(__file__).resolve().parent.parent
TARGET = ROOT / "docs" / "scenario-reference.md"
COMMAND = "python scripts/scenario_reference.py > docs/scenario-reference.md"


# ---- the application's sections: what the parser allows, in words and as bad values ----


@dataclass(frozen=True)
class Rule:
    """What a key allows (``text``); values the parser must refuse for it (``bad``) and
    accept (``good``), each tried alone in an otherwise valid section."""

    text: str
    bad: tuple[Any, ...] = ()
    good: tuple[Any, ...] = ()


def _num(x: float) -> str:
    return f"{x:g}"


def choice(values: Sequence[Any]) -> Rule:
    shown = ", ".join(json.dumps(v) for v in values)
    bad = (("no-such-value",) if all(isinstance(v, str) for v in values)
           else (max(values) + 1, min(values) - 1))
    return Rule(f"one of {shown}", bad, tuple(values))


def interval(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
             hi_open: bool = False, integer: bool = False, note: str = "",
             bad: tuple[Any, ...] = ()) -> Rule:
    """A number in an interval. Refused: an open bound itself and a value just beyond
    each bound; accepted: a closed bound itself and a value just inside an open one."""
    if lo is not None and hi is not None:
        text = f"{'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    elif lo is not None:
        text = f"{'>' if lo_open else '>='} {_num(lo)}"
    elif hi is not None:
        text = f"{'<' if hi_open else '<='} {_num(hi)}"
    else:
        text = "finite"
    refused, accepted = list(bad), []
    for bound, is_open, sign in ((lo, lo_open, -1), (hi, hi_open, 1)):
        if bound is None:
            continue
        step = 1 if integer else max(abs(bound), 1.0) * 1e-3
        refused.append(bound + sign * step)
        if is_open:
            refused.append(bound)
            accepted.append(bound - sign * step)
        else:
            accepted.append(bound)
    cast = int if integer else float
    return Rule(f"{text}; {note}" if note else text, tuple(cast(b) for b in refused),
                tuple(cast(g) for g in accepted))


def each(rule: Rule, *, extra: str = "", bad: tuple[Any, ...] = ()) -> Rule:
    """An array whose every item obeys ``rule``."""
    text = f"each {rule.text}" + (f"; {extra}" if extra else "")
    return Rule(text, tuple([b] for b in rule.bad) + bad, tuple([g] for g in rule.good))


_TEMPLATE = ("path template; placeholders " + ", ".join("{" + f + "}" for f in sc.PATH_FIELDS)
             + "; relative to the working directory")

#: section.key -> what the parser allows. Keys without an entry take any value of their type.
RULES: dict[str, Rule] = {
    "run.coupling": choice(sc.COUPLINGS),
    "run.scheme": choice(sc.SCHEMES),
    "run.order": choice(sc.ORDERS),
    "run.macro_step": interval(0.0, lo_open=True, note="t_end - t0 an integer multiple of it",
                               bad=(3e-4,)),
    "run.t_end": Rule("> t0; the wheel still on the rail at t_end", (0.0, -1.0)),
    "run.t0": Rule("< t_end"),
    "run.first": choice(tuple(sc.FIRST)),
    "run.startup": choice(sc.STARTUP),
    "run.mapping": choice(sc.MAPPING_CHOICES),
    "run.max_steps": interval(1, integer=True, note="(t_end - t0) / macro_step at most this"),
    "run.checkpoint_every": interval(0, integer=True, note="0: none"),
    "endpoints.vehicle": Rule("'tcp://host:port' (port 1-65535) or 'ipc://path'; absent: "
                              "the run spawns the server locally",
                              ("tcp://host", "tcp://host:0", "udp://host:5601")),
    "endpoints.soil": Rule("as endpoints.vehicle", ("tcp://host:70000", "host:5602")),
    "endpoints.connect_timeout": interval(0.0, lo_open=True),
    "endpoints.step_timeout": interval(0.0, lo_open=True),
    "endpoints.heartbeat_timeout": interval(MIN_HEARTBEAT_TIMEOUT, MAX_HEARTBEAT_TIMEOUT),
    "endpoints.spin_wait": interval(0.0, MAX_SPIN_BUDGET, note="0: never busy-wait"),
    "outputs.results": Rule(_TEMPLATE, ("", "{nope}.h5")),
    "outputs.receiver_distances": each(interval(0.0), extra="strictly increasing, at least "
                                       "one; each a surface node of the soil mesh",
                                       bad=([], [2.0, 1.0], [1.0, 1.0])),
    "outputs.receiver_x": Rule("a surface node of the soil mesh (a multiple of hx)"),
    "outputs.receiver_sample_every": interval(1, integer=True),
    "outputs.ppv_csv": Rule(_TEMPLATE, ("", "{nope}.csv")),
    "outputs.bands_csv": Rule(_TEMPLATE, ("", "{nope}.csv")),
    "outputs.figures": Rule(_TEMPLATE, ("", "{nope}")),
    "iteration.acceleration": choice(tuple(ACCELERATIONS)),
    "iteration.max_iterations": interval(2, 1000, integer=True),
    "iteration.tolerance": interval(0.0, 1.0, lo_open=True, hi_open=True),
    "iteration.absolute_tolerance": interval(0.0, lo_open=True),
    "iteration.omega": interval(0.0, 2.0, lo_open=True),
    "iteration.reuse": interval(0, 100, integer=True, note="iqn-ils only"),
    "alarm.window": interval(0.0, lo_open=True, note="absent: window_steps macro steps"),
    "alarm.window_steps": Rule(">= blocks", (3,)),
    "alarm.blocks": interval(4, integer=True),
    "alarm.growth_factor": interval(1.0, lo_open=True),
    "alarm.min_rate": interval(0.0),
    "alarm.min_r2": interval(0.0, 1.0),
    "alarm.max_curvature": interval(0.0),
    "alarm.persistence": interval(1, integer=True),
    "alarm.energy_bound": interval(0.0, lo_open=True),
    "alarm.floors": Rule("a table variable name -> amplitude >= 0", ({"ground_motion": -1.0},)),
    "study.couplings": Rule(f"each {choice(sc.COUPLINGS).text}; at least one, no duplicates",
                            ([], ["x-y"], ["x-t", "x-t"])),
    "study.schemes": Rule(f"each {choice(sc.SCHEMES).text}; at least one, no duplicates",
                          ([], ["euler"], ["jacobi", "jacobi"])),
    "study.macro_steps": Rule("each > 0, t_end - t0 an integer multiple of each; at least one",
                              ([], [0.0], [-1e-3])),
    "study.soils": Rule(f"each {choice(sc.SOIL_PRESETS).text}; at least one, no duplicates",
                        ([], ["mud"], ["soft", "soft"])),
    "study.reference_coupling": choice(sc.COUPLINGS),
    "study.reference_scheme": choice(sc.SCHEMES),
    "study.reference_macro_step": interval(0.0, lo_open=True),
    "study.jobs": interval(0, integer=True, note="0: as many as the cores allow"),
}

#: section.key -> what it is (the section classes carry units and defaults, not prose).
DESCRIPTIONS: dict[str, str] = {
    "run.coupling": "coupling type: X-T (displacement/force) or X-X (displacement/displacement)",
    "run.scheme": "co-simulation scheme",
    "run.order": "input extrapolation order (0: the paper's zeroth-order hold)",
    "run.macro_step": "macro step H",
    "run.t_end": "end time",
    "run.t0": "start time",
    "run.first": "Gauss-Seidel: which solver steps first",
    "run.startup": "how an order-2 run starts (railcosim.master.cosimulation)",
    "run.mapping": "coupling points of the soil's own mapped onto the vehicle's: linear "
                   "along the track, nearest, or none (refused)",
    "run.max_steps": "most macro steps a run may take (a mistyped H is refused, not run)",
    "endpoints.vehicle": "a running vehicle server",
    "endpoints.soil": "a running soil server",
    "endpoints.connect_timeout": "how long to wait for each server's hello",
    "endpoints.step_timeout": "deadline of one step request",
    "endpoints.heartbeat_timeout": "ZMTP heartbeat timeout: a silent peer is dead after it",
    "endpoints.spin_wait": "how long the master may busy-wait for a reply before blocking "
                           "(railcosim.protocol.spin)",
    "outputs.results": "the HDF5 results file",
    "outputs.receiver_distances": "receivers on the ground surface at (receiver_x, d, 0), "
                                  "d from the track centre line; the soil's receivers",
    "outputs.receiver_x": "x of the receiver line",
    "outputs.receiver_sample_every": "soil microsteps between receiver samples",
    "outputs.ppv_csv": "PPV table written by railcosim study",
    "outputs.bands_csv": "one-third-octave levels written by railcosim study",
    "outputs.figures": "directory of the paper's figures written by railcosim study",
    "iteration.acceleration": "implicit coupling: how each pass's inputs are relaxed",
    "iteration.max_iterations": "passes per macro step at most, the first one included",
    "iteration.tolerance": "relative convergence tolerance, per iterated variable",
    "iteration.absolute_tolerance": "absolute floor of the tolerance, in the variable's unit",
    "iteration.omega": "constant relaxation factor; first factor of aitken and iqn-ils",
    "iteration.require_convergence": "false: a step that does not converge is accepted",
    "iteration.reuse": "iqn-ils: past macro steps whose difference columns are kept",
    "alarm.enabled": "run the instability alarm",
    "alarm.keep_going": "record an unstable run to the end instead of stopping it",
    "alarm.window": "length of the window the growth rate is fitted on",
    "alarm.window_steps": "window length in macro steps (when window is absent)",
    "alarm.blocks": "blocks of the window (one peak each)",
    "alarm.growth_factor": "growth over the window that counts as unstable",
    "alarm.min_rate": "smallest growth rate that counts",
    "alarm.min_r2": "smallest goodness of the exponential fit that counts",
    "alarm.max_curvature": "largest curvature of the log-peak fit that still counts as growth",
    "alarm.persistence": "consecutive windows that must agree",
    "alarm.energy_bound": "interface energy residual, relative, that counts as unstable",
    "alarm.floors": "per variable: amplitudes below it are noise, never growth",
    "study.couplings": "coupling types of the matrix",
    "study.schemes": "schemes of the matrix",
    "study.macro_steps": "macro steps of the matrix",
    "study.soils": "soil presets of the matrix",
    "study.reference_coupling": "coupling type of the reference run",
    "study.reference_scheme": "scheme of the reference run",
    "study.reference_macro_step": "macro step of the reference run",
    "study.monolithic": "also compute each soil's monolithic reference",
    "study.jobs": "runs at once",
}

#: [soil] keys a scenario does not set, and why (besides the application's own, receivers).
SOIL_NOT_IN_SCENARIO = {
    "ballast": "`[soil.ballast]` is not set in a scenario: the soil takes the ballast "
               "element from the coupling interface the vehicle declares (`[vehicle.ballast]`).",
}

#: The application's sections in file order, with their classes; ``required``: the
#: section must be in the file.
SECTIONS: tuple[tuple[str, type, bool, str], ...] = (
    ("run", sc.RunSection, True, "coupling type, scheme, input order, time grid"),
    ("endpoints", sc.EndpointsSection, False,
     "running solver servers instead of spawned ones; timeouts"),
    ("outputs", sc.OutputsSection, True, "the results file, the receivers, derived files"),
    ("iteration", sc.IterationSection, False,
     "implicit coupling: every macro step iterated to convergence; absent: the paper's "
     "explicit coupling"),
    ("alarm", sc.AlarmSection, False, "the instability alarm (railcosim.master.stability)"),
    ("study", sc.StudySpec, False, "the matrix of runs of `railcosim study`"),
)

_TYPES = {
    "float": "float", "float | None": "float or absent", "int": "int", "bool": "bool",
    "str": "string", "str | None": "string or absent", "tuple[float, ...]": "array of float",
    "tuple[str, ...]": "array of string", "Mapping[str, float]": "table of float",
}


# ---- rendering -------------------------------------------------------------------------


def _value(v: Any) -> str:
    """A value as TOML writes it."""
    if v is None:
        return "absent"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v) or v == 0.0 or 1e-4 <= abs(v) < 1e6:
            return f"{v:.12g}"
        mantissa, _, exponent = f"{v:.11e}".partition("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, Sequence):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return str(v)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _row(key: str, kind: str, unit: str, default: str, allowed: str, what: str) -> str:
    return "| " + " | ".join(_cell(c) for c in (f"`{key}`", kind, unit, default, allowed, what)
                             ) + " |"


_HEADER = ("| key | type | unit | default | allowed | description |\n"
           "|---|---|---|---|---|---|")


def _field_comments(cls: type) -> dict[str, str]:
    """Field name -> the comment at the end of its line in the class's source."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    found = re.findall(r"^\s+(\w+):[^#\n]*#\s*(.+?)\s*$", source, re.M)
    return dict(found)


def description(section: str, cls: type, name: str) -> str:
    """What a key is: :data:`DESCRIPTIONS`, else the comment on its field's line."""
    key = f"{section}.{name}"
    return DESCRIPTIONS.get(key) or _field_comments(cls).get(name, "")


def application_rows(section: str, cls: type) -> Iterator[str]:
    units = getattr(cls, "UNITS", {})
    for f in dataclasses.fields(cls):
        key = f"{section}.{f.name}"
        if f.default is not dataclasses.MISSING:
            default = _value(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = _value(f.default_factory())
        else:
            default = "required"
        rule = RULES.get(key)
        yield _row(key, _TYPES[str(f.type)], units.get(f.name, ""), default,
                   rule.text if rule else "", description(section, cls, f.name))


def _schema_type(s: Mapping[str, Any]) -> str:
    names = {"number": "float", "integer": "int", "boolean": "bool", "string": "string",
             "object": "table", "null": "absent", "array": "array"}
    kinds = s.get("type")
    kinds = [kinds] if isinstance(kinds, str) else list(kinds or [])
    out = []
    for k in kinds:
        if k == "array":
            out.append(f"array of {_schema_type(s['items'])}")
        else:
            out.append(names[k])
    return " or ".join(out)


def _schema_allowed(s: Mapping[str, Any]) -> str:
    parts = []
    if "enum" in s:
        parts.append("one of " + ", ".join(json.dumps(v) for v in s["enum"]))
    lo = ("[", s["minimum"]) if "minimum" in s else ("(", s["exclusiveMinimum"]) \
        if "exclusiveMinimum" in s else None
    hi = ("]", s["maximum"]) if "maximum" in s else (")", s["exclusiveMaximum"]) \
        if "exclusiveMaximum" in s else None
    if lo and hi:
        parts.append(f"{lo[0]}{_value(lo[1])}, {_value(hi[1])}{hi[0]}")
    elif lo:
        parts.append(f"{'>=' if lo[0] == '[' else '>'} {_value(lo[1])}")
    elif hi:
        parts.append(f"{'<=' if hi[0] == ']' else '<'} {_value(hi[1])}")
    if s.get("type") == "array" or "items" in s:
        n_lo, n_hi = s.get("minItems"), s.get("maxItems")
        if n_lo is not None and n_lo == n_hi:
            parts.append(f"{n_lo} items")
        elif n_lo is not None and n_hi is not None:
            parts.append(f"{n_lo} to {n_hi} items")
        elif n_lo is not None:
            parts.append(f"at least {n_lo} items")
        elif n_hi is not None:
            parts.append(f"at most {n_hi} items")
        item = _schema_allowed(s.get("items", {}))
        if item:
            parts.append(f"each {item}")
    return "; ".join(parts)


def schema_rows(prefix: str, schema: Mapping[str, Any], skip: Sequence[str] = ()
                ) -> Iterator[str]:
    """One row per leaf of an object schema; a oneOf is one row, plus the rows of any
    table among its alternatives."""
    for name, sub in schema.get("properties", {}).items():
        if name in skip:
            continue
        key = f"{prefix}.{name}"
        default = (_value(sub["default"]) if "default" in sub else
                   "required" if name in schema.get("required", ()) else "")
        if "oneOf" in sub:
            alts = sub["oneOf"]
            kinds = " or ".join(_schema_type(a) for a in alts)
            allowed = "; or ".join(a for a in (_schema_allowed(a) for a in alts) if a)
            units = {a.get("unit", "") for a in alts} - {""}
            yield _row(key, kinds, " / ".join(sorted(units)), default, allowed,
                       sub.get("description", ""))
            for a in alts:
                if "properties" in a:
                    yield from schema_rows(key, a)
        elif "properties" in sub:
            if "null" in (sub.get("type") or []):  # a whole table that may be left out
                req = ", ".join(sub.get("required", []))
                yield _row(key, "table or absent", "", default,
                           f"with {req}" if req else "", sub.get("description", ""))
            yield from schema_rows(key, sub)
        else:
            yield _row(key, _schema_type(sub), sub.get("unit", ""), default,
                       _schema_allowed(sub), sub.get("description", ""))


def _section_titles(schema: Mapping[str, Any], prefix: str, skip: Sequence[str] = ()
                    ) -> str:
    """The sub-tables of a solver section with their descriptions, as a list."""
    lines = []
    for name, sub in schema.get("properties", {}).items():
        if name in skip:
            continue
        what = sub.get("description", "")
        lines.append(f"* `[{prefix}.{name}]`: {what}" if "properties" in sub or any(
            "properties" in a for a in sub.get("oneOf", [])) else f"* `{prefix}.{name}`: {what}")
    return "\n".join(lines)


_SOIL_SKIPPED = (*sc._SOIL_DERIVED, *SOIL_NOT_IN_SCENARIO)


def render() -> str:
    out = [
        "# Scenario reference",
        "",
        "Every key of a scenario file (TOML), with its type, unit (SI), default and the",
        "values allowed. A key that is absent takes its default; a key that is not listed",
        "is refused, naming it and its line. Generated from the code by",
        f"`{COMMAND}`;",
        "tests/test_scenario_reference.py fails when this file is not current.",
        "",
        "Sections: `[run]` and `[outputs]` are required, as are `[vehicle]` and `[soil]`",
        "(which may be empty: every solver key has a default); `[endpoints]`,",
        "`[iteration]`, `[alarm]` and `[study]` are optional. How they reach the",
        "solvers: docs/ARCHITECTURE.md (\"Set-up\"). TOML has no null: where a solver's",
        "description says \"null\", leave the key out.",
        "",
    ]
    for section, cls, required, what in SECTIONS:
        out += [f"## [{section}]", "", f"{what[0].upper()}{what[1:]}"
                f"{' (required)' if required else ''}.", "",
                _HEADER, *application_rows(section, cls), ""]
        if section == "outputs":
            out += [
                "`receiver_distances`, `receiver_x` and `receiver_sample_every` are the",
                "soil's receivers: the application sends them as its `model.receivers`, so",
                "`[soil]` has no `receivers` of its own.",
                "",
            ]
    out += [
        "## [vehicle]",
        "",
        "The vehicle server's configure `model` map, checked by the server itself (the",
        "bundled one: in this process before any server starts). The bundled vehicle's",
        "keys, from the schema it publishes in hello",
        "(`railcosim.vehicle_server.schema.MODEL_SCHEMA`; paper Tables 1-2 defaults):",
        "",
        _section_titles(VEHICLE_SCHEMA, "vehicle"),
        "",
        _HEADER,
        *schema_rows("vehicle", VEHICLE_SCHEMA),
        "",
        "## [soil]",
        "",
        "The soil server's configure `model` map, checked by the server itself. The",
        "bundled soil's keys, from the schema it publishes in hello",
        "(`railcosim.soil_server.schema.MODEL_SCHEMA`). A third-party soil",
        "(`--soil-solver opensees`, a running server given by `--soil`) has its own:",
        "`railcosim check ENDPOINT --schema` prints it.",
        "",
        _section_titles(SOIL_SCHEMA, "soil", skip=_SOIL_SKIPPED),
        "",
        *SOIL_NOT_IN_SCENARIO.values(),
        "",
        _HEADER,
        *schema_rows("soil", SOIL_SCHEMA, skip=_SOIL_SKIPPED),
        "",
    ]
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="exit 1 (with a diff) when the file differs from what the code gives")
    ap.add_argument("--file", type=Path, default=TARGET,
                    help=f"the file --check compares [{TARGET.relative_to(ROOT)}]")
    args = ap.parse_args(argv)
    text = render()
    if not args.check:
        sys.stdout.write(text)
        return 0
    try:
        current = args.file.read_text()
    except OSError as exc:
        print(f"{args.file}: cannot read it ({exc.strerror}); write it with: {COMMAND}",
              file=sys.stderr)
        return 1
    if current == text:
        return 0
    diff = difflib.unified_diff(current.splitlines(), text.splitlines(), str(args.file),
                                "generated", lineterm="", n=1)
    print(f"{args.file} is not current; write it with: {COMMAND}", file=sys.stderr)
    print("\n".join(list(diff)[:60]), file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
