"""Scenario files (railway/scenario.py): the shipped ones parse and hold the paper's
values; every kind of bad input is refused with a ScenarioError naming the key
and the line; the study matrix expands to the paper's runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from railcosim.master.config import ConfigError, CosimConfig
from railcosim.protocol.errors import SetupError
from railcosim.railway.scenario import (
    LineIndex,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
)

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
SHIPPED = sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def _toml(name: str) -> dict:
    import tomllib

    return tomllib.loads((SCENARIOS / f"{name}.toml").read_text())


def _plain(obj):
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj


def test_the_three_scenarios_are_shipped():
    assert {"paper", "quick", "ci"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_parses(name):
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    assert isinstance(sc, Scenario)
    cfg = sc.cosim_config()
    assert isinstance(cfg, CosimConfig)
    assert cfg.n_steps == sc.run.n_steps >= 1
    # Each solver's model is its section as written; the soil's gets the receivers of
    # [outputs], and its sleepers from the vehicle's declared interface.
    assert cfg.models["upper"] == _plain(sc.vehicle_model) == _plain(_toml(name)["vehicle"])
    soil = _plain(_toml(name)["soil"])
    assert cfg.models["lower"] == {**soil, "receivers": {
        "distances": list(sc.outputs.receiver_distances), "x": sc.outputs.receiver_x,
        "sample_every": sc.outputs.receiver_sample_every}}
    assert sc.soil.track.n_coupling == sc.vehicle.sleeper.n_coupling
    assert sc.soil.track.spacing == sc.vehicle.sleeper.spacing
    assert (sc.soil.ballast.k, sc.soil.ballast.d) == (sc.vehicle.ballast.k, sc.vehicle.ballast.d)
    # Receivers sit exactly where the file says (on mesh nodes, not snapped elsewhere).
    from railcosim.soil_server.mesh import build_mesh
    from railcosim.soil_server.receivers import build_receivers

    mesh = build_mesh(sc.soil.material, sc.soil.mesh, sc.soil.track)
    rec = build_receivers(mesh, sc.soil.receivers, 0.0)
    np.testing.assert_allclose(rec.positions[:-1, 1], sc.outputs.receiver_distances, atol=1e-9)
    json.dumps(sc.to_mapping())  # plain data for the results file
    for case in sc.study.expand(sc):  # every run of its study is a valid scenario too
        assert case.scenario.run.macro_step == case.macro_step


def test_paper_scenario_holds_tables_1_to_3():
    sc = load_scenario(SCENARIOS / "paper.toml")
    v = sc.vehicle
    # Table 1 (upper subsystem) and Table 2 (ballast), SI.
    assert v.wheelset.mass == 10_000.0
    assert v.wheelset.speed == pytest.approx(300 / 3.6, rel=1e-15)
    assert v.contact.k_hz == 92.86e9
    assert (v.rail.A, v.rail.I, v.rail.E, v.rail.rho) == (63.8e-4, 1987.8e-8, 210e9, 7800.0)
    assert v.rail.elements_per_bay == 2
    assert (v.railpad.k, v.railpad.d) == (180e6, 28e3)
    assert (v.sleeper.n_start, v.sleeper.n_coupling, v.sleeper.n_end) == (10, 81, 10)
    assert (v.sleeper.mass, v.sleeper.spacing) == (90.84, 0.6)
    assert (v.ballast.k, v.ballast.d) == (25.5e6, 40e3)
    # Table 3 soils through the presets (the soil's X-X ballast copy is Table 2's).
    for soil, E in (("soft", 10e6), ("medium", 155e6), ("hard", 750e6)):
        m = sc.with_overrides(soil=soil).soil.material
        assert (m.E, m.nu, m.rho, m.beta) == (E, 0.25, 1540.0, 4e-4)
    assert (sc.soil.ballast.k, sc.soil.ballast.d) == (25.5e6, 40e3)
    # Soil sized like the paper's ~500,000 DOF; the wheel stays on the rail for 0.7 s.
    assert 4.5e5 <= sc.soil_dofs <= 5.5e5
    assert sc.run.t_end == 0.7
    quick = load_scenario(SCENARIOS / "quick.toml")
    ci = load_scenario(SCENARIOS / "ci.toml")
    assert ci.soil_dofs < quick.soil_dofs < sc.soil_dofs
    assert quick.vehicle == sc.vehicle  # the same physics, a smaller soil


def test_default_study_is_the_papers_matrix():
    sc = load_scenario(SCENARIOS / "paper.toml")
    cases = sc.study.expand(sc)
    assert len(cases) == 2 * 2 * 2 * 3  # X-T/X-X x J/GS x 1e-3/1e-4 x soft/medium/hard
    keys = {(c.soil, c.coupling, c.scheme, c.macro_step) for c in cases}
    assert len(keys) == len(cases) and len({c.name for c in cases}) == len(cases)
    refs = [c for c in cases if c.is_reference]
    assert {(c.coupling, c.scheme, c.macro_step) for c in refs} == {("x-t", "gauss-seidel", 1e-4)}
    assert sorted(c.soil for c in refs) == ["hard", "medium", "soft"]
    soft = next(c for c in cases if c.name == "soft-x-t-jacobi-H0.001")
    assert soft.scenario.soil.material.E == 10e6
    assert soft.scenario.cosim_config().scheme == "jacobi"
    assert soft.scenario.results_path == Path("results/paper/soft-x-t-jacobi-H0.001.h5")


def test_study_adds_the_reference_when_not_in_the_matrix():
    text = _base() + '\n[study]\nschemes = ["jacobi"]\nmacro_steps = [1e-3]\nsoils = ["soft"]\n'
    sc = parse_scenario(text, source="s.toml")
    cases = sc.study.expand(sc)
    assert [(c.coupling, c.scheme, c.macro_step, c.is_reference) for c in cases] == [
        ("x-t", "jacobi", 1e-3, False),
        ("x-x", "jacobi", 1e-3, False),
        ("x-t", "gauss-seidel", 1e-4, True),
    ]


def test_scenario_models_are_accepted_by_the_real_servers():
    """The wire form built here configures the bundled servers (X-X: the soil also takes
    its ballast copy from [vehicle.ballast])."""
    import dataclasses

    from railcosim.master.couplings import COUPLING_TYPES
    from railcosim.protocol.local import LocalEndpoint
    from railcosim.protocol.solver import Interface
    from railcosim.soil_server.solver import SoilSolver
    from railcosim.vehicle_server.solver import VehicleSolver

    sc = load_scenario(SCENARIOS / "ci.toml")
    for coupling in ("x-x",):
        cfg = sc.with_overrides(coupling=coupling).cosim_config()
        ct = COUPLING_TYPES[coupling]()
        interface = None
        for role, solver in (("upper", VehicleSolver()), ("lower", SoilSolver())):
            ep = LocalEndpoint(solver, role)
            ep.hello()
            spec = ct.spec(role, 0)
            if interface is not None:  # what the master passes on: the vehicle's points
                spec = dataclasses.replace(spec, interface=interface)
            rep = ep.configure(cfg.models[role], spec)
            assert rep.result["n_points"] == sc.vehicle.sleeper.n_coupling
            if role == "upper":
                interface = Interface.from_wire(rep.result["interface"])


# ---- overrides ------------------------------------------------------------------------------


def test_overrides_apply_and_revalidate():
    sc = load_scenario(SCENARIOS / "ci.toml")
    o = sc.with_overrides(coupling="x-x", scheme="jacobi", macro_step=1e-4, soil="hard",
                          vehicle_endpoint="tcp://10.0.0.2:5601", results="out/{name}.h5")
    assert (o.run.coupling, o.run.scheme, o.run.macro_step) == ("x-x", "jacobi", 1e-4)
    assert o.soil_section["material"] == "hard" and o.soil_name == "hard"
    assert o.endpoints.vehicle == "tcp://10.0.0.2:5601" and o.endpoints.soil is None
    # A remote vehicle checks its own model at set-up, and declares the soil's points
    # there: nothing is parsed here for either.
    assert o.vehicle is None and o.soil is None and o.soil_dofs == 0
    assert sc.with_overrides(soil="hard").soil.material.E == 750e6  # both spawned: checked
    assert o.results_path == Path("out/hard-x-x-jacobi-H0.0001.h5")
    assert sc.run.coupling == "x-t"  # the original is untouched (frozen)
    with pytest.raises(ScenarioError, match=r"ci\.toml: run\.macro_step: must be > 0 s"):
        sc.with_overrides(macro_step=-1e-3)
    with pytest.raises(ScenarioError, match=r"run\.macro_step: t_end - t0 = 0\.24 s is not"):
        sc.with_overrides(macro_step=7e-3)
    with pytest.raises(ScenarioError, match=r"soil\.material: must be one of"):
        sc.with_overrides(soil="squishy")
    with pytest.raises(ScenarioError, match=r"endpoints\.soil: must be 'tcp://host:port'"):
        sc.with_overrides(soil_endpoint="localhost:5602")


@pytest.mark.parametrize("name", SHIPPED)
def test_default_names_differ_for_every_option_that_changes_the_results(name, monkeypatch):
    """``railcosim run ci.toml`` and ``... --order 2`` (or another iteration, soil
    integrator, ...) never share a default results file; the defaults keep their name."""
    # Names, not memory: the paper's mesh with HHT needs about 16.5 GiB, more than 80 %
    # of what a busy machine has free, and the soil's check would refuse it here.
    import railcosim.soil_server.system as soil_system

    monkeypatch.setattr(soil_system, "_available_memory", lambda: 1e12)
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    r = sc.run
    base = f"{sc.soil_name}-{r.coupling}-{r.scheme}-H{r.macro_step:g}"
    assert sc.run_name == base and sc.variant == ""  # the documented names stand
    variants = {
        "order 1": sc.with_overrides(order=1),
        "order 2": sc.with_overrides(order=2),
        "iqn-ils": sc.with_overrides(iteration="iqn-ils"),
        "aitken": sc.with_overrides(iteration="aitken"),
        "hht": sc.with_overrides(soil_integrator="hht"),
        "order 2 + hht": sc.with_overrides(order=2, soil_integrator="hht"),
        "jacobi": sc.with_overrides(scheme="jacobi"),
    }
    paths = {what: v.results_path for what, v in variants.items()}
    paths["default"] = sc.results_path
    assert len(set(paths.values())) == len(paths), paths
    assert variants["order 2"].run_name == f"{base}-k2"
    assert variants["iqn-ils"].run_name == f"{base}-iqn-ils"
    assert variants["order 2 + hht"].run_name == f"{base}-k2-hht"
    # Options a scenario file sets, not a flag, too.
    text = (SCENARIOS / f"{name}.toml").read_text()
    gs_soil_first = parse_scenario(text.replace('scheme = "gauss-seidel"', 'scheme = '
                                                '"gauss-seidel"\nfirst = "soil"', 1),
                                   source=f"{name}.toml", name=name)
    assert gs_soil_first.run_name == f"{base}-soil-first"
    nearest = parse_scenario(text.replace("\n[run]\n", '\n[run]\nmapping = "nearest"\n', 1),
                             source=f"{name}.toml", name=name)
    assert nearest.run_name == f"{base}-nearest-mapping"
    # A variant that changes nothing computed: the same name.
    assert sc.with_overrides(heartbeat_timeout=5.0).results_path == sc.results_path


def test_path_templates_may_name_each_option():
    text = _base(results='results = "r/{soil}-{order}-{integrator}-{iteration}{variant}.h5"')
    sc = parse_scenario(text, source="s.toml")
    assert sc.results_path == Path("r/soft-0-explicit-none.h5")
    o = sc.with_overrides(order=2, iteration="iqn-ils", soil_integrator="hht")
    assert o.results_path == Path("r/soft-2-hht-iqn-ils-k2-iqn-ils-hht.h5")
    with pytest.raises(ScenarioError, match=r"unknown placeholder\(s\) \['seed'\]"):
        parse_scenario(_base(results='results = "r/{seed}.h5"'), source="s.toml")


# ---- bad input: key and line ------------------------------------------------------------------


def _base(**replace: str) -> str:
    """A small valid scenario; ``replace`` swaps whole lines by their first word."""
    lines = [
        "# test scenario",
        "[run]",
        'coupling = "x-t"',
        'scheme = "gauss-seidel"',
        "order = 0",
        "macro_step = 1e-3",
        "t_end = 0.24",
        "",
        "[vehicle.sleeper]",
        "n_start = 8",
        "n_coupling = 21",
        "n_end = 8",
        "",
        "[soil]",
        'material = "soft"',
        "[soil.mesh]",
        "element_size = 0.6",
        "margin_x = 3.0",
        "half_width = 8.0",
        "depth = 5.0",
        "",
        "[outputs]",
        'results = "r/{name}.h5"',
        "receiver_distances = [0.0, 1.2, 2.4]",
    ]
    out = []
    for ln in lines:
        word = ln.split(" ")[0]
        out.append(replace.get(word, ln) if word and not word.startswith(("#", "[")) else ln)
    return "\n".join(out) + "\n"


def _line_of(text: str, needle: str) -> int:
    for no, ln in enumerate(text.splitlines(), start=1):
        if needle in ln:
            return no
    raise AssertionError(needle)


def _refused(text: str, key: str, needle: str | None, match: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="bad.toml")
    err = info.value
    assert err.key == key
    assert err.file == "bad.toml"
    line = None if needle is None else _line_of(text, needle)
    assert err.line == line, (err.line, line, str(err))
    prefix = f"bad.toml:{line}: {key}: " if line is not None else f"bad.toml: {key}: "
    assert str(err).startswith(prefix), str(err)
    assert match in err.reason, err.reason
    return err


def test_base_is_valid():
    assert parse_scenario(_base(), source="ok.toml").soil_dofs > 0


def test_error_family():
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_base(order="order = 5"), source="bad.toml")
    assert isinstance(info.value, ConfigError) and isinstance(info.value, SetupError)


@pytest.mark.parametrize(
    ("text", "key", "needle", "match"),
    [
        # unknown keys and sections, refused by name
        (_base() + "[runn]\nx = 1\n", "runn", "[runn]", "unknown section"),
        (_base(order="order = 0\nmacrostep = 1e-3"), "run.macrostep", "macrostep",
         "unknown key"),
        (_base() + "[vehicle.rail]\nEE = 1.0\n", "vehicle.rail.EE", "EE =", "unknown parameter"),
        (_base() + "[vehicle.rails]\nE = 1.0\n", "vehicle.rails", "[vehicle.rails]",
         "unknown section"),
        (_base(depth="depth = 5.0\ncell = 2"), "soil.mesh.cell", "cell =", "unknown key"),
        (_base() + "[soil.track]\nn_coupling = 3\n", "soil.track.spacing", "[soil.track]",
         "required with model.track.n_coupling"),
        (_base() + "[soil.ballast]\nk = 1e6\n", "soil.ballast", "[soil.ballast]",
         "given by the coupling interface; do not repeat it"),
        (_base() + "[soil.receivers]\nx = 3\n", "soil.receivers", "[soil.receivers]",
         "[outputs]"),
        (_base() + "[alarm]\nwindoww = 1.0\n", "alarm.windoww", "windoww", "unknown key"),
        # wrong types / units
        (_base(macro_step='macro_step = "1 ms"'), "run.macro_step", "macro_step",
         "must be a number in s, got the string '1 ms'"),
        (_base(order="order = 1.5"), "run.order", "order =", "must be an integer"),
        (_base() + "[vehicle.rail]\nE = \"210 GPa\"\n", "vehicle.rail.E", 'E = "210',
         "must be a number"),
        (_base(element_size='element_size = "fine"'), "soil.mesh.element_size",
         "element_size", "must be > 0 m"),
        (_base(receiver_distances='receiver_distances = [0.0, "far"]'),
         "outputs.receiver_distances[1]", "receiver_distances", "must be a number in m"),
        (_base() + "[alarm]\nenabled = 1\n", "alarm.enabled", "enabled =", "true or false"),
        # missing sections and keys
        (_base().replace('[outputs]\nresults = "r/{name}.h5"\nreceiver_distances = '
                         "[0.0, 1.2, 2.4]\n", ""), "outputs", None, "missing section"),
        (_base(t_end=""), "run.t_end", "[run]", "required in s"),
        # impossible values
        (_base(macro_step="macro_step = -1e-3"), "run.macro_step", "macro_step",
         "must be > 0 s"),
        (_base(macro_step="macro_step = 7e-3"), "run.macro_step", "macro_step",
         "not an integer multiple"),
        (_base(order="order = 3"), "run.order", "order =", "must be one of [0, 1, 2]"),
        # a step count no one means: refused before anything is built
        (_base(macro_step="macro_step = 1e-12"), "run.macro_step", "macro_step",
         "2.4e+11 macro steps, over run.max_steps = 1000000"),
        (_base(macro_step="macro_step = 1e-320"), "run.macro_step", "macro_step",
         "inf macro steps, over run.max_steps"),
        (_base(order="order = 0\nmax_steps = 100"), "run.macro_step", "macro_step",
         "240 macro steps, over run.max_steps = 100"),
        (_base(order="order = 0\nmax_steps = 0"), "run.max_steps", "max_steps",
         "must be >= 1"),
        (_base(t_end="t_end = inf"), "run.t_end", "t_end", "must be finite"),
        (_base(macro_step="macro_step = nan"), "run.macro_step", "macro_step",
         "must be finite"),
        (_base(coupling='coupling = "x-y"'), "run.coupling", "coupling", "must be one of"),
        (_base(order='order = 0\nmapping = "cubic"'), "run.mapping", "mapping",
         "must be one of ['nearest', 'linear', 'none']"),
        (_base(t_end="t_end = 0.5"), "run.t_end", "t_end", "beyond the rail's end"),
        (_base(material='material = "squishy"'), "soil.material", "material",
         "unknown preset"),
        (_base(material="material = { E = -1e6, nu = 0.25 }"), "soil.material.E",
         "material", "Young's modulus"),
        (_base(n_coupling="n_coupling = 0"), "vehicle.sleeper.n_coupling", "n_coupling",
         "[1, 100000]"),
        (_base(receiver_distances="receiver_distances = [0.0, 12.0]"),
         "outputs.receiver_distances", "receiver_distances", "beyond the mesh half-width"),
        (_base(receiver_distances="receiver_distances = [2.0, 1.0]"),
         "outputs.receiver_distances", "receiver_distances", "strictly increasing"),
        (_base() + "[soil.footprint]\nwidth_y = 9.0\n", "soil.footprint.width_y", "width_y",
         "beyond the mesh half-width"),
        (_base(results='results = "r/{run}.h5"'), "outputs.results", "results =",
         "unknown placeholder"),
        (_base() + '[endpoints]\nvehicle = "http://x:1"\n', "endpoints.vehicle", "vehicle =",
         "tcp://host:port"),
        (_base() + "[endpoints]\nstep_timeout = 0\n", "endpoints.step_timeout", "step_timeout",
         "must be > 0 s"),
        (_base() + "[alarm]\nblocks = 2\n", "alarm.blocks", "blocks", "integer >= 4"),
        (_base() + "[iteration]\nomega = 3.0\n", "iteration.omega", "omega =",
         "must be in (0, 2]"),
        (_base() + "[iteration]\nacceleration = \"newton\"\n", "iteration.acceleration",
         "acceleration =", "is not one of"),
        (_base() + "[iteration]\nmax_iter = 5\n", "iteration.max_iter", "max_iter =",
         "unknown key"),
        (_base() + "[iteration]\nmax_iterations = 1\n", "iteration.max_iterations",
         "max_iterations =", "2..1000"),
        (_base() + "[endpoints]\nspin_wait = -1e-3\n", "endpoints.spin_wait", "spin_wait",
         "must be in 0..0.1 s"),
        (_base() + "[endpoints]\nspin_wait = 1.0\n", "endpoints.spin_wait", "spin_wait",
         "must be in 0..0.1 s"),
        (_base() + "[study]\nmacro_steps = [1e-3, 7e-3]\n", "study.macro_steps[1]",
         "macro_steps", "not an integer multiple"),
        (_base() + '[study]\nsoils = ["soft", "clay"]\n', "study.soils[1]", "soils",
         "must be one of"),
        (_base() + '[study]\nschemes = ["jacobi", "jacobi"]\n', "study.schemes", "schemes",
         "duplicates"),
    ],
)
def test_bad_input_names_key_and_line(text, key, needle, match):
    _refused(text, key, needle, match)


def test_dotted_keys_inside_a_table_get_their_line():
    text = _base() + "[vehicle]\nrail.E = -1.0\n"
    _refused(text, "vehicle.rail.E", "rail.E", "must be > 0")


def test_not_toml_names_the_line():
    text = _base(order="order = = 0")
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="bad.toml")
    assert info.value.line == _line_of(text, "order = = 0")
    assert "not valid TOML" in str(info.value)


def test_unreadable_file(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load_scenario(tmp_path / "absent.toml")


def test_a_file_that_is_not_utf8_names_the_byte_and_line(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(_base(order='order = 0\n# d\xe9but').encode("utf-8").replace(
        "\xe9".encode(), b"\xe9"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    err = info.value
    assert (err.file, err.line) == (str(bad), 6), str(err)
    assert "not UTF-8 text (byte 0xe9" in str(err)


def test_max_steps_is_a_limit_not_a_change():
    sc = parse_scenario(_base(order="order = 0\nmax_steps = 240"), source="ok.toml")
    assert (sc.run.max_steps, sc.run.n_steps) == (240, 240)  # exactly at the limit: taken
    assert sc.with_overrides(max_steps=10**9).run.n_steps == 240
    with pytest.raises(ScenarioError, match=r"over run\.max_steps = 240"):
        sc.with_overrides(macro_step=5e-4)
    assert sc.with_overrides(macro_step=5e-4, max_steps=480).run.n_steps == 480


def test_line_index():
    text = (
        "a = 1\n"
        "[t]  # comment\n"
        "b = 2\n"
        's = """\n'
        "fake = 3\n"
        '"""\n'
        "c.d = { e = 4, f = 5 }\n"
        '[ "q r" . x ]\n'
        "g = 6\n"
    )
    idx = LineIndex(text)
    assert idx.find("a") == 1 and idx.find("t") == 2 and idx.find("t.b") == 3
    assert idx.find("t.fake") == 2  # inside a multi-line string: not a key; falls back to [t]
    assert idx.find("t.c.d") == 7 and idx.find("t.c.d.f") == 7
    assert idx.find("q r.x.g") == 9
    assert idx.find("t.b.z") == 3  # the nearest enclosing key
    assert idx.find("nothing") is None


def test_alarm_section_builds_criteria():
    sc = parse_scenario(_base() + "[alarm]\nwindow = 0.05\nkeep_going = true\n"
                        "[alarm.floors]\n'lower:ground_motion.dq' = 1e-6\n", source="a.toml")
    crit = sc.alarm.criteria()
    assert crit.window == 0.05 and sc.alarm.keep_going
    assert crit.floors["lower:ground_motion.dq"] == 1e-6
    assert math.isclose(crit.block_steps(1e-3), 5)


def test_iteration_section_reaches_the_run_config():
    from railcosim.master.iteration import IterationConfig

    assert parse_scenario(_base()).cosim_config().iteration is None  # absent: explicit
    sc = parse_scenario(_base() + '[iteration]\nacceleration = "aitken"\ntolerance = 1e-6\n')
    it = sc.cosim_config().iteration
    assert it == IterationConfig(acceleration="aitken", tolerance=1e-6)
    assert sc.to_mapping()["iteration"]["acceleration"] == "aitken"
    # overrides (study, CLI) keep it
    assert sc.with_overrides(macro_step=2e-3).cosim_config().iteration == it
    # --iteration swaps the acceleration and keeps the other keys; reuse is iqn-ils's only
    q = parse_scenario(_base() + "[iteration]\ntolerance = 1e-6\nreuse = 3\n")
    assert q.iteration.reuse == 3 and q.iteration.acceleration == "iqn-ils"
    swapped = q.with_overrides(iteration="constant").cosim_config().iteration
    assert swapped == IterationConfig(acceleration="constant", tolerance=1e-6, reuse=0)
    assert q.with_overrides(iteration="none").cosim_config().iteration is None


def test_a_solver_field_maps_to_the_scenario_key_that_sets_it():
    from railcosim.railway.scenario import scenario_key

    assert scenario_key("upper", "model.rail.E") == "vehicle.rail.E"
    assert scenario_key("lower", "model.mesh.depth") == "soil.mesh.depth"
    assert scenario_key("lower", "model.receivers.distances[2]") == \
        "outputs.receiver_distances[2]"
    # The soil refusing the coupling points the vehicle's sleepers give it.
    assert scenario_key("lower", "coupling.interface.coordinates") == \
        "vehicle.sleeper.n_coupling"
    assert scenario_key("lower", "coupling.interface.coordinates[40]") == \
        "vehicle.sleeper.n_coupling"
    assert scenario_key("lower", "coupling.interface.spacing") == "vehicle.sleeper.spacing"
    assert scenario_key("lower", "coupling.interface.element.k") == "vehicle.ballast.k"
    assert scenario_key("lower", "coupling.order") is None
