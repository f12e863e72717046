"""Model schemas: the JSON Schema a solver publishes for its configure ``model`` map.

A solver declares its schema in ``hello`` (``capabilities.model_schema``, PROTOCOL.md
§5.1) so that a master, a user or a tool can see every parameter, its type, unit,
range and default without reading the solver's source; the conformance kit holds the
schema against what ``validate`` and ``configure`` accept and refuse (§13).

The schemas are plain JSON Schema (draft 2020-12) restricted to the keywords below,
which every JSON Schema library reads; ``unit`` is an annotation of this project (SI).

=====================  =====================================================
keyword                meaning here
=====================  =====================================================
type                   "object", "number", "integer", "boolean", "string",
                       "array", "null" (or a list of them)
properties, required   an object's keys; ``additionalProperties: false``:
                       every other key is refused
minimum, maximum,      bounds of a number or integer
exclusiveMinimum,
exclusiveMaximum
enum                   the allowed values
items, minItems,       an array's items and length
maxItems
oneOf                  exactly one of several schemas (a preset name or a table)
default, description,  annotations
unit
=====================  =====================================================

:func:`violations` checks a value against such a schema (what the kit uses to check
a solver's example model); :func:`counterexamples` yields, for every constrained
value of a valid model, a value the schema refuses, so the kit can check that the
solver refuses it too, naming the same dotted path.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

__all__ = [
    "UNKNOWN_KEY",
    "array",
    "boolean",
    "counterexamples",
    "defaults",
    "integer",
    "number",
    "obj",
    "one_of",
    "refusal_mismatches",
    "string",
    "violations",
]

Schema = dict[str, Any]


def _annotate(s: Schema, description: str, unit: str, default: Any) -> Schema:
    if description:
        s["description"] = description
    if unit:
        s["unit"] = unit
    if default is not _NO_DEFAULT:
        s["default"] = default
    return s


_NO_DEFAULT = object()


def number(description: str = "", *, unit: str = "", default: Any = _NO_DEFAULT,
           minimum: float | None = None, maximum: float | None = None,
           exclusive_minimum: float | None = None, exclusive_maximum: float | None = None,
           nullable: bool = False) -> Schema:
    """A finite number (JSON Schema "number"), optionally bounded."""
    s: Schema = {"type": ["number", "null"] if nullable else "number"}
    for key, v in (("minimum", minimum), ("maximum", maximum),
                   ("exclusiveMinimum", exclusive_minimum),
                   ("exclusiveMaximum", exclusive_maximum)):
        if v is not None:
            s[key] = v
    return _annotate(s, description, unit, default)


def integer(description: str = "", *, unit: str = "", default: Any = _NO_DEFAULT,
            minimum: int | None = None, maximum: int | None = None) -> Schema:
    """An integer, optionally bounded (inclusive)."""
    s: Schema = {"type": "integer"}
    if minimum is not None:
        s["minimum"] = minimum
    if maximum is not None:
        s["maximum"] = maximum
    return _annotate(s, description, unit, default)


def boolean(description: str = "", *, default: Any = _NO_DEFAULT) -> Schema:
    return _annotate({"type": "boolean"}, description, "", default)


def string(description: str = "", *, enum: Sequence[str] | None = None,
           default: Any = _NO_DEFAULT) -> Schema:
    s: Schema = {"type": "string"}
    if enum is not None:
        s["enum"] = list(enum)
    return _annotate(s, description, "", default)


def array(items: Schema, description: str = "", *, unit: str = "", min_items: int | None = None,
          max_items: int | None = None, default: Any = _NO_DEFAULT) -> Schema:
    s: Schema = {"type": "array", "items": items}
    if min_items is not None:
        s["minItems"] = min_items
    if max_items is not None:
        s["maxItems"] = max_items
    return _annotate(s, description, unit, default)


def obj(properties: Mapping[str, Schema], description: str = "", *,
        required: Sequence[str] = (), nullable: bool = False) -> Schema:
    """A map with exactly these keys allowed (``additionalProperties: false``)."""
    s: Schema = {"type": ["object", "null"] if nullable else "object",
                 "properties": dict(properties), "additionalProperties": False}
    if required:
        s["required"] = list(required)
    return _annotate(s, description, "", _NO_DEFAULT)


def one_of(*schemas: Schema, description: str = "", default: Any = _NO_DEFAULT) -> Schema:
    return _annotate({"oneOf": list(schemas)}, description, "", default)


# ---- checking ---------------------------------------------------------------------


def _types(schema: Mapping[str, Any]) -> list[str]:
    t = schema.get("type")
    if t is None:
        return []
    return [t] if isinstance(t, str) else list(t)


def _is(value: Any, kind: str) -> bool:
    if kind == "null":
        return value is None
    if kind == "boolean":
        return isinstance(value, bool)
    if kind == "integer":
        return (not isinstance(value, bool) and isinstance(value, int | float)
                and math.isfinite(value) and float(value).is_integer())
    if kind == "number":
        return (not isinstance(value, bool) and isinstance(value, int | float)
                and math.isfinite(value))
    if kind == "string":
        return isinstance(value, str)
    if kind == "array":
        return isinstance(value, list | tuple)
    if kind == "object":
        return isinstance(value, Mapping)
    return False


def violations(value: Any, schema: Mapping[str, Any], path: str = "model") -> list[tuple[str, str]]:
    """Every (dotted path, problem) of ``value`` against ``schema``; empty when it conforms."""
    if "oneOf" in schema:
        ok = [s for s in schema["oneOf"] if not violations(value, s, path)]
        if len(ok) != 1:
            return [(path, f"must match exactly one of {len(schema['oneOf'])} forms, "
                           f"matches {len(ok)}")]
        return []
    kinds = _types(schema)
    if kinds and not any(_is(value, k) for k in kinds):
        return [(path, f"must be of type {' or '.join(kinds)}, got {value!r}")]
    out: list[tuple[str, str]] = []
    if "enum" in schema and not _in_enum(value, schema["enum"]):
        out.append((path, f"must be one of {schema['enum']}, got {value!r}"))
    if isinstance(value, int | float) and not isinstance(value, bool):
        out += _bounds(value, schema, path)
    if isinstance(value, list | tuple):
        out += _array(value, schema, path)
    if isinstance(value, Mapping):
        out += _object(value, schema, path)
    return out


def _in_enum(value: Any, enum: Sequence[Any]) -> bool:
    # True == 1 in Python; in JSON Schema a boolean never equals a number.
    return any(value == e and isinstance(value, bool) == isinstance(e, bool) for e in enum)


_BOUNDS = (("minimum", lambda v, b: v < b), ("maximum", lambda v, b: v > b),
           ("exclusiveMinimum", lambda v, b: v <= b), ("exclusiveMaximum", lambda v, b: v >= b))


def _bounds(value: float, schema: Mapping[str, Any], path: str) -> list[tuple[str, str]]:
    return [(path, f"violates {key} {schema[key]!r}: {value!r}")
            for key, bad in _BOUNDS if key in schema and bad(value, schema[key])]


def _array(value: Sequence[Any], schema: Mapping[str, Any], path: str) -> list[tuple[str, str]]:
    out = []
    if "minItems" in schema and len(value) < schema["minItems"]:
        out.append((path, f"needs at least {schema['minItems']} items"))
    if "maxItems" in schema and len(value) > schema["maxItems"]:
        out.append((path, f"takes at most {schema['maxItems']} items"))
    if "items" in schema:
        for i, item in enumerate(value):
            out += violations(item, schema["items"], f"{path}[{i}]")
    return out


def _object(value: Mapping[str, Any], schema: Mapping[str, Any],
            path: str) -> list[tuple[str, str]]:
    props = schema.get("properties", {})
    out = [(f"{path}.{key}", "required, missing")
           for key in schema.get("required", ()) if key not in value]
    for key, v in value.items():
        if key in props:
            out += violations(v, props[key], f"{path}.{key}")
        elif schema.get("additionalProperties") is False:
            out.append((f"{path}.{key}", "unknown key"))
    return out


# ---- counterexamples ----------------------------------------------------------------

#: The key a counterexample adds to a map that allows no other keys.
UNKNOWN_KEY = "no_such_key"


def counterexamples(model: Mapping[str, Any], schema: Mapping[str, Any],
                    path: str = "model") -> Iterator[tuple[str, Any, str]]:
    """For a ``model`` that conforms to ``schema``: (dotted path, a model differing from
    ``model`` at that path only, why the schema refuses it), in a fixed order.

    One per constraint on every value present in ``model``: its type (a string, a boolean,
    null where the schema does not allow them), finiteness, each bound (just past it),
    integrality, enum, an array's length (one item short, one too many, repeating a valid
    item), a required key (removed), and one unknown key (:data:`UNKNOWN_KEY`) per map that
    allows no other. Inside ``oneOf`` the value's own form is followed, and only what no
    form accepts is kept. Every yielded model is refused by :func:`violations`. The root
    itself is never replaced (a model that is not a map is the runtime's ``args.model``).
    """
    yield from _counter(model, schema, path, root=True)


def _counter(value: Any, schema: Mapping[str, Any], path: str,
             root: bool = False) -> Iterator[tuple[str, Any, str]]:
    """(path, ``value`` broken at path, why): each refused by ``schema``."""
    if "oneOf" in schema:
        forms = [s for s in schema["oneOf"] if not violations(value, s, path)]
        if len(forms) == 1:
            for where, bad, why in _counter(value, forms[0], path, root):
                if violations(bad, schema, path):  # no other form takes it
                    yield where, bad, why
        return
    if not root:
        seen: list[Any] = []
        for bad, why in _bad_values(schema, value):
            if not any(_same(bad, s) for s in seen) and violations(bad, schema, path):
                seen.append(bad)
                yield path, bad, why
    if isinstance(value, Mapping):
        yield from _counter_object(value, schema, path)
    elif isinstance(value, list | tuple) and "items" in schema:
        for i, item in enumerate(value):
            for where, bad, why in _counter(item, schema["items"], f"{path}[{i}]"):
                yield where, [*value[:i], bad, *value[i + 1:]], why


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and repr(a) == repr(b)


def _counter_object(value: Mapping[str, Any], schema: Mapping[str, Any],
                    path: str) -> Iterator[tuple[str, Any, str]]:
    props = schema.get("properties", {})
    if schema.get("additionalProperties") is False and UNKNOWN_KEY not in props:
        yield f"{path}.{UNKNOWN_KEY}", {**value, UNKNOWN_KEY: 1.0}, "an unknown key"
    for key in schema.get("required", ()):
        if key in value:
            yield f"{path}.{key}", {k: v for k, v in value.items() if k != key}, "required"
    for key, sub in props.items():
        if key in value:
            for where, bad, why in _counter(value[key], sub, f"{path}.{key}"):
                yield where, {**value, key: bad}, why


def _bad_values(schema: Mapping[str, Any], value: Any) -> Iterator[tuple[Any, str]]:
    """Values this schema may refuse in place of ``value``, with why (the caller keeps those
    it does refuse)."""
    kinds = set(_types(schema))
    if kinds:
        yield from _wrong_types(kinds)
    if "number" in kinds:
        yield math.inf, "not finite"
        for key, sign in (("minimum", -1), ("exclusiveMinimum", 0), ("maximum", 1),
                          ("exclusiveMaximum", 0)):
            if key in schema:  # just past the bound
                b = schema[key]
                yield (b + sign * max(1.0, abs(b)) * 1e-3 if sign else b), f"{key} {b!r}"
    if "integer" in kinds:
        yield 1.5, "not an integer"
        for key, step in (("minimum", -1), ("maximum", 1)):
            if key in schema:
                yield schema[key] + step, f"{key} {schema[key]!r}"
    if "enum" in schema:
        yield "no-such-choice", "not in enum"
    if isinstance(value, list | tuple) and value:
        if schema.get("minItems", 0) >= 1:
            yield list(value[:schema["minItems"] - 1]), f"minItems {schema['minItems']}"
        if "maxItems" in schema:
            extra = schema["maxItems"] + 1 - len(value)
            yield [*value, *[value[-1]] * extra], f"maxItems {schema['maxItems']}"


def _wrong_types(kinds: set[str]) -> Iterator[tuple[Any, str]]:
    """One value of a type outside ``kinds`` per type a solver is likely to be sent."""
    if "string" not in kinds:
        yield "not-a-value", "a string"
    elif not kinds & {"number", "integer"}:
        yield 1.0, "a number"
    if "boolean" not in kinds:
        yield True, "a boolean"
    elif not kinds & {"number", "integer"}:
        yield 1, "a number"
    if "null" not in kinds:
        yield None, "null"


def refusal_mismatches(validate: Callable[[Mapping[str, Any]], Any], model: Mapping[str, Any],
                       schema: Mapping[str, Any], path: str = "model") -> tuple[int, list[str]]:
    """Hold an in-process solver's validation against its schema: call ``validate`` (e.g.
    ``lambda m: solver.validate(m, coupling)``) on every counterexample of ``model``;
    each must raise :class:`~railcosim.protocol.errors.InvalidArgument` naming exactly
    its path. Returns (counterexamples tried, one line per mismatch) — what the
    conformance kit's rule M1 checks over the wire, for a solver's own tests."""
    from .errors import InvalidArgument

    cases = list(counterexamples(model, schema, path))
    wrong = []
    for where, bad, why in cases:
        try:
            validate(bad)
        except InvalidArgument as exc:
            if type(exc) is not InvalidArgument or exc.field != where:
                wrong.append(f"{where} ({why}): {type(exc).__name__} at {exc.field}")
        else:
            wrong.append(f"{where} ({why}): accepted")
    return len(cases), wrong


def defaults(schema: Mapping[str, Any]) -> dict[str, Any]:
    """The model a schema's defaults describe: every ``default`` written out, nested
    objects included (a solver's tests check it equals the parser's defaults)."""
    out: dict[str, Any] = {}
    for key, sub in schema.get("properties", {}).items():
        if "default" in sub:
            out[key] = sub["default"]
        elif "properties" in sub:
            out[key] = defaults(sub)
    return out

