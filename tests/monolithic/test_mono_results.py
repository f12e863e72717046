"""``railcosim monolithic`` end to end on a tiny scenario: the results file and its reader.

The file must be the co-simulation's format (railcosim.master.results: /time, /outputs/<role>/<var>
with units, the scenario and config in the root attributes, status "completed")
holding exactly the in-memory result, plus the documented receiver sample stream;
receiver velocities must be the soil velocities at the receivers' DOFs (checked
against the mid-sleeper receiver, which sits on the mid rigid surface: its vertical
velocity is the ground_motion velocity there). Bad input gets a clear error.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from railcosim.master.cosimulation import Cosimulation
from railcosim.monolithic.compare import discretisation_id, errors, histories, run_histories
from railcosim.monolithic.reference import run
from railcosim.monolithic.results import read_results, write_results
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway.monolithic_command import monolithic_command
from railcosim.railway.scenario import load_scenario
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

TINY = """
[run]
coupling = "x-t"
scheme = "gauss-seidel"
order = 0
macro_step = 1e-3   # s
t_end = 0.02        # s

[vehicle.sleeper]
n_start = 2
n_coupling = 5
n_end = 2

[soil]
material = "soft"

[soil.mesh]
element_size = 0.6  # m
margin_x = 1.2
half_width = 2.4
depth = 2.4

[outputs]
results = "{out}/{{name}}.h5"
receiver_distances = [0.0, 1.2, 2.4]
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("mono")
    path = d / "tiny.toml"
    path.write_text(TINY.format(out=d))
    return path


def test_results_file_round_trip_and_layout(tiny, tmp_path):
    sc = load_scenario(tiny)
    res = run(sc, microstep=1e-4)
    out = write_results(tmp_path / "m.h5", res, sc)
    back = read_results(out)
    np.testing.assert_allclose(back.times, res.times, rtol=0, atol=1e-15)  # t + H as written
    for role in ("upper", "lower"):
        for var, arr in res.outputs[role].items():
            np.testing.assert_array_equal(back.output(role, var), arr)
    np.testing.assert_array_equal(back.receiver_velocity, res.receiver_velocity)
    np.testing.assert_array_equal(back.receiver_times, res.receiver_times)
    assert back.receiver_names == res.receiver_names
    with h5py.File(out) as f:
        assert f.attrs["format"] == "railcosim-results"
        assert f.attrs["status"] == "completed"
        assert f.attrs["kind"] == "monolithic"
        assert json.loads(f.attrs["scenario"])["name"] == "tiny"
        assert f["outputs/upper/contact_force"].attrs["units"] == "N"
        assert list(f["outputs/lower/ground_motion"].attrs["units"]) == ["m", "m/s"]
        assert f["time"].shape == (21,)
        assert f["stats/monolithic/microsteps"][0] == 10
    # receivers: one sample per microstep (0.1 ms), the mid-sleeper one on the rigid surface
    assert res.receiver_times.shape == (200,)
    np.testing.assert_allclose(res.receiver_times[9::10], res.times[1:], rtol=0, atol=1e-12)
    mid = res.receiver_names.index("mid_sleeper")
    gm = res.output("lower", "ground_motion")
    np.testing.assert_array_equal(res.receiver_velocity[9::10, mid, 2], gm[1:, 2, 1])
    # the wheel entered the coupling zone: the soil moved
    assert np.max(np.abs(gm[..., 1])) > 1e-4


def test_cli_writes_the_default_path_and_reports(tiny):
    r = CliRunner().invoke(monolithic_command, [str(tiny), "--microstep", "2e-4"])
    assert r.exit_code == 0, r.output
    path = tiny.parent / "soft-monolithic.h5"
    assert path.exists()
    assert "peak soil velocity under the mid sleeper" in r.output
    assert read_results(path).microstep == pytest.approx(2e-4)


def test_cli_bad_input_names_the_problem(tiny, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(tiny.read_text().replace('material = "soft"', 'material = "mud"'))
    r = CliRunner().invoke(monolithic_command, [str(bad), "--out", str(tmp_path / "x.h5")])
    assert r.exit_code != 0
    assert "soil.material" in r.output and "mud" in r.output
    r = CliRunner().invoke(monolithic_command, [str(tiny), "--microstep", "-1"])
    assert r.exit_code != 0
    assert "microstep" in r.output


def test_cli_soil_preset_replaces_the_scenarios_soil(tiny, tmp_path):
    """``--soil-preset`` (the name ``railcosim run`` and ``study`` give the preset) picks the
    soil: the default path and the file say "hard", and the run is the hard-soil model."""
    r = CliRunner().invoke(monolithic_command, [str(tiny), "--microstep", "2e-4",
                                                "--soil-preset", "hard"])
    assert r.exit_code == 0, r.output
    path = tiny.parent / "hard-monolithic.h5"
    assert path.exists() and "(hard)" in r.output
    with h5py.File(path) as f:
        assert json.loads(f.attrs["scenario"])["soil"]["material"] == "hard"
    r = CliRunner().invoke(monolithic_command, [str(tiny), "-o", str(tmp_path / "o.h5"),
                                                "--microstep", "2e-4"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o.h5").exists()


@pytest.mark.parametrize(("old", "value", "new"), [("--soil", "hard", "--soil-preset"),
                                                   ("--soil-solver", "pcg", "--linear-solver")])
def test_cli_refuses_the_old_option_names_naming_the_new(tiny, tmp_path, old, value, new):
    """``--soil`` is a soil server's endpoint on ``railcosim run``: here it is refused (exit 2,
    nothing computed or written) with the option to use instead; so is ``--soil-solver``,
    which on ``run`` picks the soil server, not a linear solver."""
    out = tmp_path / "never.h5"
    r = CliRunner().invoke(monolithic_command, [str(tiny), old, value, "-o", str(out)])
    assert r.exit_code == 2, r.output
    assert f"{old} is not an option" in r.output and f"{new} {value}" in r.output
    assert not out.exists()
    shown = {o for p in monolithic_command.params if not getattr(p, "hidden", False)
             for o in p.opts}
    assert new in shown and old not in shown


def test_discretisation_id_ignores_time_integration_only(tiny):
    sc = load_scenario(tiny)
    same = sc.with_overrides(macro_step=5e-4, scheme="jacobi")
    assert discretisation_id(same) == discretisation_id(sc)
    text = tiny.read_text()
    hht = load_scenario_text(text + '\n[soil.integrator]\nkind = "hht"\n', tiny)
    assert discretisation_id(hht) == discretisation_id(sc)
    finer = load_scenario_text(text.replace("element_size = 0.6", "element_size = 0.3"), tiny)
    assert discretisation_id(finer) != discretisation_id(sc)
    assert discretisation_id(sc.with_overrides(soil="hard")) != discretisation_id(sc)


def load_scenario_text(text, like):
    p = like.parent / "variant.toml"
    p.write_text(text)
    return load_scenario(p)


def test_errors_of_a_cosimulated_run_against_the_reference(tiny):
    sc = load_scenario(tiny)
    mono = run(sc, microstep=1e-4)
    ref = histories(mono.times, mono.output, mono.receiver_times, mono.receiver_velocity)
    zero = errors(ref, ref)
    assert all(np.all(np.asarray(v) == 0.0) for v in zero.values())
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    rec = Cosimulation(sc.cosim_config(), eps, progress=False).run().record
    got = run_histories(rec)
    assert got["ppv"].shape == ref["ppv"].shape == (4,)
    e = errors(got, ref)
    # the same quantity by hand, on the common 1 ms grid
    gv = rec.output("lower", "ground_motion")[..., 1]
    by_hand = np.max(np.abs(gv - ref["ground velocity"])) / np.max(np.abs(ref["ground velocity"]))
    assert e["ground velocity"] == pytest.approx(by_hand, rel=1e-12)
    assert 0.0 < e["ground velocity"] < 0.5 and 0.0 < e["contact force"] < 0.5
    assert np.all(e["ppv"] < 0.5)
