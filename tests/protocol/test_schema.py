"""Model schemas (railcosim.protocol.schema): the builders, violations per keyword, and
counterexamples, which the conformance kit sends to a solver's validate (rule M1).

A counterexample must be refused by the schema at its own path (and only there, but for
the enclosing oneOf, which reports the whole value), and there must be one for every
constraint, else a solver that checks less than its schema says would pass the kit.
"""

from __future__ import annotations

import math

import pytest
from railcosim.protocol import schema as js

RICH = js.obj(
    {
        "m": js.number("a mass", unit="kg", exclusive_minimum=0.0, default=1.0),
        "k": js.number(unit="N/m", minimum=0.0, maximum=1e9),
        "ratio": js.number(exclusive_maximum=1.0, nullable=True),
        "n": js.integer(minimum=1, maximum=5),
        "mode": js.string(enum=["a", "b"]),
        "flag": js.boolean(),
        "x0": js.array(js.number(unit="m"), min_items=2, max_items=2, unit="m"),
        "rail": js.obj({"E": js.number(unit="Pa", exclusive_minimum=0.0)}, required=["E"]),
        "soil": js.one_of(js.string(enum=["soft", "stiff"]),
                         js.obj({"E": js.number(unit="Pa", exclusive_minimum=0.0)})),
        "optional": js.number(minimum=0.0),
    },
    "a model exercising every keyword",
)
MODEL = {"m": 1.0, "k": 2.0e6, "ratio": 0.5, "n": 2, "mode": "a", "flag": True,
         "x0": [0.0, 0.1], "rail": {"E": 2.1e11}, "soil": {"E": 1e8}}


def _paths(value, schema=RICH):
    return [p for p, _ in js.violations(value, schema)]


def _inside(path: str, outer: str) -> bool:
    return path == outer or path.startswith((outer + ".", outer + "["))


# ---- builders -------------------------------------------------------------------------


def test_builders_write_plain_json_schema_with_units_and_defaults():
    assert js.number("d", unit="kg", default=1.0, minimum=0.0, exclusive_maximum=2.0) == {
        "type": "number", "minimum": 0.0, "exclusiveMaximum": 2.0,
        "description": "d", "unit": "kg", "default": 1.0}
    assert js.number(nullable=True) == {"type": ["number", "null"]}
    assert js.integer(minimum=1, maximum=3, default=None) == {
        "type": "integer", "minimum": 1, "maximum": 3, "default": None}  # None is a default
    assert js.boolean(default=False) == {"type": "boolean", "default": False}
    assert js.string(enum=("a", "b")) == {"type": "string", "enum": ["a", "b"]}
    assert js.array(js.number(), min_items=2, max_items=3, unit="m") == {
        "type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 3, "unit": "m"}
    o = js.obj({"a": js.boolean()}, "o", required=["a"], nullable=True)
    assert o == {"type": ["object", "null"], "properties": {"a": {"type": "boolean"}},
                 "additionalProperties": False, "required": ["a"], "description": "o"}
    assert js.one_of(js.boolean(), js.string(), description="either") == {
        "oneOf": [{"type": "boolean"}, {"type": "string"}], "description": "either"}


# ---- violations -------------------------------------------------------------------------


def test_the_example_conforms():
    assert js.violations(MODEL, RICH) == []
    assert js.violations({**MODEL, "ratio": None, "soil": "soft", "optional": 0}, RICH) == []


@pytest.mark.parametrize(
    ("change", "path", "words"),
    [
        ({"m": "1"}, "model.m", "type number"),
        ({"m": True}, "model.m", "type number"),  # a boolean is never a number
        ({"m": math.nan}, "model.m", "type number"),  # numbers are finite
        ({"m": -math.inf}, "model.m", "type number"),
        ({"m": 0.0}, "model.m", "exclusiveMinimum"),
        ({"k": -1e-9}, "model.k", "minimum"),
        ({"k": 1.1e9}, "model.k", "maximum"),
        ({"ratio": 1.0}, "model.ratio", "exclusiveMaximum"),
        ({"n": 1.5}, "model.n", "type integer"),
        ({"n": False}, "model.n", "type integer"),
        ({"n": 0}, "model.n", "minimum"),
        ({"n": 6}, "model.n", "maximum"),
        ({"mode": "c"}, "model.mode", "one of"),
        ({"flag": 1}, "model.flag", "type boolean"),
        ({"flag": None}, "model.flag", "type boolean"),
        ({"x0": (0.0,)}, "model.x0", "at least 2"),
        ({"x0": [0.0, 0.0, 0.0]}, "model.x0", "at most 2"),
        ({"x0": [0.0, "x"]}, "model.x0[1]", "type number"),
        ({"x0": {"0": 1.0}}, "model.x0", "type array"),
        ({"rail": {}}, "model.rail.E", "required"),
        ({"rail": {"E": 1.0, "G": 1.0}}, "model.rail.G", "unknown key"),
        ({"rail": {"E": -1.0}}, "model.rail.E", "exclusiveMinimum"),
        ({"soil": "loam"}, "model.soil", "matches 0"),
        ({"soil": {"E": 0.0}}, "model.soil", "matches 0"),
        ({"extra": 1}, "model.extra", "unknown key"),
    ],
)
def test_violations_name_the_path_and_the_keyword(change, path, words):
    got = js.violations({**MODEL, **change}, RICH)
    assert [p for p, _ in got] == [path], got
    assert words in got[0][1]


def test_violations_keywords_stand_alone_and_enum_tells_booleans_from_numbers():
    assert js.violations([1], {"minItems": 2}) == [("model", "needs at least 2 items")]
    assert _paths({}, {"required": ["a"]}) == ["model.a"]
    assert _paths({"b": 1}, {"additionalProperties": False}) == ["model.b"]
    assert _paths(True, {"enum": [1]}) == ["model"] and _paths(1.0, {"enum": [1]}) == []
    assert _paths(2.0, {"type": "integer"}) == []  # JSON Schema: 2.0 is an integer
    assert _paths(None, {"type": "null"}) == []
    assert _paths("x", {}) == []  # no keyword, no constraint
    both = js.one_of(js.number(), js.number(minimum=0.0))
    assert "matches 2" in js.violations(1.0, both)[0][1]  # exactly one, not at least one


# ---- counterexamples ------------------------------------------------------------------


def test_every_counterexample_is_refused_at_its_own_path_only():
    cases = list(js.counterexamples(MODEL, RICH))
    assert len(cases) > 40
    for path, bad, why in cases:
        got = js.violations(bad, RICH)
        assert got, (path, why)
        assert all(_inside(path, p) for p, _ in got), (path, why, got)
        assert path != "model"  # the root is never replaced
        top = path.split(".")[1].split("[")[0]
        assert {k: v for k, v in bad.items() if k != top} == {
            k: v for k, v in MODEL.items() if k != top}, (path, why)
    assert cases == list(js.counterexamples(MODEL, RICH))  # a fixed order


def test_counterexamples_cover_every_constraint():
    got = {(p, why) for p, _, why in js.counterexamples(MODEL, RICH)}
    expected = {
        ("model.no_such_key", "an unknown key"),
        ("model.m", "a string"), ("model.m", "a boolean"), ("model.m", "null"),
        ("model.m", "not finite"), ("model.m", "exclusiveMinimum 0.0"),
        ("model.k", "minimum 0.0"), ("model.k", "maximum 1000000000.0"),
        ("model.ratio", "exclusiveMaximum 1.0"),
        ("model.n", "not an integer"), ("model.n", "minimum 1"), ("model.n", "maximum 5"),
        ("model.mode", "a number"), ("model.mode", "not in enum"),
        ("model.flag", "a string"), ("model.flag", "a number"), ("model.flag", "null"),
        ("model.x0", "a string"), ("model.x0", "minItems 2"), ("model.x0", "maxItems 2"),
        ("model.x0[0]", "not finite"), ("model.x0[1]", "a boolean"),
        ("model.rail", "a string"), ("model.rail.no_such_key", "an unknown key"),
        ("model.rail.E", "required"), ("model.rail.E", "exclusiveMinimum 0.0"),
        ("model.soil", "a boolean"), ("model.soil.no_such_key", "an unknown key"),
        ("model.soil.E", "exclusiveMinimum 0.0"),
    }
    assert expected <= got, sorted(expected - got)
    assert ("model.ratio", "null") not in got  # nullable: None is allowed
    assert not any(p.startswith("model.optional") for p, _ in got)  # absent: nothing to break


def test_counterexamples_inside_one_of_follow_the_value_s_form():
    either = js.obj({"v": js.one_of(js.number(minimum=0.0), js.string())})
    got = {(p, why): bad for p, bad, why in js.counterexamples({"v": 1.0}, either)}
    assert ("model.v", "minimum 0.0") in got
    assert ("model.v", "a string") not in got  # the other form takes a string
    assert all(js.violations(bad, either) for bad in got.values())
    preset = {(p, why) for p, _, why in js.counterexamples({**MODEL, "soil": "soft"}, RICH)}
    assert ("model.soil", "not in enum") in preset
    assert not any(p.startswith("model.soil.") for p, _ in preset)


def test_array_length_counterexamples_keep_valid_items():
    pair = js.obj({"x": js.array(js.number(minimum=0.0), min_items=2, max_items=2)})
    bad = {why: b["x"] for p, b, why in js.counterexamples({"x": [1.0, 2.0]}, pair)
           if p == "model.x"}
    assert bad["minItems 2"] == [1.0] and bad["maxItems 2"] == [1.0, 2.0, 2.0]


def test_refusal_mismatches_holds_a_validator_against_the_schema():
    from railcosim.protocol.errors import InvalidArgument
    from railcosim.protocol.schema import number, obj, refusal_mismatches, violations

    schema = obj({"rate": number(exclusive_minimum=0.0), "gain": number(minimum=0.0)})
    model = {"rate": 1.0, "gain": 2.0}

    def strict(m):
        problems = violations(m, schema)
        if problems:
            raise InvalidArgument(*problems[0])

    def lax(m):  # accepts a rate of 0 and names the parent for the rest
        problems = [p for p in violations(m, schema) if p[0] != "model.rate" or m["rate"] != 0]
        if problems:
            raise InvalidArgument("model", problems[0][1])

    tried, wrong = refusal_mismatches(strict, model, schema)
    assert tried >= 6 and wrong == []
    tried_lax, wrong_lax = refusal_mismatches(lax, model, schema)
    assert tried_lax == tried
    assert any(w.startswith("model.rate (exclusiveMinimum 0.0): accepted") for w in wrong_lax)
    assert any("InvalidArgument at model" in w for w in wrong_lax)
