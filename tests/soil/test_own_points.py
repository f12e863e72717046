"""The soil with coupling points of its own beside the sleepers' interface, end to end.

In X-T a soil model that sets ``track`` (``n_coupling`` and ``spacing``) while the
vehicle declares its sleepers keeps its own points: one rigid surface at each of them,
declared as the configure (and validate) reply's ``interface``, and the master maps
between them and the sleepers (railcosim.master.mappings). In X-X it is refused: the
soil's copy of the ballast element belongs to the sleepers.

End to end, on the CI scenario (paper parameters, 21 coupling sleepers 0.6 m apart, soft
soil) with 0.3 m elements along x so that every 0.3 m is a node:

* soil points twice as dense, every other one under a sleeper (41 at 0.3 m): both
  mappings route each sleeper's force whole onto the soil point under it and nothing onto
  the points between (checked exactly, every step), and read the ground motion back
  from there; the run then differs from the matching one (21 soil points, the same mesh)
  only by the 20 unloaded rigid surfaces between the sleepers, which tie their node
  lines: measured, PPV at 0-6 m within 5.5 % (at 2.4 m; 0.7 % under the track) and the
  vehicle's mid-sleeper ground velocity within 1.5 %. Asserted: 8 % and 3 %, margins
  over a difference that is the soil model's, not the mapping's (the mapping's own
  convergence is measured on a string in tests/master/test_master_mapping.py);
* soil points between the sleepers (42 at 0.3 m, 0.15 m either side of each, 0.15 m
  elements and footprints): total force (every mapping) and its moment (linear) on the
  soil equal the sleepers', step by step, to round-off; the run stays stable.

And ``railcosim run`` on a scenario whose ``[soil.track]`` gives the denser points.
"""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.mappings import MAPPINGS
from railcosim.master.results import ResultsWriter
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.solver import CouplingSpec, Interface
from railcosim.railway.indicators import ppv_of
from railcosim.railway.results_reader import read_results
from railcosim.railway.scenario import ScenarioError, parse_scenario
from railcosim.soil_server.parameters import SoilParameters, own_points
from railcosim.soil_server.solver import CONFORMANCE_MODEL, SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
XX = CouplingSpec("x-x", "lower", ("sleeper_motion",), ("ground_motion", "soil_ballast_force"))
ROOT = Path(__file__).resolve().parents[2]
CI = (ROOT / "scenarios" / "ci.toml").read_text()


def grid(n, spacing):
    return (np.arange(n) - (n - 1) / 2.0) * spacing


def sleepers(n=5, spacing=0.6):
    x = grid(n, spacing)
    return Interface(np.column_stack([x, np.zeros(n), np.zeros(n)]), "sleeper", spacing,
                     {"stiffness": 25.5e6, "damping": 40e3})


def model(track=None):
    """The conformance model, 0.3 m elements along x, without the keys the interface says;
    ``track``: the soil's own points."""
    m = copy.deepcopy(CONFORMANCE_MODEL)
    m.pop("ballast")
    m["mesh"]["element_size"] = [0.3, 0.6, 0.6]
    m["track"] = dict(track or {})
    if not track:
        del m["track"]
    return m


# ---- the soil's own points ------------------------------------------------------------------


def test_in_x_t_the_soil_keeps_its_own_points_and_declares_them():
    own = {"n_coupling": 9, "spacing": 0.3}
    coupling = dataclasses.replace(XT, interface=sleepers())
    checked = SoilSolver().validate(model(own), coupling)
    soil = SoilSolver()
    res = soil.configure(model(own), coupling)
    assert res.n_points == checked.n_points == 9
    assert res.point_positions.tobytes() == checked.point_positions.tobytes()
    np.testing.assert_array_equal(res.point_positions, grid(9, 0.3))
    iface = res.interface
    assert iface == checked.interface
    assert iface.kind == "rigid_surface" and iface.spacing == 0.3 and dict(iface.element) == {}
    np.testing.assert_array_equal(iface.coordinates[:, 0], res.point_positions)
    assert not iface.coordinates[:, 1:].any()
    assert soil.params.track.n_coupling == 9 and soil.params.track.spacing == 0.3
    assert res.info["ballast"]["owned"] is False
    assert own_points(model(own), sleepers()) and not own_points(model(own), None)
    assert not own_points(model(), sleepers())


def test_own_points_at_the_sleepers_are_the_soil_built_on_the_interface():
    """The same points given twice: the same soil, and a declared interface the master
    finds equal to the sleepers' (no mapping)."""
    coupling = dataclasses.replace(XT, interface=sleepers())
    a = SoilSolver().configure(model({"n_coupling": 5, "spacing": 0.6}), coupling)
    b = SoilSolver().configure(model(), coupling)
    assert a.point_positions.tobytes() == b.point_positions.tobytes()
    assert a.interface == b.interface
    assert a.info["dofs"] == b.info["dofs"]
    np.testing.assert_array_equal(b.interface.positions, sleepers().positions)


@pytest.mark.parametrize(
    ("track", "coupling", "field", "text"),
    [
        ({"n_coupling": 9, "spacing": 0.3}, XX, "model.track",
         "the soil's own points are for x-t only"),
        ({"n_coupling": 9}, XT, "model.track.spacing", "required with model.track.n_coupling"),
        ({"spacing": 0.3}, XT, "model.track.n_coupling", "required with model.track.spacing"),
    ],
)
def test_own_points_the_soil_cannot_take_are_refused_by_name(track, coupling, field, text):
    for op in ("validate", "configure"):
        with pytest.raises(InvalidArgument) as info:
            getattr(SoilSolver(), op)(model(track), dataclasses.replace(
                coupling, interface=sleepers()))
        assert info.value.field == field and text in info.value.message, str(info.value)


def test_x_x_is_refused_because_the_ballast_copy_belongs_to_the_sleepers():
    with pytest.raises(InvalidArgument, match=r"copy of the ballast element per coupling "
                                              r"point.*belongs to the sleepers"):
        SoilSolver().validate(model({"n_coupling": 9, "spacing": 0.3}),
                              dataclasses.replace(XX, interface=sleepers()))
    # Outside a coupling (no role): the parameters take the points and the element.
    p = SoilParameters.from_mapping(model({"n_coupling": 9, "spacing": 0.3}), sleepers())
    assert p.track.n_coupling == 9 and p.ballast.k == 25.5e6


# ---- end to end ---------------------------------------------------------------------------


def scenario_text(hx, track=None, footprint=None):
    """The CI scenario with ``hx`` elements along x, the soil's own ``track`` (n, spacing)
    and ``footprint`` length; X-T only, no monolithic reference (the soil's own points
    are neither X-X's nor the monolith's: it couples the sleepers to rigid surfaces one
    to one)."""
    edits = [("element_size = 0.6        # m", f"element_size = [{hx}, 0.6, 0.6]"),
             ("monolithic = true", 'monolithic = false\ncouplings = ["x-t"]')]
    extra = ""
    if track is not None:
        extra += f"[soil.track]\nn_coupling = {track[0]}\nspacing = {track[1]}\n\n"
    if footprint is not None:
        extra += f"[soil.footprint]\nlength_x = {footprint}\n\n"
    edits.append(("[soil.integrator]", extra + "[soil.integrator]"))
    text = CI
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


def run(tmp_path, name, text, mapping="linear"):
    sc = parse_scenario(text, source="ci-own-points.toml", name="ci")
    path = tmp_path / f"{name}.h5"
    eps = {"upper": LocalEndpoint(VehicleSolver(), "vehicle"),
           "lower": LocalEndpoint(SoilSolver(), "soil")}
    config = dataclasses.replace(sc.cosim_config(), mapping=mapping)
    sim = Cosimulation(config, eps, results=ResultsWriter(path), progress=False)
    result = sim.run()
    assert result.status == "completed" and result.record.n_done == sc.run.n_steps
    assert (sim.mapping is None) == ("[soil.track]" not in text)
    return path


def ground_velocity(path):
    """The ground velocity under the mid-track sleeper as the vehicle received it."""
    with h5py.File(path, "r") as f:
        gm = f["inputs/upper/ground_motion"][:, -1]  # (N, 21, 2): the step's last sample
    return gm[:, gm.shape[1] // 2, 1]


@pytest.fixture(scope="module")
def matching(tmp_path_factory):
    return run(tmp_path_factory.mktemp("own"), "matching", scenario_text(0.3))


@pytest.mark.parametrize("name", sorted(MAPPINGS))
def test_twice_as_dense_soil_points_give_the_matching_run(tmp_path, matching, name):
    path = run(tmp_path, name, scenario_text(0.3, (41, 0.3)), name)
    with h5py.File(path, "r") as f:
        assert f["outputs/lower/ground_motion"].shape[1:] == (41, 2)
        f_soil = f["inputs/lower/ballast_force"][:, 0]  # ZOH: one sample per step
        f_sleepers = f["outputs/upper/ballast_force"][1:]  # Gauss-Seidel: at t_{n+1}
    # Every sleeper's force whole on the soil point under it, none between (exactly).
    assert f_soil[:, ::2].tobytes() == f_sleepers.tobytes()
    assert not f_soil[:, 1::2].any()
    a, b = ppv_of(read_results(path)), ppv_of(read_results(matching))
    ppv = np.abs(a.ppv_z - b.ppv_z) / b.ppv_z
    assert np.all(ppv < 0.08), ppv  # measured 0.7-5.5 %
    v, v_ref = ground_velocity(path), ground_velocity(matching)
    mid = np.max(np.abs(v - v_ref)) / np.max(np.abs(v_ref))
    assert mid < 0.03, mid  # measured 1.46 %


@pytest.mark.parametrize("name", sorted(MAPPINGS))
def test_soil_points_between_the_sleepers_get_their_total_force_and_moment(tmp_path, name):
    path = run(tmp_path, name, scenario_text(0.15, (42, 0.3), 0.15), name)
    x_soil, x_sleepers = grid(42, 0.3), grid(21, 0.6)
    with h5py.File(path, "r") as f:
        f_soil = f["inputs/lower/ballast_force"][:, 0]
        f_sleepers = f["outputs/upper/ballast_force"][1:]
    scale = np.abs(f_sleepers).sum(axis=1)
    np.testing.assert_allclose(f_soil.sum(axis=1), f_sleepers.sum(axis=1), rtol=0.0,
                               atol=1e-13 * scale.max())
    moment = np.abs(f_soil @ x_soil - f_sleepers @ x_sleepers)
    if name == "linear":
        assert np.all(moment <= 1e-13 * 6.0 * scale.max())
    else:  # every force moved 0.15 m (the lower of two equidistant points)
        assert np.all(moment <= 0.15 * scale * (1 + 1e-12))


def test_railcosim_run_on_a_scenario_with_its_own_soil_points(tmp_path):
    scenario = tmp_path / "ci-own-points.toml"
    scenario.write_text(scenario_text(0.3, (41, 0.3)))
    out = tmp_path / "run.h5"
    cli = [sys.executable, "-c", "from railcosim.railway.cli import main; main()",
           "--log-level", "WARNING", "run", str(scenario), "-o", str(out), "--no-progress"]
    proc = subprocess.run(cli, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    res = read_results(out)
    assert res.status == "completed"
    assert res.summary["mapping"]["points"] == {"upper": 21, "lower": 41}
    assert res.output("lower", "ground_motion").shape[1:] == (41, 2)
    assert res.output("upper", "ballast_force").shape[1:] == (21,)


def test_a_scenario_with_its_own_soil_points_in_x_x_is_refused_when_read():
    with pytest.raises(ScenarioError, match=r"soil.track: x-x"):
        parse_scenario(scenario_text(0.3, (41, 0.3)).replace('coupling = "x-t"',
                                                             'coupling = "x-x"'))
