"""A soil box graded in depth (model.mesh.grade_below / grade_ratio / grade_max).

References, none of them the code's own earlier output:

* the textbook element-by-element assembly with one element matrix per layer
  (``assemble_stiffness``) against the kernels' per-level stencil tables, and
  the matrix-free K*w against the assembled matrix;
* the patch test: a linear displacement field u = G x has a constant stress,
  so K u vanishes at every node off the box faces, whatever the layer
  thicknesses (trilinear elements on a rectilinear grid reproduce it exactly);
  a rigid translation gives K u = 0 everywhere;
* exact totals: the lumped mass is rho times the box volume, the dashpots of a
  face add up to rho c times its area;
* causality: an explicit run under a sleeper load, graded against the uniform
  box of the same surface spacing, agrees at the surface until the scheme's
  numerical front could have reached the first graded layer and come back,
  and stays close afterwards.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec
from railcosim.soil_server.assembly import (
    assemble_stiffness,
    lumped_mass,
    mesh_tables,
    stiffness_csr,
)
from railcosim.soil_server.boundary import Faces, dashpot_diagonal
from railcosim.soil_server.kernels import stencil_apply
from railcosim.soil_server.mesh import BoxMesh, build_mesh, graded_depths
from railcosim.soil_server.parameters import MeshParameters, SoilParameters
from railcosim.soil_server.solver import CONFORMANCE_MODEL, SoilSolver

MAT = SoilParameters.from_mapping({"material": "medium"}).material
#: 6 x 4 nodes in x, y; 8 levels whose layers grow 0.3, 0.3, 0.36, 0.43, ... m.
Z = tuple(float(v) for v in -graded_depths(0.3, 2.5, 0.6, 1.2, 0.8)[::-1])
GRADED = BoxMesh((-0.75, 0.0, Z[0]), (0.3, 0.4, 0.3), (6, 4, len(Z)), Z)


@pytest.mark.parametrize("args", [(0.3, 6.0, 1.0, 1.25, 0.9), (0.6, 12.0, 4.8, 1.2, 1.8),
                                  (0.6, 12.0, 7.2, 1.15, 1.2), (0.3, 2.5, 0.6, 1.2, 0.8),
                                  (0.6, 5.0, 1.8, 1.25, 1.5)])
def test_graded_depths_keep_the_surface_layers_grow_by_the_ratio_and_keep_the_box(args):
    hz, depth, below, ratio, h_max = args
    d = graded_depths(*args)
    t = np.diff(d)
    n_fine = int(np.ceil(below / hz - 1e-9))
    np.testing.assert_allclose(t[:n_fine], hz)  # whole layers of hz down to `below`
    assert d[-1] == pytest.approx(np.ceil(depth / hz - 1e-9) * hz, abs=1e-12)  # the box
    coarse = t[n_fine:]
    assert coarse.size >= 2 and coarse.min() >= hz * (1 - 1e-9)  # no finer than hz
    assert coarse.max() <= 1.1 * h_max
    growth = coarse[1:] / coarse[:-1]  # the ratio, but where the cap holds them level
    assert np.all((np.abs(growth - ratio) < 1e-9) | (growth <= ratio))
    assert np.all(growth >= 1 - 1e-9)
    with pytest.raises(InvalidArgument, match="grade_max"):
        graded_depths(0.3, 6.0, 1.0, 1.25, 0.2)


@pytest.mark.parametrize(("key", "value", "needle"), [
    ("grade_ratio", 1.0, r"\(1, 2\]"), ("grade_ratio", 3.0, r"\(1, 2\]"),
    ("grade_below", 20.0, "less than model.mesh.depth"), ("grade_below", -1.0, "> 0"),
    ("grade_below", True, "> 0"), ("grade_below", "3 m", "> 0"),
    ("grade_max", 0.0, "> 0"), ("grade_max", float("nan"), "> 0")])
def test_bad_grading_is_refused_naming_the_key(key, value, needle):
    extra = {} if key == "grade_below" else {"grade_below": 3.0}
    with pytest.raises(InvalidArgument, match=needle) as info:
        MeshParameters(**{key: value, **extra})
    assert info.value.field == f"model.mesh.{key}"


@pytest.mark.parametrize("key", ["grade_ratio", "grade_max"])
def test_a_grading_key_without_grade_below_is_refused_not_ignored(key):
    with pytest.raises(InvalidArgument, match=r"no effect without model\.mesh\.grade_below"):
        MeshParameters(**{key: 1.5})
    assert MeshParameters(grade_below=3.0, **{key: 1.5}).grade_below == 3.0


def test_per_level_stencils_reproduce_the_element_by_element_matrix():
    tables = mesh_tables(GRADED, MAT, Faces())
    assert tables.stencil.shape[0] == GRADED.nz  # one row per level
    K_ref = assemble_stiffness(GRADED, MAT)
    K = stiffness_csr(GRADED, tables)
    scale = abs(K_ref).max()
    assert abs(K - K_ref).max() <= 1e-12 * scale
    assert abs(K - K.T).max() <= 1e-12 * scale
    # ... and the matrix-free product is the matrix's (fast interior path included).
    assert tables.sparse_interior
    rng = np.random.default_rng(7)
    w = rng.standard_normal(GRADED.shape)
    out = np.empty_like(w)
    stencil_apply(w, out, tables.stencil, tables.sparse_interior)
    np.testing.assert_allclose(out.ravel(), K_ref @ w.ravel(), rtol=0,
                               atol=1e-11 * scale * np.abs(w).max())


def _field(mesh, fn):
    z, y, x = np.meshgrid(mesh.axis(2), mesh.axis(1), mesh.axis(0), indexing="ij")
    return np.stack(fn(x, y, z))


def test_patch_test_linear_fields_load_no_interior_node():
    K = assemble_stiffness(GRADED, MAT)
    G = np.array([[1.0, 0.3, -0.2], [0.1, -0.5, 0.4], [0.25, 0.2, 0.7]]) * 1e-3
    u = _field(GRADED, lambda x, y, z: [G[c, 0] * x + G[c, 1] * y + G[c, 2] * z
                                        for c in range(3)])
    f = (K @ u.ravel()).reshape(GRADED.shape)
    scale = abs(K).max() * np.abs(u).max()
    assert np.abs(f[:, 1:-1, 1:-1, 1:-1]).max() <= 1e-12 * scale
    assert np.abs(f[:, 0]).max() > 1e-3 * scale  # the faces carry the traction (not vacuous)
    rigid = _field(GRADED, lambda x, y, z: [0 * x + 1e-3, 0 * y - 2e-3, 0 * z + 5e-4])
    assert np.abs(K @ rigid.ravel()).max() <= 1e-12 * abs(K).max() * 2e-3


def test_mass_and_dashpots_add_up_to_volume_and_face_areas():
    (x0, x1), (y0, y1), (z0, z1) = GRADED.extent
    lx, ly, lz = x1 - x0, y1 - y0, z1 - z0
    m = lumped_mass(GRADED, MAT)
    for c in range(3):
        assert m[c].sum() == pytest.approx(MAT.rho * lx * ly * lz, rel=1e-12)
    # The same through the kernels' tables (what the integrators use).
    from railcosim.soil_server.assembly import expand
    tables = mesh_tables(GRADED, MAT, Faces())
    assert expand(GRADED, tables.mass).sum() == pytest.approx(MAT.rho * lx * ly * lz, rel=1e-12)
    only_bottom = Faces(x_min="free", x_max="free", y_max="free", z_min="absorbing")
    c = dashpot_diagonal(GRADED, only_bottom, MAT)
    assert c[2].sum() == pytest.approx(MAT.rho * MAT.c_p * lx * ly, rel=1e-12)
    assert c[0].sum() == pytest.approx(MAT.rho * MAT.c_s * lx * ly, rel=1e-12)
    only_side = Faces(x_min="free", x_max="free", y_max="absorbing", z_min="free")
    c = dashpot_diagonal(GRADED, only_side, MAT)
    assert c[1].sum() == pytest.approx(MAT.rho * MAT.c_p * lx * lz, rel=1e-12)
    assert c[2].sum() == pytest.approx(MAT.rho * MAT.c_s * lx * lz, rel=1e-12)


def _model(**mesh):
    m = copy.deepcopy(CONFORMANCE_MODEL)
    m["mesh"] = {**m["mesh"], "element_size": 0.3, "half_width": 3.0, "depth": 6.0, **mesh}
    return m


def test_graded_box_has_fewer_dofs_and_matches_the_uniform_one_until_waves_return():
    """Causality, then closeness. Surface spacing 0.3 m on both boxes (6 m deep); the
    graded one keeps it to 1.8 m depth, then layers grow by 1.3 up to about 1.2 m, the
    box as deep (38 % fewer DOF). The explicit scheme's numerical front moves one element
    per microstep (0.3 m per 0.487 ms = 616 m/s, faster than c_p = 347 m/s): nothing from
    the first graded layer can reach the surface before 2 x 1.8 / 616 = 5.8 ms. Until
    then the two boxes
    integrate the same equations near the surface and differ only by their microsteps
    (each box's own stability limit, 0.17 % apart): measured 8.7e-9 of the peak over the
    first 4 ms, tolerance 1e-6 (a few 1e-6 at 5 ms: the front's leading tail). Afterwards
    the coarser deep layers show, slightly: measured 5.5e-4 of the peak over 60 ms;
    tolerance 5e-3, well under the coupling errors the study measures on the CI case
    (PPV 0.75-6.8 %)."""
    xt = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
    H = 1e-3
    out = {}
    for name, mesh in (("uniform", {}), ("graded", {"grade_below": 1.8, "grade_ratio": 1.3,
                                                    "grade_max": 1.2})):
        s = SoilSolver()
        res = s.configure(_model(**mesh), xt)
        out[name] = {"dofs": s.system.mesh.n_dofs, "info": res.info, "gm": []}
        s.initialize(0.0)
        for k in range(60):
            r = s.step(k * H, H, {"ballast_force": InputSignal(
                k * H, H, np.array([[0.0, 2e4, 0.0]]))})
            out[name]["gm"].append(r.outputs["ground_motion"].copy())
        s.finalize()
    assert out["graded"]["dofs"] < 0.7 * out["uniform"]["dofs"]
    thick = out["graded"]["info"]["layer_thickness"]
    assert thick[-1] == pytest.approx(0.3) and 0.3 < max(thick) <= 1.1 * 1.2
    assert sum(thick) == pytest.approx(6.0)  # the box of the uniform mesh
    assert "layer_thickness" not in out["uniform"]["info"]
    a, b = (np.array(out[n]["gm"]) for n in ("uniform", "graded"))
    peak = np.abs(a).max()
    assert peak > 0
    early = np.abs(a[:4] - b[:4]).max() / np.abs(a[:4]).max()
    assert early <= 1e-6, early
    assert np.abs(a - b).max() <= 5e-3 * peak, np.abs(a - b).max() / peak


def test_build_mesh_grades_only_below_the_given_depth():
    params = SoilParameters.from_mapping(_model(grade_below=1.8, grade_ratio=1.3,
                                                grade_max=1.2))
    mesh = build_mesh(params.material, params.mesh, params.track)
    assert mesh.graded and mesh.extent[2] == (pytest.approx(-6.0), 0.0)
    t = mesh.spacing(2)[::-1]  # from the surface down
    np.testing.assert_allclose(t[:6], 0.3)
    assert np.all(np.diff(t) >= -1e-12) and 0.3 < t.max() <= 1.1 * 1.2
    assert mesh.h == (0.3, 0.3, 0.3)  # x, y and the surface layer
    refined = mesh.refined(2)
    np.testing.assert_allclose(refined.spacing(2), np.repeat(mesh.spacing(2) / 2, 2))


def test_hht_on_a_graded_box_matches_the_uniform_one():
    """The implicit integrator assembles K, M and C from the same per-level tables. Over
    20 ms under a sleeper load the graded box's surface motion is within 5.7e-4 of the
    peak of the uniform box's (measured; both at the surface layer's microstep); the
    tolerance 5e-3 is the explicit test's."""
    xt = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
    H = 1e-3
    got = []
    for mesh in ({}, {"grade_below": 1.8, "grade_ratio": 1.3, "grade_max": 1.2}):
        m = _model(**mesh)
        m["integrator"] = {"kind": "hht"}
        s = SoilSolver()
        s.configure(m, xt)
        s.initialize(0.0)
        got.append(np.array([s.step(k * H, H, {"ballast_force": InputSignal(
            k * H, H, np.array([[0.0, 2e4, 0.0]]))}).outputs["ground_motion"].copy()
            for k in range(20)]))
        s.finalize()
    a, b = got
    assert np.abs(a).max() > 0
    assert np.abs(a - b).max() <= 5e-3 * np.abs(a).max()


def test_a_scenario_grades_its_soil_through_soil_mesh_keys():
    from pathlib import Path

    from railcosim.railway.scenario import ScenarioError, parse_scenario

    ci = Path(__file__).resolve().parents[2] / "scenarios" / "ci.toml"
    text = ci.read_text()
    line = "depth = 5.0               # m\n"
    assert text.count(line) == 1
    uniform = parse_scenario(text, source=str(ci), name="ci")
    graded = parse_scenario(text.replace(line, line + "grade_below = 1.8\ngrade_ratio = 1.25\n"
                                         "grade_max = 1.5\n"), source=str(ci), name="ci")
    assert graded.soil_dofs == 11880 < uniform.soil_dofs == 14850  # 10 -> 8 z levels
    with pytest.raises(ScenarioError, match="grade_ratio"):
        parse_scenario(text.replace(line, line + "grade_ratio = 0.8\n"), source=str(ci),
                       name="ci")
