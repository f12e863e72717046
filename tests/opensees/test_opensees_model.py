"""The OpenSees soil's model, before OpenSees: same mesh as the built-in soil, clear errors.

The adapter re-implements the documented geometry rules without importing
soil_server (a third party's position); here the two are compared array by
array on the scenario shapes (CI box, quick box, a quarter model, the f_max
element-size rule, a fixed boundary): node grid, lumped masses, Lysmer
dashpot coefficients, constrained components, footprint nodes and receivers.
Exact equality is expected (the same arithmetic on the same numbers), to
1e-12 relative for the float arrays. Then the configure mapping's errors.
No OpenSees is needed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument, Unsupported
from railcosim.soil_server.assembly import lumped_mass
from railcosim.soil_server.boundary import Faces, constrained_mask, dashpot_diagonal
from railcosim.soil_server.mesh import build_mesh
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.receivers import build_receivers
from railcosim.soil_server.rigid_surface import build_rigid_surfaces

from examples.opensees_soil.geometry import build_box
from examples.opensees_soil.parameters import OpenSeesSoilParameters

TRACK21 = {"n_coupling": 21, "spacing": 0.6}
MODELS = {
    "ci": {"material": "soft", "mesh": {"element_size": 0.6, "margin_x": 3.0,
                                        "half_width": 8.0, "depth": 5.0},
           "track": TRACK21, "receivers": {"distances": [0.0, 1.2, 2.4, 3.6, 4.8, 6.0]}},
    "quick": {"material": "soft", "mesh": {"element_size": 0.6, "margin_x": 3.0,
                                           "half_width": 16.0, "depth": 10.0},
              "track": {"n_coupling": 81, "spacing": 0.6},
              "receivers": {"distances": [0.0, 6.0, 12.0], "x": 1.2}},
    "quarter": {"mesh": {"element_size": [0.3, 0.4, 0.5], "margin_x": 1.0, "half_width": 3.0,
                         "depth": 2.0, "x_symmetry": True},
                "track": {"n_coupling": 1, "spacing": 0.6,
                          "footprint": {"length_x": 0.6, "width_y": 0.8}},
                "receivers": {"distances": [0.0, 1.0, 2.9]}},
    "f_max": {"material": "hard", "mesh": {"f_max": 150.0, "margin_x": 1.0, "half_width": 2.0,
                                           "depth": 2.0, "boundary": "fixed"},
              "track": {"n_coupling": 3, "spacing": 0.6},
              "receivers": {"distances": [0.0, 0.5, 1.0], "sample_every": 2}},
}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_same_mesh_boundary_footprints_and_receivers_as_builtin(name):
    model = MODELS[name]
    box = build_box(OpenSeesSoilParameters.from_mapping(model))
    sp = SoilParameters.from_mapping(model)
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


def test_ci_box_has_the_scenario_dof_count():
    # scenarios/ci.toml's comment: 14,850 DOF.
    assert build_box(OpenSeesSoilParameters.from_mapping(MODELS["ci"])).n_dofs == 14850


@pytest.mark.parametrize(
    ("model", "field"),
    [
        ({"mesh": {"depht": 3.0}}, "model.mesh.depht"),
        ({"soil": {}}, "model.soil"),
        ({"material": "peat"}, "model.material"),
        ({"material": {"E": -1.0}}, "model.material.E"),
        ({"material": {"nu": 0.5}}, "model.material.nu"),
        ({"mesh": {"boundary": "periodic"}}, "model.mesh.boundary"),
        ({"mesh": {"element_size": [0.3, 0.3]}}, "model.mesh.element_size"),
        ({"track": {"n_coupling": 0}}, "model.track.n_coupling"),
        ({"track": {"footprint": {"width_y": 0.0}}}, "model.track.footprint.width_y"),
        ({"integrator": {"kind": "rk4"}}, "model.integrator.kind"),
        ({"integrator": {"alpha": -0.5}}, "model.integrator.alpha"),
        ({"integrator": {"linear_solver": "pardiso"}}, "model.integrator.linear_solver"),
        ({"receivers": {"sample_every": 0}}, "model.receivers.sample_every"),
        ({"receivers": {"distances": [30.0]}}, "model.receivers.distances"),
        ({"mesh": {"half_width": 1.0}}, "model.track.footprint.width_y"),
        ({"mesh": {"element_size": 0.15, "margin_x": 0.0, "boundary": "fixed",
                   "half_width": 1.5, "depth": 1.0},
          "track": {"n_coupling": 3}, "receivers": {"distances": [0.0]}},
         "model.mesh.margin_x"),
    ],
)
def test_bad_model_is_refused_naming_the_field(model, field):
    with pytest.raises(InvalidArgument) as ei:
        build_box(OpenSeesSoilParameters.from_mapping(model))
    assert ei.value.field == field
    assert str(ei.value)


def test_what_this_server_cannot_do_is_unsupported_or_warned():
    with pytest.raises(Unsupported) as ei:
        OpenSeesSoilParameters.from_mapping({"snapshots": {"every": 10}})
    assert ei.value.field == "model.snapshots.every" and "no surface snapshots" in str(ei.value)
    explicit = {"integrator": {"kind": "explicit", "safety": 0.8}}
    with pytest.raises(Unsupported) as ei:
        OpenSeesSoilParameters.from_mapping(explicit, explicit="refuse")
    assert ei.value.field == "model.integrator.kind" and "implicitly" in str(ei.value)
    p = OpenSeesSoilParameters.from_mapping(explicit)
    (warning,) = p.warnings()
    assert "HHT-alpha" in warning and "explicit" in warning
    assert OpenSeesSoilParameters.from_mapping({"integrator": {"kind": "hht"}}).warnings() == []


def test_adapter_uses_only_the_public_sdk():
    """A third party's position: protocol's SDK, numpy, click and OpenSeesPy, nothing else
    of this repository; and, like the built-in solvers, no ZeroMQ below the CLI edge
    (OpenSeesPy itself is loaded only when a model is built)."""
    root = Path(__file__).resolve().parents[2]
    package = root / "examples" / "opensees_soil"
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
    code = ("import sys, examples.opensees_soil.solver; "
            "sys.exit(1 if {'zmq', 'openseespy'} & set(sys.modules) else 0)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
