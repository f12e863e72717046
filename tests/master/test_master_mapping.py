"""Mappings between non-matching coupling points (railcosim.master.mappings).

For every registered mapping, on point sets denser, coarser, offset from and irregular
against the sleepers, in every direction a coupling exchanges data::

    lower -> upper  ground_motion   consistent    v_u = W v_l,    W from lower to upper
    upper -> lower  ballast_force   conservative  f_l = W^T f_u   (X-T: the same W)
    upper -> lower  sleeper_motion  consistent    v_l = W' v_u,   W' from upper to lower

* conservative: total force to round-off (every mapping), its moment to round-off
  (linear) or within max|f| times the largest distance to a nearest point (nearest), and
  the same power on both sides, f_u . (W v_l) = (W^T f_u) . v_l (every mapping);
* consistent: a constant field reproduced to round-off (every mapping), a linear one
  (linear); nearest's error on a linear field bounded by slope times the distance;
* refused at set-up, naming both sides and the point: a point beyond the other side's
  span (one within the tolerance is taken), sides that do not overlap, an empty side,
  points out of order.

Then the engine against scripted fakes (master_fakes): a lower that declares its own
points receives every input on its points (the samples built on the producer's, mapped),
the record and results file keep each side's own shapes, the iteration runs on the
producer's points, the energy monitor computes each side's power on its own points;
matching points declared are never mapped (the run is bit-identical); ``mapping =
"none"`` refuses mismatched points with the hint; an impossible mapping is refused at
validate, before any session.

Last, convergence (mapping_string): sleepers under a moving load on a string whose own
points get finer, coinciding with the sleepers or between them. The linear mapping is
then the Galerkin discretisation of point forces, so every run (the matching one at the
sleepers' spacing L included) approximates one continuum; measured against h = L/64,
the mid-sleeper velocity error per halving of h falls by 1.8-2.7 (linear; nearest
2.0-2.9) from 0.26 (matching, h = L) to 0.025-0.035 at h = L/8.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json

import h5py
import numpy as np
import pytest
from mapping_string import Sleepers, String
from master_fakes import DirectEndpoint, ScriptedSolver, value_at
from railcosim.master.config import ConfigError, CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.energy import EnergyMonitor
from railcosim.master.mappings import (
    MAPPINGS,
    NO_MAPPING,
    CouplingMap,
    Linear,
    MappingError,
    Nearest,
    Points,
)
from railcosim.master.results import ResultsWriter
from railcosim.protocol.errors import CapabilityMismatch, SetupError
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.solver import Interface
from test_master_schemes import expected_samples


def grid(n, spacing):
    """n points x_i = (i - (n-1)/2) spacing (the railway's coupling points)."""
    return (np.arange(n) - (n - 1) / 2.0) * spacing


SLEEPERS = grid(21, 0.6)  # x in [-6, 6] m
_rng = np.random.default_rng(7)
#: Lower point sets that cover the sleepers (X-T: the sleepers are interpolated at).
COVERING = {
    "twice as dense, coinciding": grid(41, 0.3),
    "twice as dense, offset": grid(42, 0.3),  # x = +-0.15, +-0.45, ... +-6.15
    "coarser, offset": grid(12, 1.2),  # +-0.6 ... +-6.6
    "irregular": np.sort(np.concatenate([[-6.4, 6.2], _rng.uniform(-6.0, 6.0, 30)])),
}
#: Lower point sets inside the sleepers' span (X-X: they are interpolated at too).
INSIDE = {
    "twice as dense, coinciding": grid(41, 0.3),
    "twice as dense, offset": grid(40, 0.3),  # +-0.15 ... +-5.85
    "irregular": np.sort(np.concatenate([[-6.0, 6.0], _rng.uniform(-6.0, 6.0, 25)])),
}
ROUND_OFF = 1e-13


def up(x=SLEEPERS):
    return Points(x, "server 'vehicle' (upper)")


def lo(x):
    return Points(x, "server 'soil' (lower)")


def nearest_distance(source, target):
    return float(np.max(np.min(np.abs(target[:, None] - source[None, :]), axis=1)))


# ---- the registry and the contract of every mapping ------------------------------------


def test_the_registry_names_its_classes():
    assert {"nearest": Nearest, "linear": Linear} == MAPPINGS
    for name, cls in MAPPINGS.items():
        assert name == cls.NAME
    assert NO_MAPPING not in MAPPINGS
    assert CosimConfig(t_end=1.0, H=0.5).mapping == "linear"
    for choice in (*MAPPINGS, NO_MAPPING):
        assert CosimConfig(t_end=1.0, H=0.5, mapping=choice).to_mapping()["mapping"] == choice
    with pytest.raises(ConfigError, match=r"config.mapping: 'rbf' is not one of"):
        CosimConfig(t_end=1.0, H=0.5, mapping="rbf")


@pytest.mark.parametrize("name", sorted(MAPPINGS))
@pytest.mark.parametrize("case", sorted(COVERING))
def test_ballast_force_onto_the_soil_keeps_total_force_moment_and_power(name, case):
    """upper -> lower, conservative: f_l = W^T f_u with W the ground motion's."""
    x_l = COVERING[case]
    m = MAPPINGS[name](lo(x_l), up())
    f_u = 1e4 * (1.0 + _rng.standard_normal(SLEEPERS.size))
    f_l = m.conservative(f_u)
    assert f_l.shape == x_l.shape
    total = np.sum(np.abs(f_u))
    assert abs(f_l.sum() - f_u.sum()) <= ROUND_OFF * total
    moment_u, moment_l = SLEEPERS @ f_u, x_l @ f_l
    if name == "linear":
        assert abs(moment_l - moment_u) <= ROUND_OFF * total * 6.6
    else:  # each force moved whole to its nearest soil point
        bound = nearest_distance(x_l, SLEEPERS) * total
        assert abs(moment_l - moment_u) <= bound * (1 + 1e-12)
    v_l = _rng.standard_normal(x_l.size)  # any ground velocity: the power is the same
    p_u, p_l = f_u @ m.consistent(v_l), f_l @ v_l
    assert abs(p_u - p_l) <= ROUND_OFF * np.abs(f_u) @ np.abs(m.consistent(np.abs(v_l)))


@pytest.mark.parametrize("name", sorted(MAPPINGS))
@pytest.mark.parametrize(("direction", "case"),
                         [("lower->upper", c) for c in sorted(COVERING)]
                         + [("upper->lower", c) for c in sorted(INSIDE)])
def test_motions_are_mapped_consistently(name, direction, case):
    """ground_motion lower -> upper and sleeper_motion upper -> lower: constant and
    (linear mapping) linear fields reproduced, both components of [q, dq/dt]."""
    if direction == "lower->upper":
        source, target = COVERING[case], SLEEPERS
        m = MAPPINGS[name](lo(source), up())
    else:
        source, target = INSIDE[case], SLEEPERS
        source, target = target, source
        m = MAPPINGS[name](up(), lo(target))
    assert m.matrix.shape == (target.size, source.size)
    assert np.allclose(m.matrix.sum(axis=1), 1.0, rtol=0.0, atol=1e-15)
    const = np.column_stack([np.full(source.size, -3.7e-4), np.full(source.size, 2.1e-2)])
    np.testing.assert_allclose(m.consistent(const), const[:1].repeat(target.size, 0),
                               rtol=1e-15, atol=0.0)
    a, b = 1e-4, np.array([2e-5, -3e-3])  # q = a + b0 x, dq/dt = b1 x
    field = np.column_stack([a + b[0] * source, b[1] * source])
    want = np.column_stack([a + b[0] * target, b[1] * target])
    err = np.max(np.abs(m.consistent(field) - want), axis=0)
    if name == "linear":
        assert np.all(err <= ROUND_OFF * np.abs(want).max(axis=0))
    else:
        assert np.all(err <= np.abs(b) * nearest_distance(source, target) * (1 + 1e-12))


@pytest.mark.parametrize("name", sorted(MAPPINGS))
@pytest.mark.parametrize("coupling", sorted(COUPLING_TYPES))
def test_the_coupling_map_carries_every_link_on_its_samples(name, coupling):
    """Input samples (order+1, n, ...) of every link, mapped sample by sample; in X-T
    the force's W is the ground motion's (one W for both links)."""
    ct = COUPLING_TYPES[coupling]()
    x_l = INSIDE["irregular"]  # the sleepers' span: each side within the other's
    cmap = CouplingMap(MAPPINGS[name], ct.LINKS, {"upper": up(), "lower": lo(x_l)})
    n = {"upper": SLEEPERS.size, "lower": x_l.size}
    for link in ct.LINKS:
        samples = np.stack([value_at(link.source, link.variable, 0.1 * j, n[link.source])
                            for j in range(3)])
        got = cmap.apply(link.source, link.variable, samples, axis=1)
        assert got.shape == (3, n[link.target], *samples.shape[2:])
        assert got.flags.c_contiguous and got.dtype == np.float64
        for j in range(3):
            np.testing.assert_allclose(
                got[j], cmap.apply(link.source, link.variable, samples[j]), rtol=1e-15)
    m_force = cmap._ops.get(("upper", "ballast_force"))
    if m_force is not None:
        assert m_force[0] is cmap._ops[("lower", "ground_motion")][0]
    assert cmap.describe()["points"] == n


# ---- refusals -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(MAPPINGS))
def test_a_point_beyond_the_other_side_is_refused_naming_both_sides_and_the_point(name):
    short = grid(41, 0.3)[:-1]  # the soil stops at 5.7 m, the last sleeper is at 6 m
    with pytest.raises(MappingError) as info:
        MAPPINGS[name](lo(short), up())
    msg = str(info.value)
    for text in ("point 20 of server 'vehicle' (upper)", "x = 6 m", "server 'soil' (lower)",
                 "[-6, 5.7] m", "beyond the other side's interface"):
        assert text in msg, msg
    assert isinstance(info.value, CapabilityMismatch) and isinstance(info.value, SetupError)
    # Within the tolerance (1e-6 relative): taken, at the end point's value.
    near = grid(41, 0.3)
    near[-1] -= 1e-9
    m = MAPPINGS[name](lo(near), up())
    v = np.arange(near.size, dtype=float)
    assert m.consistent(v)[-1] == pytest.approx(v[-1], abs=1e-6)


@pytest.mark.parametrize("name", sorted(MAPPINGS))
@pytest.mark.parametrize(
    ("lower", "text"),
    [
        (SLEEPERS + 100.0, "do not overlap"),
        (np.array([]), "server 'soil' (lower) declares no coupling point"),
        (grid(41, 0.3)[::-1], "point 1 of server 'soil' (lower) at x = 5.7 m does not follow"),
        (np.r_[grid(41, 0.3)[:5], grid(41, 0.3)[4:]], "must be in increasing x"),
        (np.r_[grid(41, 0.3)[:-1], np.nan], "point 40 of server 'soil' (lower) is at x = nan"),
    ],
)
def test_impossible_mappings_are_refused(name, lower, text):
    with pytest.raises(MappingError) as info:
        MAPPINGS[name](lo(lower), up())
    assert text in str(info.value), str(info.value)
    with pytest.raises(MappingError):
        MAPPINGS[name](up(), lo(lower))


# ---- the engine -------------------------------------------------------------------------

X_UP = grid(5, 0.6)  # the scripted upper's points, x in [-1.2, 1.2] m
#: The scripted lower's own: twice as dense, over the same span (X-X interpolates both ways).
X_LO = np.array([-1.2, -0.95, -0.7, -0.4, -0.15, 0.1, 0.45, 0.75, 1.0, 1.2])


def sim(coupling="x-t", scheme="gauss-seidel", order=1, *, lower_points=X_LO, declare=True,
        mapping="linear", results=None, **cfg):
    solvers = {"upper": ScriptedSolver(n_points=X_UP.size, positions=X_UP),
               "lower": ScriptedSolver(n_points=len(lower_points), positions=lower_points,
                                       declare=declare)}
    eps = {"upper": DirectEndpoint("vehicle", solvers["upper"]),
           "lower": DirectEndpoint("soil", solvers["lower"])}
    config = CosimConfig(t_end=0.6, H=0.1, coupling=coupling, scheme=scheme, order=order,
                         startup="reduced", mapping=mapping, **cfg)
    return Cosimulation(config, eps, progress=False, results=results), solvers


@pytest.mark.parametrize("scheme", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("coupling", sorted(COUPLING_TYPES))
@pytest.mark.parametrize("order", [0, 2])
@pytest.mark.parametrize("name", sorted(MAPPINGS))
def test_a_lower_with_its_own_points_receives_its_inputs_on_them(scheme, coupling, order,
                                                                  name):
    s, solvers = sim(coupling, scheme, order, mapping=name)
    res = s.run()
    ct = COUPLING_TYPES[coupling]()
    cmap = s.mapping
    assert cmap is not None and cmap.kind is MAPPINGS[name]
    n = {"upper": X_UP.size, "lower": X_LO.size}
    assert {r: p.n for r, p in cmap.points.items()} == n
    for role, solver in solvers.items():
        src = "lower" if role == "upper" else "upper"
        for step, (_, _, got) in enumerate(solver.received):
            second = scheme == "gauss-seidel" and role == "lower"
            for var in ct.inputs(role):
                built = expected_samples(src, var, step, 0.1, order, n[src], second)
                want = cmap.apply(src, var, built, axis=1)
                assert got[var].shape[1] == n[role]
                np.testing.assert_allclose(got[var], want, rtol=1e-12, atol=1e-12)
                np.testing.assert_array_equal(res.record.steps[step].inputs[role][var],
                                              got[var])
    for role in n:  # outputs on each side's own points
        for var in ct.outputs(role):
            assert res.record.output(role, var).shape[1] == n[role]


def test_matching_points_declared_are_not_mapped_and_the_run_is_bit_identical():
    plain, _ = sim(lower_points=X_UP, declare=False)
    declared, _ = sim(lower_points=X_UP + 1e-9, declare=True)  # within the point tolerance
    a, b = plain.run(), declared.run()
    assert declared.mapping is None
    for sa, sb in zip(a.record.steps, b.record.steps, strict=True):
        for role in ("upper", "lower"):
            for var, arr in sa.inputs[role].items():
                assert arr.tobytes() == sb.inputs[role][var].tobytes()
            for var, arr in sa.outputs[role].items():
                assert arr.tobytes() == sb.outputs[role][var].tobytes()
    assert a.record.monitor("residual").tobytes() == b.record.monitor("residual").tobytes()


def test_without_a_mapping_mismatched_points_are_refused_with_the_hint():
    with pytest.raises(CapabilityMismatch) as info:
        sim(mapping=NO_MAPPING)[0].setup()
    msg = str(info.value)
    assert "'vehicle'" in msg and "'soil'" in msg and "5 coupling points" in msg
    assert "config.mapping is 'none': choose one of ['linear', 'nearest']" in msg
    # Same count, other positions: the position check, with the hint.
    with pytest.raises(CapabilityMismatch, match=r"positions differ.*choose one of"):
        sim(mapping=NO_MAPPING, lower_points=X_UP + 0.1)[0].setup()


def test_a_lower_that_declares_no_points_of_its_own_is_never_mapped():
    with pytest.raises(CapabilityMismatch, match=r"5 coupling points but .*'soil'.* has 10$"):
        sim(declare=False)[0].setup()


def test_an_upper_without_positions_cannot_be_mapped_onto():
    s, solvers = sim()
    solvers["upper"].positions = None
    with pytest.raises(CapabilityMismatch, match=r"declares 10 coupling points of its own, "
                                                 r"but server 'vehicle'.* gives no positions"):
        s.setup()
    # As many points: nothing to compare, the count check passes as it always did.
    s, solvers = sim(lower_points=X_UP)
    solvers["upper"].positions = None
    s.setup()
    assert s.mapping is None


def test_an_impossible_mapping_is_refused_at_configure_naming_both_sides():
    with pytest.raises(MappingError) as info:
        sim(lower_points=grid(8, 0.3))[0].setup()  # +-1.05 m; the sleepers reach +-1.2 m
    msg = str(info.value)
    assert info.value.op == "configure"
    assert "point 0 of server 'vehicle'" in msg and "(upper) at x = -1.2 m" in msg
    assert "server 'soil'" in msg and "[-1.05, 1.05] m" in msg


class Validating(ScriptedSolver):
    """A scripted solver that validates (protocol 1.2): answers what configure would."""

    def _validate_impl(self, model, coupling):
        return ScriptedSolver._configure_impl(self, model, coupling)


def test_an_impossible_mapping_is_refused_at_validate_before_any_session():
    solvers = {"upper": Validating(n_points=5, positions=X_UP),
               "lower": Validating(n_points=8, positions=grid(8, 0.3), declare=True)}
    eps = {r: LocalEndpoint(s, "vehicle" if r == "upper" else "soil")
           for r, s in solvers.items()}
    s = Cosimulation(CosimConfig(t_end=0.2, H=0.1), eps, progress=False)
    with pytest.raises(MappingError) as info:
        s.setup()
    assert info.value.op == "validate"
    assert all(solver.config is None for solver in solvers.values())  # nobody configured


def test_a_declared_interface_that_disagrees_with_n_points_is_a_protocol_violation():
    s, solvers = sim()
    lower = solvers["lower"]
    original = lower._configure_impl

    def wrong(model, coupling):
        res = original(model, coupling)
        iface = Interface(res.interface.coordinates[:-1])
        return dataclasses.replace(res, interface=iface)

    lower._configure_impl = wrong
    with pytest.raises(SetupError, match=r"configure reply: interface declares 9 point"):
        s.setup()


def test_the_iteration_runs_on_the_producer_s_points():
    s, _ = sim(scheme="jacobi", iteration={"acceleration": "iqn-ils", "max_iterations": 5})
    res = s.run()
    assert res.record.n_done == 6
    for step in res.record.steps:  # converged, on the producer's points
        assert 2 <= step.passes <= 5 and step.coupling_residual <= 1e-8


def test_each_side_s_power_is_its_own_force_times_its_own_velocity():
    """The energy monitor on a mapped run: upper P = f_u . (W v_l as received), lower
    P = (W^T f_u as received) . v_l, each from that side's arrays only."""
    s, _ = sim(order=1)
    res = s.run()
    for step in res.record.steps:
        f_u = step.outputs["upper"]["ballast_force"]
        v_received = step.inputs["upper"]["ground_motion"][-1, :, 1]
        f_received = step.inputs["lower"]["ballast_force"][-1]
        v_l = step.outputs["lower"]["ground_motion"][:, 1]
        assert step.monitor["power_upper"] == pytest.approx(f_u @ v_received, rel=1e-14)
        assert step.monitor["power_lower"] == pytest.approx(f_received @ v_l, rel=1e-14)


@pytest.mark.parametrize("name", sorted(MAPPINGS))
def test_the_mapping_adds_no_interface_energy(name):
    """Each side seeing the other's exact outputs, mapped (v_u = W v_l, f_l = W^T f_u):
    the residual is zero to round-off, as for matching points."""
    ct = COUPLING_TYPES["x-t"]()
    cmap = CouplingMap(MAPPINGS[name], ct.LINKS, {"upper": up(), "lower": lo(COVERING[
        "twice as dense, offset"])})
    monitor = EnergyMonitor(ct)
    n_u, n_l = SLEEPERS.size, COVERING["twice as dense, offset"].size
    outs = []
    for t in (0.0, 0.1, 0.2):
        # a motion that the polynomial through two outputs and the monitor's Hermite
        # reconstruction of the lower's own motion agree on (linear in t)
        rate = np.cos(2.0 * np.arange(n_l))
        gm = np.column_stack([np.sin(np.arange(n_l)) + t * rate, rate])
        outs.append({"upper": {"ballast_force": 1e4 * np.cos(t + np.arange(n_u))},
                     "lower": {"ground_motion": gm}})
    work = 0.0
    for a, b in itertools.pairwise(outs):
        inputs = {"upper": {"ground_motion": np.stack([
                      cmap.apply("lower", "ground_motion", o["lower"]["ground_motion"])
                      for o in (a, b)])},
                  "lower": {"ballast_force": np.stack([
                      cmap.apply("upper", "ballast_force", o["upper"]["ballast_force"])
                      for o in (a, b)])}}
        rec = monitor.update(0.0, 0.1, inputs, a, b)
        work += abs(rec["power_upper"])
    assert abs(monitor.residual) <= 1e-13 * work


def test_the_results_file_keeps_each_side_s_shapes_and_the_mapping(tmp_path):
    path = tmp_path / "mapped.h5"
    s, _ = sim(results=ResultsWriter(path))
    s.run()
    with h5py.File(path, "r") as f:
        summary = json.loads(f.attrs["summary"])
        assert summary["mapping"] == {"kind": "linear", "points": {"upper": 5, "lower": 10},
                                      "conservative": ["ballast_force"],
                                      "consistent": ["ground_motion"]}
        assert f["outputs/lower/ground_motion"].shape[1:] == (10, 2)
        assert f["inputs/lower/ballast_force"].shape[1:] == (2, 10)
        assert f["inputs/upper/ground_motion"].shape[1:] == (2, 5, 2)
        assert f["outputs/upper/ballast_force"].shape[1:] == (5,)


# ---- convergence: a lower whose own points refine ----------------------------------------


@functools.cache
def string_run(h: float, offset: bool, mapping: str) -> tuple[np.ndarray, bool]:
    """Mid-sleeper velocity q_5'(t) of sleepers (L = 0.6 m) on a string of element h
    (mapping_string), Gauss-Seidel X-T with the paper's ZOH (order 1 is unstable on the
    finest strings, as explicit X-T is on a light lower side), and whether it was mapped."""
    eps = {"upper": LocalEndpoint(Sleepers(), "sleepers"),
           "lower": LocalEndpoint(String(), "string")}
    cfg = CosimConfig(t_end=0.4, H=1e-3, coupling="x-t", scheme="gauss-seidel", order=0,
                      mapping=mapping, models={"upper": {}, "lower": {
                          "h": h, "coupled": 3.0 + (h if offset else 0.0), "offset": offset}})
    s = Cosimulation(cfg, eps, progress=False)
    res = s.run()
    return res.record.output("upper", "sleeper_motion")[:, 5, 1], s.mapping is not None


@pytest.mark.parametrize("name", sorted(MAPPINGS))
def test_mapped_runs_converge_as_the_lower_s_points_refine(name):
    ref, mapped = string_run(0.6 / 64, False, "linear")
    assert mapped

    def error(h, offset):
        v, was_mapped = string_run(h, offset, name)
        assert was_mapped == (h != 0.6 or offset)  # the matching run is not mapped
        return float(np.max(np.abs(v - ref)) / np.max(np.abs(ref)))

    matching = error(0.6, False)
    assert 0.2 < matching < 0.3  # the coarsest member of the family (measured 0.257)
    for offset in (False, True):
        errs = [error(0.6 / 2 ** j, offset) for j in (1, 2, 3)]
        assert errs[0] < matching
        for coarse, fine in itertools.pairwise(errs):
            assert fine < coarse / 1.6, (offset, errs)
        assert errs[-1] < 0.04, (offset, errs)  # measured 0.025 (coinciding), 0.035 (offset)
