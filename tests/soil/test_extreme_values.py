"""Every numeric leaf of both solvers' model schemas at extreme values, and steps at the
limits of double precision: a typed error or a result, never a traceback, a hang or an
allocation of the size the value asks for.

The soil's and the vehicle's schemas (``MODEL_SCHEMA``) are swept alike, here, because
they share the harness: each leaf (numbers, integers, the items of number arrays, inside
``oneOf`` forms too) set to 1e300, -1e300, 1e-300, 0 and 1e9 in a valid model, each case
in a child process (:mod:`tests.soil.extreme_worker`) that answers or is killed after
:data:`TIMEOUT` seconds (a hang fails that case, and the next ones go on in a new
process). ``validate`` must accept the value or refuse it with ``InvalidArgument``,
having traced at most :data:`PEAK` bytes: a box of 1e300 m or 1e9 sleepers is refused
from its size, not from the memory it would take. Then the values validate accepts are
configured and stepped, for the keys that shape the computation (the soil's mesh,
material and integrator, every vehicle key): every failure must be typed (the values
validate refuses are refused again, first). And steps of H and t at the limits (1e-300,
1e-320, 1e3, 1e300 s; t near 1e308 s) on both solvers and both soil integrators:
refused naming ``H``, or taken.
"""

from __future__ import annotations

import copy
import json
import os
import selectors
import subprocess
import sys
from collections.abc import Iterator, Mapping
from functools import cache
from pathlib import Path
from typing import Any

import pytest
from railcosim.soil_server.schema import MODEL_SCHEMA as SOIL_SCHEMA
from railcosim.soil_server.solver import CONFORMANCE_MODEL
from railcosim.vehicle_server.schema import MODEL_SCHEMA as VEHICLE_SCHEMA
from railcosim.vehicle_server.solver import example_configure

WORKER = Path(__file__).with_name("extreme_worker.py")
#: Seconds a case may take before it counts as a hang (loaded CI machines included: a
#: validate takes milliseconds, a configure of the small models well under a second).
TIMEOUT = 60.0
#: Bytes a validate may trace at most: its models are small, so megabytes mean that
#: something was allocated from an extreme value.
PEAK = 8 * 2**20
VALUES = (1e300, -1e300, 1e-300, 0.0, 1e9)

#: The soil's bases: the conformance model (uniform, explicit) and one with every key
#: that changes the box's shape (a graded box from f_max, HHT).
SOIL_GRADED = copy.deepcopy(CONFORMANCE_MODEL)
SOIL_GRADED["mesh"].update(element_size=None, f_max=25.0, depth=3.6, grade_below=1.2,
                           grade_ratio=1.2, grade_max=1.2, memory_limit=2e9)
SOIL_GRADED["receivers"] = {"distances": [0.0], "x": 0.0, "sample_every": 2}
SOIL_GRADED["integrator"].update(kind="hht", dt=2.5e-4)
BASES: dict[str, tuple[str, dict[str, Any]]] = {
    "soil": ("soil", CONFORMANCE_MODEL),
    "soil-graded": ("soil", SOIL_GRADED),
    "vehicle": ("vehicle", example_configure()["model"]),
}
#: The soil sections configured and stepped with the values validate accepts.
SOIL_RUN_SECTIONS = ("material", "mesh", "integrator")


def numeric_leaves(schema: Mapping[str, Any], path: tuple[str, ...] = ()
                   ) -> Iterator[tuple[tuple[str, ...], bool]]:
    """(path, is an array) of every number, integer and array of numbers in ``schema``."""
    for form in schema.get("oneOf", ()):
        yield from numeric_leaves(form, path)
    kinds = schema.get("type", [])
    kinds = [kinds] if isinstance(kinds, str) else kinds
    if "object" in kinds:
        for key, sub in schema.get("properties", {}).items():
            yield from numeric_leaves(sub, (*path, key))
    elif "array" in kinds and set(_kinds(schema["items"])) & {"number", "integer"}:
        yield path, True
    elif {"number", "integer"} & set(kinds):
        yield path, False


def _kinds(schema: Mapping[str, Any]) -> list[str]:
    kinds = schema.get("type", [])
    return [kinds] if isinstance(kinds, str) else list(kinds)


def with_value(model: Mapping[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    out = copy.deepcopy(dict(model))
    d = out
    for key in path[:-1]:
        if not isinstance(d.get(key), dict):  # a preset name where a table may stand
            d[key] = {}
        d = d[key]
    d[path[-1]] = value
    return out


def _array_value(path: tuple[str, ...], value: float) -> list[float]:
    """An array leaf at ``value``: as many items as the schema needs at least (three
    element sizes, two profile samples), all the value."""
    return [value] * (3 if path[-1] == "element_size" else 2 if path[0] == "profile" else 1)


def _cases() -> list[tuple[str, str, tuple[str, ...], float]]:
    out = []
    for base, (kind, _) in BASES.items():
        schema = SOIL_SCHEMA if kind == "soil" else VEHICLE_SCHEMA
        seen = set()
        for path, _ in numeric_leaves(schema):
            if path not in seen:
                seen.add(path)
                out += [(base, kind, path, v) for v in VALUES]
    return out


CASES = _cases()


def _model(base: str, path: tuple[str, ...], value: float) -> dict[str, Any]:
    kind, model = BASES[base]
    schema = SOIL_SCHEMA if kind == "soil" else VEHICLE_SCHEMA
    is_array = dict(numeric_leaves(schema))[path]
    return with_value(model, path, _array_value(path, value) if is_array else value)


class Worker:
    """The child process, started again after a case it had to be killed for."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[str] | None = None

    def ask(self, case: Mapping[str, Any]) -> dict[str, Any]:
        if self.proc is None:
            self.proc = subprocess.Popen(
                [sys.executable, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        proc = self.proc
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(json.dumps(case) + "\n")
        proc.stdin.flush()
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            ready = sel.select(TIMEOUT)
        line = proc.stdout.readline() if ready else ""
        if not line:
            self.close()
            return {"stage": "hang" if not ready else "crash", "error": None}
        return json.loads(line)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


#: One child process for the module (the cases are many and each is quick).
WORKERS = Worker()


@cache
def _validated(base: str, path: tuple[str, ...], value: float) -> dict[str, Any]:
    return WORKERS.ask({"op": "validate", "solver": BASES[base][0],
                        "model": _model(base, path, value)})


@pytest.fixture(scope="module", autouse=True)
def _close_workers() -> Iterator[None]:
    yield
    WORKERS.close()


def _id(case: tuple[str, str, tuple[str, ...], float]) -> str:
    return f"{case[0]}:{'.'.join(case[2])}={case[3]:g}"


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_validate_accepts_an_extreme_value_or_refuses_it_by_name(case):
    base, _, path, value = case
    got = _validated(base, path, value)
    assert got["stage"] not in ("hang", "crash"), got
    assert got["error"] is None or got["invalid"], got
    assert got["peak"] < PEAK, got


def _run_cases() -> list[tuple[str, str, tuple[str, ...], float]]:
    return [c for c in CASES if c[1] == "vehicle" or (
        c[0] == "soil" and c[2][0] in SOIL_RUN_SECTIONS)]


RUN_CASES = _run_cases()


@pytest.mark.parametrize("case", RUN_CASES, ids=[_id(c) for c in RUN_CASES])
def test_a_model_validate_accepts_runs_or_fails_typed(case):
    base, kind, path, value = case
    got = WORKERS.ask({"op": "run", "solver": kind, "model": _model(base, path, value),
                       "t0": 0.0, "H": 1e-3, "steps": 2})
    assert got["stage"] not in ("hang", "crash"), got
    assert got["error"] is None or got["typed"], got
    assert got["stage"] != "validate" or got["invalid"], got  # refused as in the sweep above


STEPS = [(t0, H) for H in (1e-300, 1e-320, 5e-324, 1e3, 1e300) for t0 in (0.0,)] + [
    (1e300, 1e-3), (1.7e308, 1e308), (-1.7e308, 1e-3), (1e16, 1e-3), (-1e-3, 2e-3)]
STEP_SOLVERS = {
    "soil-explicit": ("soil", CONFORMANCE_MODEL),
    "soil-hht": ("soil", with_value(CONFORMANCE_MODEL, ("integrator", "kind"), "hht")),
    "vehicle": ("vehicle", example_configure()["model"]),
}


@pytest.mark.parametrize("t0_h", STEPS, ids=[f"t0={t:g},H={h:g}" for t, h in STEPS])
@pytest.mark.parametrize("which", sorted(STEP_SOLVERS))
def test_a_step_at_the_float_limits_is_refused_naming_h_or_taken(which, t0_h):
    kind, model = STEP_SOLVERS[which]
    t0, H = t0_h
    got = WORKERS.ask({"op": "run", "solver": kind, "model": model, "t0": t0, "H": H,
                       "steps": 2})
    assert got["stage"] in ("done", "step"), got
    if got["error"] is not None:
        assert got["typed"], got
        if got["invalid"]:
            assert got["field"] == "H", got
    if H in (1e-320, 5e-324) or (t0, H) in ((1e300, 1e-3), (1.7e308, 1e308), (1e16, 1e-3)):
        assert got["field"] == "H", got  # a step that cannot be a step
    if kind == "soil" and H >= 1e3 and t0 == 0.0:  # more than integrator.max_microsteps
        assert got["field"] == "H" and "max_microsteps" in got["message"], got
        assert got["peak"] < PEAK, got  # refused before the receiver buffers exist
