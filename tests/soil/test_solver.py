"""SoilSolver through the Solver contract: configure facts, bad input, rollback, divergence."""

from __future__ import annotations

import copy
import time

import numpy as np
import pytest
from railcosim.protocol.errors import BadShape, Divergence, InvalidArgument, NonFinite, Unsupported
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.solver import CONFORMANCE_MODEL, SoilSolver
from railcosim.soil_server.system import SoilSystem

XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
XX = CouplingSpec("x-x", "lower", ("sleeper_motion",), ("ground_motion", "soil_ballast_force"))
H = 1e-3


def model(**changes):
    m = copy.deepcopy(CONFORMANCE_MODEL)
    for path, value in changes.items():
        d = m
        keys = path.split("__")
        for k in keys[:-1]:
            if not isinstance(d.get(k), dict):
                d[k] = {}
            d = d[k]
        d[keys[-1]] = value
    return m


def force(t, value=(0.0, 1e4, 0.0)):
    return {"ballast_force": InputSignal(t, H, np.array([value]))}


def run(solver, n, t0=0.0, value=(0.0, 1e4, 0.0)):
    outs = []
    t = t0
    for _ in range(n):
        outs.append(solver.step(t, H, force(t, value)).outputs)
        t += H
    return outs


def test_configure_reports_the_model():
    s = SoilSolver()
    r = s.configure(model(), XT)
    assert r.n_points == 3
    np.testing.assert_allclose(r.point_positions, [-0.6, 0.0, 0.6])
    info = r.info
    for key in (
        "n_dofs",
        "n_nodes",
        "microstep",
        "achievable_frequency",
        "receiver_positions",
        "receiver_names",
        "static_equilibrium",
        "lambda_max_power",
    ):
        assert key in info
    assert info["n_dofs"] == 3 * info["n_nodes"]
    assert info["receiver_names"][-1] == "mid_sleeper"
    np.testing.assert_allclose(info["receiver_positions"][1], [0.0, 1.2, 0.0])
    assert set(r.outputs) == {"ground_motion", "receiver_velocity", "receiver_times"}
    assert info["achievable_frequency"] == pytest.approx(info["material"]["c_s"] / (10 * 0.6))


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"material": {"nu": 0.5}}, "model.material.nu"),
        ({"material": {"E": 0.0}}, "model.material.E"),
        ({"material": {"E": -1e6}}, "model.material.E"),
        ({"material": {"rho": 0.0}}, "model.material.rho"),
        ({"material": "granite"}, "model.material"),
        ({"soil": {}}, "model.soil"),
        ({"mesh__elementsize": 0.5}, "model.mesh.elementsize"),
        ({"mesh__boundary": "sponge"}, "model.mesh.boundary"),
        ({"footprint__width_y": 5.0}, "model.footprint.width_y"),
        ({"footprint__length_x": 1.5}, "model.footprint"),  # neighbours overlap
        ({"mesh__x_symmetry": True}, "model.footprint"),  # sleepers at x < 0 off the mesh
        (
            {"footprint__length_x": 0.1, "mesh__element_size": [0.5, 0.6, 0.6]},
            "model.footprint",
        ),  # no node within 5 cm of x = +-0.6
        ({"receivers__distances": [0.0, 30.0]}, "model.receivers.distances"),
        ({"integrator__kind": "rk4"}, "model.integrator.kind"),
        ({"integrator__alpha": -0.5}, "model.integrator.alpha"),
        ({"track__n_coupling": 0}, "model.track.n_coupling"),
    ],
)
def test_bad_model_is_refused_by_name(changes, field):
    if set(changes) & {"material", "soil"}:  # whole sections replaced
        m = {**copy.deepcopy(CONFORMANCE_MODEL), **changes}
    else:  # dotted leaves changed
        m = model(**changes)
    with pytest.raises(InvalidArgument) as info:
        SoilSolver().configure(m, XT)
    assert info.value.field == field, str(info.value)


def test_too_large_mesh_refused_before_allocation():
    s = SoilSolver()
    t0 = time.perf_counter()
    with pytest.raises(InvalidArgument) as info:
        s.configure({"mesh": {"element_size": 0.02}}, XT)
    assert time.perf_counter() - t0 < 5.0
    assert info.value.field == "model.mesh.element_size"
    assert "GiB" in str(info.value) and info.value.details["estimate_bytes"] > 1e11


def test_under_resolved_element_size_warns_with_achievable_frequency():
    r = SoilSolver().configure(model(mesh__f_max=100.0), XT)
    (msg,) = r.info["warnings"]
    assert "achievable frequency 33.44 Hz" in msg


def test_f_max_derives_element_size():
    r = SoilSolver().configure(
        {**model(), "mesh": {"f_max": 30.0, "margin_x": 1.2, "half_width": 2.4, "depth": 2.4}}, XT
    )
    # h = c_s / (10 f_max) = 0.669 m, rounded down to a divisor of the 0.6 m spacing.
    assert r.info["element_size"] == [0.6, 0.6, 0.6]
    assert r.info["warnings"] == []


def test_wrong_coupling_inputs_refused():
    bad = CouplingSpec("x-t", "lower", ("sleeper_motion",), ("ground_motion",))
    with pytest.raises(Unsupported) as info:  # a catalogue variable it cannot take
        SoilSolver().configure(model(), bad)
    assert info.value.field == "coupling.inputs[0]"


def test_bad_inputs_refused_without_advancing():
    s = SoilSolver()
    s.configure(model(), XT)
    s.initialize(0.0)
    with pytest.raises(BadShape):
        s.step(0.0, H, {"ballast_force": InputSignal(0.0, H, np.zeros((1, 4)))})
    with pytest.raises(NonFinite):
        s.step(0.0, H, {"ballast_force": InputSignal(0.0, H, np.array([[0.0, np.nan, 0.0]]))})
    assert s.time == 0.0
    run(s, 1)
    assert s.time == pytest.approx(H)


def test_divergence_names_the_time_and_keeps_the_state():
    s = SoilSolver()
    s.configure(model(integrator__max_velocity=1e-4), XT)
    s.initialize(0.0)
    run(s, 2, value=(0.0, 1.0, 0.0))  # tiny force: stays below the bound
    before = s.save()
    with pytest.raises(Divergence) as info:
        run(s, 1, t0=2 * H, value=(0.0, 1e6, 0.0))
    assert "at t = " in str(info.value) and 2 * H < info.value.details["t"] <= 3 * H + 1e-12
    assert s.time == pytest.approx(2 * H)
    # The failed step left the state as it was: repeating the good path is bit-identical.
    after_fail = run(s, 1, t0=2 * H, value=(0.0, 1.0, 0.0))
    s.restore(before)
    again = run(s, 1, t0=2 * H, value=(0.0, 1.0, 0.0))
    np.testing.assert_array_equal(after_fail[0]["ground_motion"], again[0]["ground_motion"])


@pytest.mark.parametrize("kind", ["explicit", "hht"])
@pytest.mark.parametrize("coupling", [XT, XX])
def test_save_restore_bit_identical(kind, coupling):
    s = SoilSolver()
    s.configure(model(integrator__kind=kind), coupling)
    s.initialize(0.0)
    name = coupling.inputs[0]

    def inputs(t, k):
        base = (
            np.array([0.0, 1e4 * (1 + k), -3e3])
            if name == "ballast_force"
            else np.array([[0.0, 0.0], [-1e-4 * (1 + k), -1e-2], [2e-5, 0.0]])
        )
        return {name: InputSignal(t, H, np.stack([base, 1.1 * base, 0.9 * base]))}  # order 2

    t = 0.0
    for k in range(3):
        s.step(t, H, inputs(t, k))
        t += H
    state = s.save()
    first = [s.step(t + j * H, H, inputs(t + j * H, j)).outputs for j in range(3)]
    s.restore(state)
    second = [s.step(t + j * H, H, inputs(t + j * H, j)).outputs for j in range(3)]
    for a, b in zip(first, second, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    assert np.abs(first[-1]["ground_motion"]).max() > 0


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_a_save_that_reuses_a_discarded_state_is_exact_and_allocates_nothing(kind):
    """save(reuse=old) (what the runtime does when a tag is saved again) copies into old's
    buffers instead of allocating (bench: 4.5 -> 1.6 ms at paper scale), and restoring it
    is as exact as restoring a fresh save: both repeat the same steps bit for bit."""
    s = SoilSolver()
    s.configure(model(integrator__kind=kind), XT)
    s.initialize(0.0)
    run(s, 2, value=(0.0, 2e4, 0.0))
    old = s.save()
    old_arrays = [a for a in _state_arrays(old)]
    run(s, 2, t0=2 * H, value=(0.0, 1e4, 0.0))
    fresh = s.save()
    reused = s.save(reuse=old)
    new_arrays = _state_arrays(reused)
    assert len(new_arrays) == len(old_arrays) >= 3
    assert all(a is b for a, b in zip(new_arrays, old_arrays, strict=True))  # no allocation
    for a, b in zip(new_arrays, _state_arrays(fresh), strict=True):
        np.testing.assert_array_equal(a, b)
    assert reused[0] == fresh[0] == pytest.approx(4 * H)
    first = run(s, 2, t0=4 * H, value=(0.0, -1e4, 0.0))
    s.restore(reused)
    second = run(s, 2, t0=4 * H, value=(0.0, -1e4, 0.0))
    s.restore(fresh)
    third = run(s, 2, t0=4 * H, value=(0.0, -1e4, 0.0))
    for a, b, c in zip(first, second, third, strict=True):
        np.testing.assert_array_equal(a["ground_motion"], b["ground_motion"])
        np.testing.assert_array_equal(a["ground_motion"], c["ground_motion"])
    assert np.abs(first[-1]["ground_motion"]).max() > 0


def _state_arrays(state):
    """The integrator's arrays inside a SoilSolver.save() state."""
    inner = state[3][0]  # (integrator state, steps)
    arrays = inner[0] if isinstance(inner[0], list) else inner[:3]
    assert all(isinstance(a, np.ndarray) for a in arrays) and arrays[0].size > 100
    return list(arrays)


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_microsteps_land_on_the_macro_step_and_receivers_sample_them(kind):
    s = SoilSolver()
    s.configure(model(integrator__kind=kind), XT)
    s.initialize(0.0)
    Hs = 2.5e-3
    res = s.step(0.0, Hs, {"ballast_force": InputSignal(0.0, Hs, np.array([[0.0, 1e4, 0.0]]))})
    n = res.microsteps
    dt = Hs / n
    assert dt <= s.integrator.dt * (1 + 1e-12) and n >= 2
    times = res.outputs["receiver_times"]
    v = res.outputs["receiver_velocity"]
    assert v.shape == (n, 4, 3) and times.shape == (n,)
    offset = 0.5 * dt if kind == "explicit" else dt
    np.testing.assert_allclose(times, offset + dt * np.arange(n), rtol=0, atol=1e-15)
    assert times[-1] <= Hs + 1e-15
    # The mid-sleeper receiver's vertical velocity is the rigid surface's own.
    assert np.abs(v[-1, -1, 2]) > 0


def test_sample_every_thins_receiver_samples():
    s = SoilSolver()
    s.configure(model(receivers__sample_every=3, integrator__kind="hht", integrator__dt=2.5e-4), XT)
    s.initialize(0.0)
    counts = [s.step(k * H, H, force(k * H)).outputs["receiver_times"].size for k in range(3)]
    assert sum(counts) == 12 // 3 and counts == [1, 1, 2]


def test_order_of_an_exactly_linear_input_does_not_matter():
    outs = []
    for order in (1, 2):
        s = SoilSolver()
        s.configure(model(), XT)
        s.initialize(0.0)
        t, y = 0.0, None
        for k in range(4):
            a, b = 1e4 * k, 1e4 * (k + 1)
            samples = np.linspace(a, b, order + 1)[:, None] * np.array([[0.0, 1.0, 0.5]])
            y = s.step(t, H, {"ballast_force": InputSignal(t, H, samples)}).outputs
            t += H
        outs.append(y["ground_motion"])
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-12, atol=1e-20)


def test_reduced_matrices_for_a_monolithic_reference():
    system = SoilSystem(SoilParameters.from_mapping(model()))
    red = system.reduced_matrices()
    n = red.n
    assert red.M.shape == red.C.shape == red.K.shape == (n, n)
    assert abs(red.K - red.K.T).max() <= 1e-12 * abs(red.K).max()
    np.testing.assert_allclose(red.M.diagonal()[red.rigid_dofs], system.rigid_mass)
    assert np.all(red.M.diagonal() > 0)
    # u_full = T u_red ties every footprint node's u_z to its rigid DOF.
    u = np.zeros(n)
    u[red.rigid_dofs[1]] = 1.0
    full = (red.T @ u).reshape(3, -1)
    assert set(np.nonzero(full[2])[0]) == set(system.rigid.nodes_of(1).tolist())


def test_superlu_fallback_matches_pardiso():
    pytest.importorskip("pypardiso")
    outs = []
    for solver in ("pardiso", "superlu"):
        s = SoilSolver()
        s.configure(model(integrator__kind="hht", integrator__linear_solver=solver), XT)
        s.initialize(0.0)
        outs.append(run(s, 3)[-1]["ground_motion"])
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-9, atol=1e-18)


def test_surface_snapshots_for_paraview(tmp_path):
    meshio = pytest.importorskip("meshio")
    s = SoilSolver(snapshot_root=tmp_path)
    s.configure(model(snapshots__every=2, snapshots__directory="snaps"), XT)
    s.initialize(0.0)
    run(s, 4)
    out = tmp_path / "snaps"
    files = sorted(p.name for p in out.glob("*.vtu"))
    assert files == ["surface_000002.vtu", "surface_000004.vtu"]  # no volume unless asked
    m = meshio.read(out / "surface_000004.vtu")
    v = s.integrator.velocity()[:, -1].reshape(3, -1).T
    u = s.integrator.displacement()[:, -1].reshape(3, -1).T
    np.testing.assert_array_equal(m.point_data["velocity [m/s]"], v)
    np.testing.assert_array_equal(m.point_data["displacement [m]"], u)
    assert np.max(np.abs(u[:, 2])) > 0.0  # the load did move the surface
    np.testing.assert_allclose(m.points[:, 2], 0.0)
    # The collection is the whole time series, each file at its macro step's end.
    import xml.etree.ElementTree as ET

    sets = ET.parse(out / "surface.pvd").getroot().findall("./Collection/DataSet")
    H = 1e-3
    assert [d.get("file") for d in sets] == ["surface_000002.vtu", "surface_000004.vtu"]
    assert [float(d.get("timestep")) for d in sets] == pytest.approx([2 * H, 4 * H], rel=1e-9)
    assert not list(out.glob(".*.tmp"))  # written by rename: no leftovers


def test_volume_snapshots_hold_every_node_with_hexahedra(tmp_path):
    meshio = pytest.importorskip("meshio")
    s = SoilSolver(snapshot_root=tmp_path)
    s.configure(model(snapshots__every=3, snapshots__volume=True), XT)
    s.initialize(0.0)
    run(s, 3)
    out = tmp_path / "soil_snapshots"
    m = meshio.read(out / "volume_000003.vtu")
    mesh = s.system.mesh
    np.testing.assert_array_equal(m.points, mesh.coordinates())
    np.testing.assert_array_equal(m.point_data["velocity [m/s]"],
                                  s.integrator.velocity().reshape(3, -1).T)
    hexa = m.cells_dict["hexahedron"]
    assert hexa.shape == (mesh.n_elements, 8)
    # VTK's order: the bottom face counter-clockwise seen from above, then the top one;
    # every cell then has a positive volume (the signed volume of a box element).
    p = m.points[hexa]
    edges = p[:, [1, 3, 4]] - p[:, [0, 0, 0]]
    assert np.all(np.einsum("ij,ij->i", np.cross(edges[:, 0], edges[:, 1]), edges[:, 2]) > 0)
    assert "volume_000003.vtu" in (out / "volume.pvd").read_text()


@pytest.mark.parametrize("directory", ["/tmp/elsewhere", "../up", "a/../../b", "C:\\x", ""])
def test_a_peer_cannot_send_the_snapshots_outside_the_servers_root(tmp_path, directory):
    s = SoilSolver(snapshot_root=tmp_path)
    with pytest.raises(InvalidArgument) as info:
        s.configure(model(snapshots__every=1, snapshots__directory=directory), XT)
    assert info.value.field == "model.snapshots.directory"
    assert not any(tmp_path.parent.glob("elsewhere")) and not (tmp_path.parent / "up").exists()


def test_a_symbolic_link_out_of_the_root_is_refused(tmp_path):
    pytest.importorskip("meshio")
    root = tmp_path / "root"
    root.mkdir()
    (root / "link").symlink_to(tmp_path)
    s = SoilSolver(snapshot_root=root)
    with pytest.raises(InvalidArgument, match="leads outside"):
        s.configure(model(snapshots__every=1, snapshots__directory="link/x"), XT)


def test_explicit_and_hht_agree_with_stiffness_damping_and_dashpots():
    """beta = 0.0004 s (hard soil: xi ~ 0.9 at omega_max) and absorbing faces, a smooth
    force pulse (order-2 input, so no step excites the mesh's top modes): explicit
    (beta*K folded into K(u + beta v), dashpots averaged) against HHT with alpha = 0
    and a small step (trapezoidal, time error ~(omega dt)^2/12 < 0.1 % over the
    pulse's band). Same semi-discrete system, so they differ by time error only:
    measured 0.3 % of the peak (5.6 % without the damping); bound 2 %."""
    hist = {}
    cases = (
        ("explicit", 4e-4, {}),
        ("undamped", 0.0, {}),
        ("hht", 4e-4, {"integrator__alpha": 0.0, "integrator__dt": 5e-5}),
    )
    for name, beta, extra in cases:
        kind = "hht" if name == "hht" else "explicit"
        s = SoilSolver()
        s.configure(model(integrator__kind=kind, material={"E": 750e6, "beta": beta}, **extra), XT)
        s.initialize(0.0)
        qs = []
        for k in range(40):
            t = k * H
            taus = t + np.array([0.0, 0.5, 1.0]) * H  # order-2 samples: a smooth input
            f = 1e5 * np.sin(np.pi * np.minimum(taus / 0.02, 1.0)) ** 2
            samples = np.zeros((3, 3))
            samples[:, 1] = f
            res = s.step(t, H, {"ballast_force": InputSignal(t, H, samples)})
            qs.append(res.outputs["ground_motion"][:, 0])
        hist[name] = np.array(qs)
    peak = np.abs(hist["hht"]).max()
    diff = np.abs(hist["explicit"] - hist["hht"]).max() / peak
    effect = np.abs(hist["undamped"] - hist["hht"]).max() / peak
    print(
        f"explicit vs HHT (damped): max difference / peak {diff:.4f}; "
        f"without the damping {effect:.4f}"
    )
    assert diff < 0.02
    assert effect > 5 * diff  # the damping is visible, so the check can fail
