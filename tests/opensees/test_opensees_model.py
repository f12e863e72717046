"""The OpenSees soil's model, before OpenSees: its own schema, the box under the declared
coupling points, clear errors.

The geometry is checked against what can be computed by hand from the box's
dimensions: node counts (the CI box's 14,850 DOF), the lumped mass summing to
rho times the box's volume, the Lysmer dashpots summing to rho c A over each
absorbing face, every footprint centred on its coupling point, receivers where
they were asked for; and array by array against the built-in soil given the
same soil in its own schema and the same interface (node grid, lumped masses,
dashpots, constrained components, footprint nodes, receivers): the adapter
re-implements the geometry without importing soil_server (a third party's
position), so exact equality (1e-12 relative for the float arrays) says both
build the same discrete soil. Then validate: what it refuses (the schema's
counterexamples at their exact dotted paths, points the box cannot carry,
the cross-field rules), that it answers what configure needs without loading
OpenSees and without changing the solver. No OpenSees is needed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from opensees_cases import XT, XX, builtin_model, coupling, interface
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.schema import counterexamples, violations
from railcosim.protocol.solver import CouplingSpec, Interface

from examples.opensees_soil.geometry import build_box
from examples.opensees_soil.parameters import MODEL_SCHEMA, OpenSeesSoilParameters
from examples.opensees_soil.solver import (
    CONFORMANCE_INTERFACE,
    CONFORMANCE_MODEL,
    OpenSeesSoilSolver,
)

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "examples" / "opensees_soil" / "ci.toml"


def _scenario_model() -> tuple[dict, int]:
    """examples/opensees_soil/ci.toml's configure model as the railcosim application
    composes it ([soil] verbatim, receivers from [outputs]) and its coupling sleeper count."""
    data = tomllib.loads(SCENARIO.read_text())
    model = {**data["soil"], "receivers": {"distances": data["outputs"]["receiver_distances"],
                                           "x": 0.0, "sample_every": 1}}
    return model, data["vehicle"]["sleeper"]["n_coupling"]


def _box(model: dict, n: int = 5, spacing: float = 0.6):
    return build_box(OpenSeesSoilParameters.from_mapping(model),
                     CouplingSpec(*XT, interface=interface(n, spacing)))


def test_scenario_box_has_the_ci_dof_count_and_conforms():
    model, n = _scenario_model()
    assert violations(model, MODEL_SCHEMA) == []
    box = _box(model, n)
    # scenarios/ci.toml's soil: 33 x 15 x 10 nodes, 14,850 DOF.
    assert box.n == (33, 15, 10) and box.n_dofs == 14850
    np.testing.assert_allclose(box.origin, (-9.6, 0.0, -5.4), rtol=0, atol=1e-12)


SHAPES = {  # OpenSees-schema models and their coupling sleeper counts
    "ci": (21, None),
    "quick": (81, {"material": "soft", "box": {"element_size": 0.6, "margin_x": 3.0,
                                               "half_width": 16.0, "depth": 10.0},
                   "receivers": {"distances": [0.0, 6.0, 12.0], "x": 1.2}}),
    "bricks": (1, {"box": {"element_size": [0.3, 0.4, 0.5], "margin_x": 1.0,
                           "half_width": 3.0, "depth": 2.0},
                   "footprint": {"length_x": 0.6, "width_y": 0.8},
                   "receivers": {"distances": [0.0, 0.8, 2.8]}}),
    "fixed": (3, {"material": "hard", "box": {"element_size": 0.3, "margin_x": 1.0,
                                              "half_width": 2.1, "depth": 2.1,
                                              "boundary": "fixed"},
                  "receivers": {"distances": [0.0, 0.6, 1.2], "sample_every": 2}}),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_same_mesh_boundary_footprints_and_receivers_as_builtin(name):
    from railcosim.soil_server.assembly import lumped_mass
    from railcosim.soil_server.boundary import Faces, constrained_mask, dashpot_diagonal
    from railcosim.soil_server.mesh import build_mesh
    from railcosim.soil_server.parameters import SoilParameters
    from railcosim.soil_server.receivers import build_receivers
    from railcosim.soil_server.rigid_surface import build_rigid_surfaces

    n, model = SHAPES[name]
    model = _scenario_model()[0] if model is None else model
    box = _box(model, n)
    sp = SoilParameters.from_mapping(builtin_model(model), interface=interface(n))
    mesh = build_mesh(sp.material, sp.mesh, sp.track)
    assert box.n == mesh.n and box.n_dofs == mesh.n_dofs
    np.testing.assert_allclose(box.origin, mesh.origin, rtol=0, atol=1e-12)
    np.testing.assert_allclose(box.h, mesh.h, rtol=1e-15)
    faces = Faces.from_mesh_parameters(sp.mesh)
    assert box.faces == dict(faces.items())
    # Built-in arrays are (3, nz, ny, nx); the adapter's (nz, ny, nx, 3).
    np.testing.assert_allclose(box.lumped_mass(sp.material.rho), lumped_mass(mesh, sp.material)[0],
                               rtol=1e-12)
    np.testing.assert_allclose(np.moveaxis(box.dashpots(sp.material), -1, 0),
                               dashpot_diagonal(mesh, faces, sp.material), rtol=1e-12)
    np.testing.assert_array_equal(np.moveaxis(box.fixed_mask(), -1, 0),
                                  constrained_mask(mesh, faces))
    rigid = build_rigid_surfaces(mesh, sp.track, sp.mesh)
    np.testing.assert_array_equal(box.footprints.ptr, rigid.ptr)
    for r in range(rigid.n):
        assert set(box.footprints.nodes_of(r)) == set(rigid.nodes_of(r))
        assert box.footprints.centre[r] in set(rigid.nodes_of(r))
    np.testing.assert_allclose(box.footprints.positions, rigid.positions, rtol=0, atol=1e-12)
    rec = build_receivers(mesh, sp.receivers, float(rigid.positions[(rigid.n - 1) // 2]))
    assert box.receivers.names == rec.names
    np.testing.assert_array_equal(box.receivers.nodes, rec.nodes)
    np.testing.assert_allclose(box.receivers.positions, rec.positions, rtol=0, atol=1e-12)


def test_mass_and_dashpots_sum_to_the_box_totals():
    model, n = _scenario_model()
    p = OpenSeesSoilParameters.from_mapping(model)
    box = _box(model, n)
    (x0, x1), (y0, y1), (z0, z1) = box.extent
    lx, ly, lz = x1 - x0, y1 - y0, z1 - z0
    m = p.material
    assert box.lumped_mass(m.rho).sum() == pytest.approx(m.rho * lx * ly * lz, rel=1e-12)
    c = box.dashpots(m)
    # Absorbing: x_min, x_max (area ly lz each), y_max (lx lz), z_min (lx ly).
    normal = {0: 2 * ly * lz, 1: lx * lz, 2: lx * ly}
    for comp in range(3):
        tangential = sum(normal.values()) - normal[comp]
        want = m.rho * m.c_p * normal[comp] + m.rho * m.c_s * tangential
        assert c[..., comp].sum() == pytest.approx(want, rel=1e-12)
    fixed = box.fixed_mask()
    assert fixed[:, 0, :, 1].all() and not fixed[..., 0].any() and not fixed[..., 2].any()


@pytest.mark.parametrize(("n", "spacing"), [(5, 0.6), (4, 0.6), (1, 0.6), (3, 1.2)])
def test_footprints_sit_on_the_declared_points(n, spacing):
    """Odd and even counts (x = 0 a point or halfway between two), one point, a wider
    pitch: each footprint's centre node is its point, its nodes inside its rectangle."""
    model = {"box": {"element_size": [0.2, 0.4, 0.5], "margin_x": 1.0, "half_width": 3.0,
                     "depth": 2.0},
             "footprint": {"length_x": 0.4, "width_y": 0.8},
             "receivers": {"distances": [0.0, 0.8, 2.8], "x": 0.0 if n % 2 else 0.3}}
    box = _box(model, n, spacing)
    xs = interface(n, spacing).positions
    fp = box.footprints
    np.testing.assert_array_equal(fp.positions, xs)
    xa, ya = box.axis(0), box.axis(1)
    nx, ny = box.n[0], box.n[1]
    for r in range(n):
        c = int(fp.centre[r])
        assert xa[c % nx] == pytest.approx(xs[r], abs=1e-12) and c // nx % ny == 0
        nodes = fp.nodes_of(r)
        assert c in set(nodes) and nodes.size == 3 * 3  # x: +-0.2 at hx 0.2; y: 0, 0.4, 0.8
        assert np.all(np.abs(xa[nodes % nx] - xs[r]) <= 0.2 + 1e-9)
        assert np.all(ya[nodes // nx % ny] <= 0.8 + 1e-9)
    assert box.extent[0][0] == pytest.approx(xs.min() - 1.2)  # footprint/2 + margin
    assert box.extent[0][1] == pytest.approx(xs.max() + 1.2)
    rec = box.receivers
    assert rec.names == ("y=0", "y=0.8", "y=2.8", "mid_sleeper")
    np.testing.assert_allclose(rec.positions[:3, 1], [0.0, 0.8, 2.8], atol=1e-12)
    np.testing.assert_allclose(rec.positions[-1], [xs[(n - 1) // 2], 0.0, 0.0], atol=1e-12)


FIXED_FACE = {"box": {"element_size": 0.15, "margin_x": 0.0, "boundary": "fixed",
                      "half_width": 1.5, "depth": 1.0}, "receivers": {"distances": [0.0]}}


@pytest.mark.parametrize(
    ("model", "field"),
    [
        ({"box": {"margn_x": 3.0}}, "model.box.margn_x"),
        ({"soil": {}}, "model.soil"),
        ({"track": {"n_coupling": 5}}, "model.track"),  # the points come from the interface
        ({"integrator": {"kind": "hht"}}, "model.integrator"),  # the built-in soil's key
        ({"material": "peat"}, "model.material"),
        ({"material": True}, "model.material"),
        ({"material": {"E": -1.0}}, "model.material.E"),
        ({"material": {"nu": 0.5}}, "model.material.nu"),
        ({"material": {"E": 1e7, "G": 4e6}}, "model.material.G"),
        ({"box": {"boundary": "periodic"}}, "model.box.boundary"),
        ({"box": {"element_size": [0.3, 0.3]}}, "model.box.element_size"),
        ({"box": {"element_size": [0.3, 0.0, 0.3]}}, "model.box.element_size[1]"),
        ({"footprint": {"width_y": 0.0}}, "model.footprint.width_y"),
        ({"analysis": {"alpha": -0.5}}, "model.analysis.alpha"),
        ({"analysis": {"linear_solver": "pardiso"}}, "model.analysis.linear_solver"),
        ({"analysis": {"dt": 0.0}}, "model.analysis.dt"),
        ({"receivers": {"sample_every": 0}}, "model.receivers.sample_every"),
        ({"receivers": {"sample_every": 1.5}}, "model.receivers.sample_every"),
        ({"receivers": {"distances": [0.0, 30.0]}}, "model.receivers.distances[1]"),
        ({"receivers": {"distances": [0.0, 1.0]}}, "model.receivers.distances[1]"),
        ({"receivers": {"x": 0.3}}, "model.receivers.x"),
        ({"receivers": {"x": 50.0}}, "model.receivers.x"),
        ({"box": {"half_width": 1.0}}, "model.footprint.width_y"),
        ({"footprint": {"length_x": 1.2}}, "model.footprint.length_x"),
        (FIXED_FACE, "model.box.margin_x"),
        ({"memory_limit": 1e3}, "model.box"),
    ],
)
def test_bad_model_is_refused_naming_the_field(model, field):
    with pytest.raises(InvalidArgument) as ei:
        OpenSeesSoilSolver().validate(model, coupling(XT, 3))
    assert ei.value.field == field
    assert str(ei.value).startswith(f"{field}: ")


def _points(rows: list[list[float]], **element: float) -> Interface:
    return Interface(np.array(rows), kind="sleeper", element=element)


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        (CouplingSpec(*XT), "coupling.interface"),
        (CouplingSpec(*XT, interface=_points([[0.0, 0.5, 0.0]])),
         "coupling.interface.coordinates"),
        (CouplingSpec(*XT, interface=_points([[0.0, 0.0, -0.1]])),
         "coupling.interface.coordinates"),
        (CouplingSpec(*XT, interface=_points([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])),
         "coupling.interface.coordinates"),
        (CouplingSpec(*XX, interface=_points([[0.0, 0.0, 0.0]])),
         "coupling.interface.element.stiffness"),
        (CouplingSpec(*XX, interface=_points([[0.0, 0.0, 0.0]], stiffness=1e7, damping=-1.0)),
         "coupling.interface.element.damping"),
        (CouplingSpec(*XX, n_points=4, interface=interface(3)), "coupling.n_points"),
    ],
)
def test_points_the_box_cannot_carry_are_refused(spec, field):
    with pytest.raises(InvalidArgument) as ei:
        OpenSeesSoilSolver().validate(CONFORMANCE_MODEL, spec)
    assert ei.value.field == field, str(ei.value)


def test_x_t_needs_no_coupling_element():
    spec = CouplingSpec(*XT, interface=_points([[-0.6, 0.0, 0.0], [0.6, 0.0, 0.0]]))
    assert OpenSeesSoilSolver().validate(CONFORMANCE_MODEL, spec).n_points == 2


def test_every_schema_counterexample_is_refused_at_its_path():
    """What the conformance kit checks remotely (rule M1), here for every counterexample:
    the published schema and validate say the same, INVALID_ARGUMENT at the exact path."""
    solver = OpenSeesSoilSolver()
    schema = solver.capabilities.model_schema
    spec = CouplingSpec(*XT, interface=CONFORMANCE_INTERFACE)
    assert violations(CONFORMANCE_MODEL, schema) == []
    cases = list(counterexamples(CONFORMANCE_MODEL, schema))
    paths = {path for path, _, _ in cases}
    # Every table and leaf of the example is reached.
    assert {"model.no_such_key", "model.box.margin_x", "model.footprint.width_y",
            "model.analysis.alpha", "model.receivers.distances[2]",
            "model.receivers.sample_every"} <= paths
    wrong = []
    for path, model, why in cases:
        try:
            solver.validate(model, spec)
            wrong.append(f"{path} ({why}): accepted")
        except InvalidArgument as exc:
            if type(exc) is not InvalidArgument or exc.field != path:
                wrong.append(f"{path} ({why}): {type(exc).__name__} at {exc.field}")
    assert not wrong, wrong


def test_validate_answers_what_configure_needs_and_changes_nothing():
    solver = OpenSeesSoilSolver()
    spec = CouplingSpec(*XX, interface=interface(5))
    model, _ = _scenario_model()
    res = solver.validate(model, spec)
    assert res.n_points == 5
    np.testing.assert_array_equal(res.point_positions, interface(5).positions)
    assert set(res.outputs) == {"ground_motion", "soil_ballast_force", "receiver_velocity",
                                "receiver_times"}
    assert res.outputs["receiver_velocity"].shape == (-1, 7, 3)
    assert res.info["ballast"] == {"k": 25.5e6, "d": 40e3, "owned": True,
                                   "from": "coupling.interface.element"}
    assert solver.params is None and solver.domain is None and solver.config is None
    # Without a coupling, the model alone.
    alone = solver.validate(model)
    assert alone.n_points == 0 and alone.info["material"]["E"] == 10e6
    with pytest.raises(InvalidArgument) as ei:
        solver.validate({**model, "receivers": {"distances": [9.0]}})
    assert ei.value.field == "model.receivers.distances[0]"


def test_adapter_uses_only_the_public_sdk():
    """A third party's position: protocol's SDK, numpy, click and OpenSeesPy, nothing else
    of this repository; and, like the built-in solvers, no ZeroMQ below the CLI edge
    (OpenSeesPy itself is loaded only when a model is built: validate never loads it)."""
    package = ROOT / "examples" / "opensees_soil"
    ours = {"soil_server", "vehicle_server", "oscillator_server", "master", "monolithic"}
    found = {}
    for path in package.glob("*.py"):
        roots = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                roots.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split(".")[0])
        if roots & ours:
            found[path.name] = sorted(roots & ours)
    assert not found, found
    code = ("import sys; from railcosim.protocol.solver import CouplingSpec; "
            "from examples.opensees_soil.solver import *; "
            "s = OpenSeesSoilSolver(); "
            "s.validate(CONFORMANCE_MODEL, CouplingSpec('x-t', 'lower', ('ballast_force',), "
            "('ground_motion',), interface=CONFORMANCE_INTERFACE)); "
            "sys.exit(1 if {'zmq', 'openseespy'} & set(sys.modules) else 0)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
