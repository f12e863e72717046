"""docs/scenario-reference.md is current, complete, and says what the parser does.

* current: the file is what ``scripts/scenario_reference.py`` generates from the code
  today, and its ``--check`` says so (exit 0) — and says otherwise (exit 1, naming the
  file and the command that rewrites it) for a stale or missing copy;
* complete: every key of every application section class, every leaf of the bundled
  vehicle's and soil's JSON Schemas (less what a scenario does not set), and every key
  the shipped scenarios use has its row;
* true: for every range or choice the reference states for an application key, a value
  it calls refused is refused by the parser naming that key, and a value it calls
  allowed (a closed bound, a value just inside an open one, each choice) is accepted.
  The solver sections' ranges are their schemas', which the conformance kit holds
  against the solvers' own checks (tests/vehicle, tests/soil).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest
from railcosim.railway import scenario as sc

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "scenario_reference.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("scenario_reference_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


ref = _load_script()
DOC = ref.TARGET


def _rows(text: str) -> set[str]:
    """The keys of the reference's tables (first column, without the backquotes)."""
    return {line.split("|")[1].strip().strip("`") for line in text.splitlines()
            if line.startswith("| `")}


# ---- current --------------------------------------------------------------------------


def test_the_reference_is_what_the_code_generates():
    assert DOC.read_text() == ref.render(), (
        f"{DOC.relative_to(ROOT)} is not current: run {ref.COMMAND}")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr


def test_check_fails_on_a_stale_or_missing_file(tmp_path, capsys):
    stale = tmp_path / "scenario-reference.md"
    stale.write_text(ref.render().replace("| `run.macro_step` | float | s |",
                                          "| `run.macro_step` | float | ms |"))
    assert ref.main(["--check", "--file", str(stale)]) == 1
    err = capsys.readouterr().err
    assert f"{stale} is not current" in err and ref.COMMAND in err
    assert "-| `run.macro_step` | float | ms |" in err  # the diff shows the stale line
    assert ref.main(["--check", "--file", str(tmp_path / "absent.md")]) == 1
    assert "cannot read it" in capsys.readouterr().err
    stale.write_text(ref.render())
    assert ref.main(["--check", "--file", str(stale)]) == 0


# ---- complete -------------------------------------------------------------------------


def _schema_leaves(prefix: str, schema: Mapping[str, Any], skip=()) -> Iterator[str]:
    for name, sub in schema.get("properties", {}).items():
        if name in skip:
            continue
        key = f"{prefix}.{name}"
        tables = [a for a in sub.get("oneOf", []) if "properties" in a]
        if "properties" in sub:
            yield from _schema_leaves(key, sub)
        else:
            yield key
            for t in tables:
                yield from _schema_leaves(key, t)


def test_every_key_has_its_row():
    rows = _rows(DOC.read_text())
    expected = {f"{sec}.{f.name}" for sec, cls, _, _ in ref.SECTIONS
                for f in dataclasses.fields(cls)}
    assert {sec for sec, *_ in ref.SECTIONS} | {"vehicle", "soil"} == set(sc._SECTIONS)
    from railcosim.soil_server import schema as soil
    from railcosim.vehicle_server import schema as vehicle

    expected |= set(_schema_leaves("vehicle", vehicle.MODEL_SCHEMA))
    expected |= set(_schema_leaves("soil", soil.MODEL_SCHEMA, skip=("receivers", "ballast")))
    assert len(expected) > 100
    assert expected <= rows, sorted(expected - rows)
    assert not {r for r in rows if r.startswith(("soil.receivers", "soil.ballast"))}
    # every key documented is one the code has (nothing stale)
    # a row for the whole table (it may be left out)
    tables = {"vehicle.profile", "vehicle.unevenness"}
    assert rows - expected <= tables, sorted(rows - expected - tables)


def _keys(prefix: str, table: Mapping[str, Any]) -> Iterator[str]:
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _keys(key, v)
        else:
            yield key


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.toml")),
                         ids=lambda p: p.name)
def test_every_key_of_the_shipped_scenarios_is_documented(path):
    used = set(_keys("", tomllib.loads(path.read_text())))
    assert used, path
    missing = used - _rows(DOC.read_text())
    assert not missing, f"{path.name}: {sorted(missing)}"


# ---- true -----------------------------------------------------------------------------

#: A valid section of each class, the smallest there is (one macro step).
BASE: dict[str, dict[str, Any]] = {
    "run": {"coupling": "x-t", "scheme": "jacobi", "order": 0, "macro_step": 1e-3,
            "t_end": 1e-3},
    "endpoints": {},
    "outputs": {"results": "r.h5"},
    "iteration": {},
    "alarm": {},
    "study": {},
}
CLASSES = {sec: cls for sec, cls, _, _ in ref.SECTIONS}
CASES = [(key, rule) for key, rule in ref.RULES.items()]


def _section(key: str, value: Any):
    section, _, name = key.partition(".")
    return CLASSES[section](**{**BASE[section], name: value})


def test_the_base_sections_are_valid_and_every_rule_names_a_field():
    for section, cls in CLASSES.items():
        cls(**BASE[section])
    fields = {f"{sec}.{f.name}" for sec, cls in CLASSES.items() for f in dataclasses.fields(cls)}
    assert set(ref.RULES) <= fields, sorted(set(ref.RULES) - fields)
    assert set(ref.DESCRIPTIONS) <= fields, sorted(set(ref.DESCRIPTIONS) - fields)
    undescribed = [f"{sec}.{f.name}" for sec, cls in CLASSES.items()
                   for f in dataclasses.fields(cls) if not ref.description(sec, cls, f.name)]
    assert not undescribed, ("describe these keys in scripts/scenario_reference.py "
                             f"DESCRIPTIONS or in a comment on the field's line: {undescribed}")
    # a key with a stated range or choice gets at least one refused value to try
    assert sum(bool(rule.bad) for rule in ref.RULES.values()) >= 45


@pytest.mark.parametrize(("key", "rule"), CASES, ids=[k for k, _ in CASES])
def test_a_value_the_reference_refuses_is_refused_naming_the_key(key, rule):
    for bad in rule.bad:
        with pytest.raises(sc.ScenarioError) as info:
            _section(key, bad)
        found = info.value.key or ""
        assert found == key or found.startswith((f"{key}.", f"{key}[")), (bad, str(info.value))


@pytest.mark.parametrize(("key", "rule"), CASES, ids=[k for k, _ in CASES])
def test_a_value_the_reference_allows_is_accepted(key, rule):
    for good in rule.good:
        _section(key, good)


def test_a_planted_wrong_range_is_caught():
    """The check above fails for a reference that states a wider range than the parser's
    (iteration.max_iterations from 1) or a narrower one (alarm.min_r2 up to 0.5)."""
    wider = ref.interval(1, 1000, integer=True)
    assert 1 in wider.good
    with pytest.raises(sc.ScenarioError):
        test_a_value_the_reference_allows_is_accepted("iteration.max_iterations", wider)
    narrower = ref.interval(0.0, 0.5)
    with pytest.raises(pytest.fail.Exception):
        test_a_value_the_reference_refuses_is_refused_naming_the_key("alarm.min_r2", narrower)
