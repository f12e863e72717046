"""Model parameters: paper defaults, wire round trip, and bad input refused by name.

Reference for the defaults: the paper's Tables 1-2, in SI units.
"""

from __future__ import annotations

import math

import pytest
from railcosim.protocol.errors import InvalidArgument, Unsupported
from railcosim.protocol.solver import CouplingSpec
from railcosim.vehicle_server.parameters import VehicleParams
from railcosim.vehicle_server.solver import COUPLING_OUTPUTS, VehicleSolver
from vehicle_helpers import SHORT, make_solver


def test_defaults_are_the_paper_values():
    p = VehicleParams()
    assert p.wheelset.mass == 10_000.0
    assert math.isclose(p.wheelset.speed * 3.6, 300.0)
    assert p.contact.k_hz == 92.86e9
    assert (p.rail.A, p.rail.I, p.rail.E, p.rail.rho) == (63.8e-4, 1987.8e-8, 210e9, 7800.0)
    assert p.rail.elements_per_bay == 2
    assert (p.railpad.k, p.railpad.d) == (180e6, 28e3)
    assert (p.sleeper.n_start, p.sleeper.n_coupling, p.sleeper.n_end) == (10, 81, 10)
    assert (p.sleeper.mass, p.sleeper.spacing) == (90.84, 0.6)
    assert (p.ballast.k, p.ballast.d) == (25.5e6, 40e3)
    assert p.gravity == 9.81
    # geometry of docs/ARCHITECTURE.md: x = 0 at the mid coupling sleeper, 101 sleepers
    assert p.rail_extent == pytest.approx((-30.0, 30.0))
    x = p.sleeper.positions()
    assert x[10 + 40] == pytest.approx(0.0, abs=1e-12)
    assert x[10] == pytest.approx(-24.0) and x[10 + 80] == pytest.approx(24.0)
    # the default start: in the start zone, 5 m before the first coupling sleeper
    assert p.start_position == pytest.approx(-29.0)


def test_round_trip_through_the_wire_form():
    p = VehicleParams.from_mapping(
        {"rail": {"E": 200e9}, "sleeper": {"n_coupling": 21}, "wheelset": {"x0": -10.0},
         "profile": {"x": [0.0, 1.0, 2.0, 3.0], "r": [0.0, 1e-4, 0.0, -1e-4]}}
    )
    assert VehicleParams.from_mapping(p.to_mapping()) == p
    assert p.rail.E == 200e9 and p.rail.I == 1987.8e-8  # others keep their default


BAD = [
    ({"wheelset": {"mass": -1.0}}, "model.wheelset.mass", "(0, inf)"),
    ({"wheelset": {"speed": 0.0}}, "model.wheelset.speed", "(0, inf)"),
    ({"wheelset": {"speed": -83.3}}, "model.wheelset.speed", "(0, inf)"),
    ({"wheelset": {"x0": -31.0}}, "model.wheelset.x0", "[-30, 30]"),
    ({"wheelset": {"x0": 30.5}}, "model.wheelset.x0", "[-30, 30]"),
    ({"contact": {"k_hz": 0.0}}, "model.contact.k_hz", "(0, inf)"),
    ({"contact": {"model": "linear"}}, "model.contact.model", "hertz"),
    ({"rail": {"E": 0.0}}, "model.rail.E", "(0, inf)"),
    ({"rail": {"I": -1e-5}}, "model.rail.I", "(0, inf)"),
    ({"rail": {"rho": 0}}, "model.rail.rho", "(0, inf)"),
    ({"rail": {"elements_per_bay": 0}}, "model.rail.elements_per_bay", "[1, 64]"),
    ({"rail": {"elements_per_bay": 1.5}}, "model.rail.elements_per_bay", "integer"),
    ({"railpad": {"k": 0.0}}, "model.railpad.k", "(0, inf)"),
    ({"railpad": {"d": -1.0}}, "model.railpad.d", "[0, inf)"),
    ({"ballast": {"k": 0.0}}, "model.ballast.k", "(0, inf)"),
    ({"ballast": {"d": -5.0}}, "model.ballast.d", "[0, inf)"),
    ({"sleeper": {"mass": -90.84}}, "model.sleeper.mass", "(0, inf)"),
    ({"sleeper": {"spacing": 0.0}}, "model.sleeper.spacing", "(0, inf)"),
    ({"sleeper": {"n_coupling": 0}}, "model.sleeper.n_coupling", "[1, "),
    ({"sleeper": {"n_start": -1}}, "model.sleeper.n_start", "[0, "),
    ({"sleeper": {"n_start": 0, "n_coupling": 1, "n_end": 0}}, "model.sleeper.n_coupling",
     "at least 2 sleepers"),
    ({"gravity": -9.81}, "model.gravity", "[0, inf)"),
    ({"integrator": {"tolerance": 0.0}}, "model.integrator.tolerance", "(0, inf)"),
    ({"integrator": {"max_halvings": 31}}, "model.integrator.max_halvings", "[0, 30]"),
    ({"integrator": {"min_halvings": 5, "max_halvings": 3}}, "model.integrator.min_halvings",
     "[0, 3]"),
    ({"integrator": {"adaptive": 1}}, "model.integrator.adaptive", "true or false"),
    ({"rail": {"E": "210e9"}}, "model.rail.E", "number"),
    ({"rail": {"E": True}}, "model.rail.E", "number"),
    ({"rail": {"E": float("nan")}}, "model.rail.E", "finite"),
    ({"ballast": {"k": float("inf")}}, "model.ballast.k", "finite"),
    ({"rail": {"youngs_modulus": 1.0}}, "model.rail.youngs_modulus", "unknown parameter"),
    ({"soil": {}}, "model.soil", "unknown section"),
    ({"rail": 3.0}, "model.rail", "must be a map"),
    ({"profile": {"x": [0.0, 1.0], "r": [0.0]}}, "model.profile.r", "as many samples"),
    ({"profile": {"x": [0.0, 0.0], "r": [0.0, 0.0]}}, "model.profile.x", "strictly increasing"),
    ({"profile": {"x": [0.0, 1.0], "z": [0.0, 0.0]}}, "model.profile.z", "unknown parameter"),
]


@pytest.mark.parametrize(("model", "field", "says"), BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_parameters_are_refused_at_configure_naming_field_and_range(model, field, says):
    s = VehicleSolver()
    spec = CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS, 0, None)
    with pytest.raises(InvalidArgument) as exc:
        s.configure(model, spec)
    assert exc.value.field == field
    assert says in exc.value.message
    assert s.config is None  # nothing half-configured


def test_coupling_mismatches_are_refused():
    s = VehicleSolver()
    with pytest.raises(Unsupported, match="role"):
        s.configure({}, CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",)))
    with pytest.raises(Unsupported, match=r"takes \['ground_motion'\]"):
        s.configure(SHORT, CouplingSpec("x-x", "upper", ("sleeper_motion",), COUPLING_OUTPUTS))
    with pytest.raises(Unsupported, match="soil_ballast_force"):
        s.configure(SHORT, CouplingSpec("x-x", "upper", ("ground_motion",),
                                        ("sleeper_motion", "soil_ballast_force")))
    with pytest.raises(InvalidArgument, match="coupling points"):
        s.configure(SHORT, CouplingSpec("x-t", "upper", ("ground_motion",), COUPLING_OUTPUTS,
                                        0, n_points=81))


def test_configure_reports_geometry_dofs_and_the_static_statement():
    s, res = make_solver()  # the paper's track
    assert res.n_points == 81
    i = range(81)
    expected = [(k - 40) * 0.6 for k in i]
    assert res.point_positions == pytest.approx(expected, abs=1e-12)
    # 201 rail nodes x 2 + 101 sleepers + 1 wheel
    assert res.info["dof"] == 2 * 201 + 101 + 1 == 504
    assert "relative to the static equilibrium of step 0" in res.info["static_state"]
    assert "static equilibrium of step 0" in s.capabilities.description
    assert set(COUPLING_OUTPUTS) <= set(res.outputs)
    assert res.outputs["sleeper_motion"].shape == (81, 2)
    assert res.outputs["ballast_force"].shape == (81,)
