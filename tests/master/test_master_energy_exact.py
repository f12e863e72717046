"""The interface energy residual is the energy the coupling created: checked against the
subsystems' own energies, computed here from their states, independently of the monitor.

R = W_upper - W_lower (railcosim.master.energy): the work of the interface on each side,
on the motion that side uses, the jumps of a held (or extrapolated) displacement at the
step starts included. For undamped subsystems nothing else changes the total energy E,
so R(t_n) must be E(t_n) - E(t0).

* Two-mass oscillator (oscillator_server: exact matrix-exponential integration, so E of
  each mass is exact at every macro-step end). E = m1 v1^2/2 + k1 x1^2/2 + kc (x2_in -
  x1)^2/2 + m2 v2^2/2 + k2 x2^2/2, with x2_in the ground displacement mass 1 held at that
  time (the coupling spring is the upper's; in X-X the lower's copy is not counted twice).
  Zeroth-order hold: the monitor is exact, so R = E - E0 to rounding, asserted to 1e-12
  E0 (measured <= 2e-14 E0; 200 to 1000 step sums of works of order E0 = 1e4 J), for
  Jacobi and Gauss-Seidel, X-T and X-X, with and without coupling iteration. Orders 1
  and 2: inside a step each side's own motion is the cubic Hermite interpolant of its
  end values, so R - (E - E0) is O(H^4) per unit time: slope >= 3.7 over H = 4, 2, 1 ms
  (measured 3.9-4.0) and at most 1e-3 of max |E - E0| at 1 ms (measured 8e-7 to 3e-5).
* Vehicle + soil (vehicle_server and soil_server in-process through LocalEndpoint): the
  track of 2 + 5 + 2 sleepers, every damper off (railpads, ballast), no gravity and a
  moving force of zero (so no load works), released at t0 from its static deflection
  under gravity onto a soil box at rest (0.6 m elements, fixed boundary, beta = 0, HHT
  with alpha = 0: the trapezoidal rule, which conserves the energy of a linear undamped
  system exactly). Vehicle energy v.M.v/2 + q.K.q/2 - q.(G q_g) + k_b |q_g|^2/2 (K holds
  the ballast on the coupling sleepers, G = ground_k the ground's load on them, q_g the
  ground displacement the vehicle held); soil u.K.u/2 + v.M.v/2 of its reduced system.
  Gauss-Seidel X-T at H = 1, 0.5, 0.25 ms and orders 0, 1, 2 (and Jacobi X-X at ZOH):
  max_t |R - (E - E0)| <= 5 % of max_t |E - E0|. What is left besides the Hermite error
  (2.7e-4 E0 at H = 1 ms, order 2): the soil's trapezoidal microstep treats each jump of
  its held input as a ramp over its first microstep (its acceleration is the previous
  step's), an O(dt) error of the soil's own, 6e-4 E0 at dt = 6.25 us whatever H (halved
  by halving dt; measured). That is the measured 0.4 to 2.1 % of max |E - E0|: the 5 %
  bound has a margin of 2.4 and fails for the old monitor, whose ZOH residual had the
  wrong sign (-0.04 % of E0 where E rises by +1.3 %).
"""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest
from railcosim.master.config import CosimConfig
from railcosim.master.config_error import ConfigError
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.energy import EnergyMonitor, initial_inputs
from railcosim.master.schemes import SCHEMES
from railcosim.master.stability import AlarmCriteria, InstabilityAlarm, coupling_series
from railcosim.master.world import World
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.solver import COUPLING_ROLES
from railcosim.railway.results_reader import read_results
from railcosim.railway.run_report import RunReport
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.solver import VehicleSolver
from railcosim.vehicle_server.statics import static_equilibrium

# ---- the two-mass oscillator ------------------------------------------------------------------


def oscillator_run(scheme, coupling, order, H, *, model=None, t_end=0.2, iteration=None,
                   alarm=None):
    model = dict(model or {})
    cfg = CosimConfig(t_end=t_end, H=H, coupling=coupling, scheme=scheme, order=order,
                      models={"upper": model, "lower": model}, iteration=iteration)
    eps = {"upper": LocalEndpoint(OscillatorSolver(), "mass-1"),
           "lower": LocalEndpoint(OscillatorSolver(), "mass-2")}
    return Cosimulation(cfg, eps, progress=False, alarm=alarm).run()


def oscillator_energy(res, model=None) -> np.ndarray:
    """E at t0 and at every macro-step end, from the exchanged states (module doc)."""
    p = OscillatorParams.from_mapping(dict(model or {}))
    rec = res.record
    x1, v1 = rec.output("upper", "sleeper_motion")[:, 0].T
    x2, v2 = rec.output("lower", "ground_motion")[:, 0].T
    held = np.concatenate([[p.x0[1]], rec.input("upper", "ground_motion")[:, -1, 0, 0]])
    return (0.5 * p.m1 * v1**2 + 0.5 * p.k1 * x1**2 + 0.5 * p.kc * (held - x1) ** 2
            + 0.5 * p.m2 * v2**2 + 0.5 * p.k2 * x2**2)


def mismatch(res, E) -> float:
    """max_t |R - (E - E0)|."""
    return float(np.max(np.abs(res.record.monitor("residual") - (E[1:] - E[0]))))


CASES = [(s, c) for s in sorted(SCHEMES) for c in sorted(COUPLING_TYPES)]


@pytest.mark.parametrize(("scheme", "coupling"), CASES)
@pytest.mark.parametrize("iteration", [None, "iqn-ils"])
def test_zero_order_hold_residual_is_the_energy_change_to_rounding(scheme, coupling, iteration):
    it = None if iteration is None else {"acceleration": iteration, "tolerance": 1e-12}
    for H in (4e-3, 2e-3, 1e-3):
        res = oscillator_run(scheme, coupling, 0, H, iteration=it)
        E = oscillator_energy(res)
        assert np.max(np.abs(E - E[0])) > 1e-3 * E[0]  # a hold does create or destroy energy
        assert mismatch(res, E) <= 1e-12 * E[0], (H, mismatch(res, E) / E[0])


@pytest.mark.parametrize(("scheme", "coupling"), CASES)
@pytest.mark.parametrize("order", [1, 2])
def test_higher_order_residual_is_the_energy_change_to_the_hermite_error(
        scheme, coupling, order):
    HS = (4e-3, 2e-3, 1e-3)
    errs, scale = [], 0.0
    for H in HS:
        res = oscillator_run(scheme, coupling, order, H)
        E = oscillator_energy(res)
        errs.append(mismatch(res, E))
        scale = float(np.max(np.abs(E - E[0])))
    slope = np.polyfit(np.log(HS), np.log(errs), 1)[0]
    assert slope >= 3.7, (slope, errs)
    assert errs[-1] <= 1e-3 * scale, (errs[-1], scale)


def test_well_resolved_run_reports_a_near_zero_residual():
    # Gauss-Seidel X-T, order 2, H = 1 ms: |E - E0| stays below 1.4e-5 E0 (measured; the
    # hold at the same H: 1e-2 E0); the residual says the same, to its O(H^4) error.
    res = oscillator_run("gauss-seidel", "x-t", 2, 1e-3)
    E = oscillator_energy(res)
    R = res.record.monitor("residual")
    assert np.max(np.abs(R)) < 3e-5 * E[0]
    assert mismatch(res, E) < 1e-3 * np.max(np.abs(E - E[0]))


# ---- vehicle + soil -------------------------------------------------------------------------

VEHICLE = {"sleeper": {"n_start": 2, "n_coupling": 5, "n_end": 2},
           "railpad": {"d": 0.0}, "ballast": {"d": 0.0}, "gravity": 0.0,
           "contact": {"model": "moving_force"}, "wheelset": {"speed": 1e-6, "x0": 0.0}}
SOIL = {"material": {"E": 1.0e8, "nu": 0.3, "rho": 1800.0, "beta": 0.0},
        "mesh": {"element_size": 0.6, "margin_x": 1.2, "half_width": 2.4, "depth": 2.4,
                 "boundary": "fixed"},
        "footprint": {"length_x": 0.3, "width_y": 1.3},
        "receivers": {"distances": [0.0], "x": 0.0},
        "integrator": {"kind": "hht", "alpha": 0.0, "dt": 6.25e-6, "linear_solver": "superlu",
                       "max_microsteps": 1000}}
T_END = 0.03


class ReleasedTrack(VehicleSolver):
    """The vehicle server's solver, started from the static deflection ``q0`` instead of
    its own (zero-load) equilibrium; records its energy at every step end."""

    def __init__(self, q0: np.ndarray):
        super().__init__()
        self.q0 = q0
        self.energy: dict[int, float] = {}

    def _initialize_impl(self, t0):
        super()._initialize_impl(t0)
        model = self._model()
        self._integrator().set_state(self.q0, None, level=model.params.integrator.min_halvings)
        n = len(model.dofs.coupling)
        self.energy = {0: self._energy(np.zeros(n))}
        return self._outputs(t0, np.zeros((n, 2)), 0.0, lost=False)

    def _energy(self, q_g: np.ndarray) -> float:
        m = self._model()
        q, v, _ = self.state_vectors
        k_b = m.params.ballast.k
        return float(0.5 * v @ (m.M @ v) + 0.5 * q @ (m.K @ q) - q @ (m.ground_k @ q_g)
                     + 0.5 * k_b * q_g @ q_g)

    def _step_impl(self, t, H, inputs):
        out = super()._step_impl(t, H, inputs)
        held = inputs["ground_motion"].evaluate(t + H)[:, 0]
        self.energy[round((t + H) / H)] = self._energy(held)
        return out


class RecordedSoil(SoilSolver):
    """The soil server's solver (HHT); records u.K.u/2 + v.M.v/2 at every step end (in X-X
    without its ballast copy, whose energy is the vehicle's element's)."""

    energy: dict[int, float]

    def _initialize_impl(self, t0):
        out = super()._initialize_impl(t0)
        self.energy = {0: 0.0}
        return out

    def _step_impl(self, t, H, inputs):
        out = super()._step_impl(t, H, inputs)
        i = self.integrator
        self.energy[round((t + H) / H)] = float(0.5 * i.v @ (i.m * i.v) + 0.5 * i.u @ (i.K @ i.u))
        return out


@pytest.fixture(scope="module")
def deflection() -> np.ndarray:
    loaded = VehicleModel.from_mapping({**VEHICLE, "gravity": 9.81, "contact": {"model": "hertz"}})
    return static_equilibrium(loaded).q


def vehicle_soil(deflection, scheme, coupling, order, H):
    vehicle, soil = ReleasedTrack(deflection), RecordedSoil()
    cfg = CosimConfig(t_end=T_END, H=H, coupling=coupling, scheme=scheme, order=order,
                      models={"upper": VEHICLE, "lower": SOIL})
    eps = {"upper": LocalEndpoint(vehicle, "vehicle"), "lower": LocalEndpoint(soil, "soil")}
    res = Cosimulation(cfg, eps, progress=False).run()
    n = res.record.n_done
    assert n == round(T_END / H)
    E = np.array([vehicle.energy[i] + soil.energy[i] for i in range(n + 1)])
    return res, E


@pytest.mark.parametrize("order", [0, 1, 2])
@pytest.mark.parametrize("H", [1e-3, 5e-4, 2.5e-4])
def test_vehicle_soil_residual_is_the_energy_change(deflection, H, order):
    res, E = vehicle_soil(deflection, "gauss-seidel", "x-t", order, H)
    change = E - E[0]
    scale = float(np.max(np.abs(change)))
    assert scale > 1e-3 * E[0]  # the coupling did create or destroy energy
    assert mismatch(res, E) <= 0.05 * scale, (mismatch(res, E) / scale, E[0])
    if order == 0:
        # the hold creates energy (measured +4.8, +2.5, +1.3 % of E0), and R says so
        R = res.record.monitor("residual")
        assert change[-1] > 0.005 * E[0] and R[-1] > 0.9 * change[-1]


def test_vehicle_soil_jacobi_xx_hold_residual_is_the_energy_change(deflection):
    res, E = vehicle_soil(deflection, "jacobi", "x-x", 0, 5e-4)
    scale = float(np.max(np.abs(E - E[0])))
    assert scale > 1e-3 * E[0]
    assert mismatch(res, E) <= 0.05 * scale, mismatch(res, E) / scale


# ---- the instability alarm's energy criterion at order 0 -----------------------------------


def test_alarm_energy_criterion_trips_on_a_hold_that_creates_energy():
    """Undamped oscillator, Jacobi X-T, ZOH, H = 20 ms: the co-simulation map's spectral
    radius is 1.026 (tests/study/test_study_stability.py builds it), a growth of 1.28 1/s:
    x13 over the 2 s window, below the growth test's factor 100 in the whole 6 s. The
    coupling has created the energy it exchanged (measured R = 1.006 x exchanged at the
    first window's end): the energy criterion (R > 0.5 x exchanged) says unstable there,
    and R is the oscillator's own energy change."""
    criteria = AlarmCriteria(window=2.0)
    res = oscillator_run("jacobi", "x-t", 0, 0.02, t_end=6.0, alarm=InstabilityAlarm(criteria))
    v = res.verdict
    assert not v.stable and v.reason == "energy", v.describe()
    assert v.t_detected == pytest.approx(2.0)
    assert v.evidence["energy_ratio"] > 0.9
    E = oscillator_energy(res)
    assert v.evidence["energy_residual"] == pytest.approx(E[-1] - E[0], rel=1e-9)
    # the coupling variables alone do not show it yet
    blind = InstabilityAlarm(criteria)
    blind.update(res.record.times[0], coupling_series(res.record.initial))
    for step in res.record.steps:
        assert blind.update(step.t_next, coupling_series(step.outputs)).stable


def test_alarm_energy_criterion_leaves_a_stable_hold_alone():
    """Damped (d1 = d2 = 5 N s/m, kc = 1000 N/m) Gauss-Seidel X-T, ZOH, H = 10 ms:
    spectral radius 0.993, stable; the hold creates energy the dampers take (measured R =
    0.24 x exchanged after the first window): stable to the end."""
    model = {"kc": 1000.0, "d1": 5.0, "d2": 5.0}
    res = oscillator_run("gauss-seidel", "x-t", 0, 0.01, model=model, t_end=6.0,
                         alarm=InstabilityAlarm(AlarmCriteria(window=2.0)))
    assert res.verdict.stable and res.record.n_done == 600, res.verdict.describe()
    R = res.record.monitor("residual")
    assert R[-1] > 0.0  # the hold did create energy


# ---- the run's summary ------------------------------------------------------------------------


def test_summary_reports_the_energy_created_as_a_fraction_of_the_exchanged(tmp_path):
    path = tmp_path / "osc.h5"
    world = World(t_end=0.2, macro_step=2e-3, coupling="x-t", scheme="jacobi", order=0)
    world.add("upper", OscillatorSolver(), model={}).add("lower", OscillatorSolver(), model={})
    world.run(results=path)
    with h5py.File(path, "r") as f:
        summary = json.loads(f.attrs["summary"])
        W = f["monitor/work_lower"][()]
        R = f["monitor/residual"][()]
    exchanged = float(np.sum(np.abs(np.diff(np.concatenate([[0.0], W])))))
    assert summary["energy_exchanged"] == pytest.approx(exchanged, rel=1e-12)
    assert summary["energy_created_fraction"] == pytest.approx(R[-1] / exchanged, rel=1e-12)
    assert summary["energy_created_fraction"] > 0.0  # Jacobi X-T's hold creates energy here
    report = RunReport.of(read_results(path))
    assert report.energy_created_fraction == summary["energy_created_fraction"]
    text = report.format()
    line = next(s for s in text.splitlines() if "energy created by the coupling" in s)
    assert f"{100 * summary['energy_created_fraction']:+.3g} %" in line
    assert f"{summary['energy_exchanged']:.4g} J" in line


# ---- the monitor itself -----------------------------------------------------------------------


def test_power_terms_name_what_each_role_has():
    for name, cls in COUPLING_TYPES.items():
        ct = cls()
        for role in COUPLING_ROLES:
            term = ct.POWER[role]
            for var, where in (term.element or ()):
                assert var in (ct.inputs(role) if where == "input" else ct.outputs(role)), name
            if term.element is not None:
                assert term.velocity in term.element  # the force works on one of its ends


def test_a_held_displacement_jump_does_the_spring_s_work():
    """Upper (X-T), one point, k = 100 N/m: the held ground displacement jumps from 0.1 to
    0.3 m while the sleeper is at 0.05 m; the spring force goes from 5 to 25 N, so the
    jump does (5 + 25) / 2 * 0.2 = 3 J on the upper; nothing moves inside the step."""
    ct = COUPLING_TYPES["x-t"]()
    mon = EnergyMonitor(ct, {"upper": {"stiffness": 100.0, "damping": 0.0}},
                        {"upper": {"ground_motion": np.array([[0.1, 0.0]])},
                         "lower": {"ballast_force": np.zeros(1)}})
    still = {"upper": {"ballast_force": np.array([5.0]), "sleeper_motion": np.array([[0.05, 0]])},
             "lower": {"ground_motion": np.array([[0.3, 0.0]])}}
    inputs = {"upper": {"ground_motion": np.array([[[0.3, 0.0]]])},
              "lower": {"ballast_force": np.array([[25.0]])}}
    rec = mon.update(0.0, 1e-3, inputs, still, still)
    assert rec["work_upper"] == pytest.approx(3.0, rel=1e-15)
    assert mon.jump_work["upper"] == pytest.approx(3.0, rel=1e-15)
    assert rec["work_lower"] == 0.0  # the lower did not move under its 25 N
    assert rec["residual"] == pytest.approx(3.0, rel=1e-15)


def test_state_dict_resumes_the_monitor_exactly():
    res = oscillator_run("jacobi", "x-t", 0, 2e-3)
    steps, initial = res.record.steps, res.record.initial
    elements = {"upper": {"stiffness": 100.0, "damping": 0.0}}
    start = initial_inputs(COUPLING_TYPES["x-t"](), initial)

    def feed(mon, part, prev):
        for s in part:
            mon.update(s.t, s.H, s.inputs, prev, s.outputs)
            prev = s.outputs
        return prev

    whole = EnergyMonitor(COUPLING_TYPES["x-t"](), elements, start)
    feed(whole, steps, initial)
    first = EnergyMonitor(COUPLING_TYPES["x-t"](), elements, start)
    prev = feed(first, steps[:37], initial)
    state = json.loads(json.dumps(first.state_dict(), default=lambda a: a.tolist()))
    second = EnergyMonitor(COUPLING_TYPES["x-t"](), elements)
    second.load_state_dict(state)
    feed(second, steps[37:], prev)
    assert second.residual == whole.residual and second.exchanged == whole.exchanged
    assert whole.residual == pytest.approx(res.record.monitor("residual")[-1], rel=1e-15)


@pytest.mark.parametrize(("element", "key"), [
    ({"stiffness": math.nan}, "elements.upper.stiffness"),
    ({"stiffness": 1.0, "damping": -2.0}, "elements.upper.damping"),
    ({"stiffness": "stiff"}, "elements.upper.stiffness"),
])
def test_a_bad_element_is_named(element, key):
    with pytest.raises(ConfigError, match=key):
        EnergyMonitor(COUPLING_TYPES["x-t"](), {"upper": element})
