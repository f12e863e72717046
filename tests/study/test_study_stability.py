"""The instability alarm (master/stability.py).

Synthetic signals with a known answer:

* growing exponential sines (and a monotone exponential) are flagged, with the
  fitted rate within 10 % of the true one;
* damped, bounded (constant, beating, noisy) signals, a linearly growing
  resonance and transients (Gaussian bursts of every width around the
  window's, a load passing by, the track deflection ahead of a wheel, a pulse
  response from rest) are never flagged;
* the energy criterion, non-finite values and bad criteria.

A physical check with an independent reference: the two-mass oscillator
(with a stiffened coupling kc = 1000 N/m, dampers d1 = d2 = 5 N s/m)
co-simulated with X-T coupling and ZOH through the real master
(railcosim.master.cosimulation + railcosim.protocol.local.LocalEndpoint + oscillator_server).
The reference is the discrete co-simulation map z_{n+1} = T z_n built here
from the subsystems' exact propagators (expm of [[A, B], [0, 0]] H): it must
reproduce the co-simulated trajectory, its spectral radius rho says which
runs are unstable, and the alarm must flag exactly those, with the rate
ln(rho)/H. ::

    mass 1 (upper)  <-- ground_motion [x2, v2] (ZOH) ---  mass 2 (lower)
                    --- ballast_force kc(x2 - x1) + dc(..) -->
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from railcosim.master.config import ConfigError, CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.stability import AlarmCriteria, InstabilityAlarm, coupling_series, fit_growth
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.local import LocalEndpoint
from scipy.linalg import expm

H = 1e-3  # macro step of the synthetic runs (the paper's); default window 0.2 s, blocks 20 ms


def _feed(signal: np.ndarray, times: np.ndarray, criteria: AlarmCriteria | None = None):
    alarm = InstabilityAlarm(criteria)
    v = alarm.verdict
    for t, x in zip(times, signal, strict=True):
        v = alarm.update(t, {"lower:ground_motion.dq": np.atleast_1d(x)})
    return alarm, v


def _grid(t_end: float) -> np.ndarray:
    return np.arange(round(t_end / H) + 1) * H


# ---- synthetic: growing -> flagged with the right rate -----------------------------------


@pytest.mark.parametrize("sigma", [30.0, 80.0, 200.0])
@pytest.mark.parametrize("f", [0.0, 140.0, 430.0])
def test_growing_exponential_is_flagged_with_its_rate(sigma, f):
    t = _grid(1.0)
    x = 1e-9 * np.exp(sigma * t) * (np.cos(2 * np.pi * f * t + 0.3) if f else 1.0)
    alarm, v = _feed(x, t)
    assert not v.stable
    assert v.reason == "growth"
    assert v.variable == "lower:ground_motion.dq"
    # 10 %: the block maxima sit at the crests of |cos| (within one sample of 1 ms), so
    # ln(envelope) is sigma*t up to <1 % scatter; measured errors are below 2 %.
    assert v.rate == pytest.approx(sigma, rel=0.10)
    # Detected once one full window (0.2 s) exists, the growth over it is >= 100x, and
    # the test has passed in 3 consecutive windows (2 more blocks of 20 ms).
    t_min = max(0.2, math.log(100.0) / sigma) + 2 * 0.02
    assert v.t_detected <= t_min + 0.021
    assert v.evidence["r2"] >= 0.9
    assert "UNSTABLE (growth)" in v.describe()
    # The verdict sticks: later updates return the first detection.
    assert alarm.update(2.0, {"x": np.zeros(1)}) is v


def test_unstable_mode_under_a_decaying_physical_response():
    t = _grid(1.5)
    physical = 1e-2 * np.exp(-5.0 * t) * np.sin(2 * np.pi * 12.0 * t)
    spurious = 1e-8 * np.exp(30.0 * t) * np.cos(2 * np.pi * 480.0 * t)
    _, v = _feed(physical + spurious, t)
    assert not v.stable
    assert v.rate == pytest.approx(30.0, rel=0.10)
    # Not before the spurious mode dominates the envelope (1e-8 e^{30t} > 1e-2 e^{-5t}).
    assert v.t_detected > math.log(1e6) / 35.0


# ---- synthetic: never flagged -----------------------------------------------------------


def _never(x, t, criteria=None):
    alarm, v = _feed(x, t, criteria)
    assert v.stable, v.describe()
    return alarm


@pytest.mark.parametrize("zeta_rate", [0.0, 0.5, 5.0, 80.0])
def test_damped_or_bounded_sine_is_never_flagged(zeta_rate):
    t = _grid(2.0)
    alarm = _never(3e-3 * np.exp(-zeta_rate * t) * np.sin(2 * np.pi * 73.0 * t), t)
    assert max(alarm.rates.values()) < 0.5  # the fitted rate is ~ -zeta_rate (or ~0)


def test_beats_noise_and_linear_resonance_are_never_flagged():
    rng = np.random.default_rng(11)
    t = _grid(3.0)
    beats = np.sin(2 * np.pi * 60.0 * t) + np.sin(2 * np.pi * 62.5 * t)  # envelope nulls
    _never(beats, t)
    _never(rng.normal(size=t.size), t)
    _never(np.sin(2 * np.pi * 200 * t) + 0.1 * rng.normal(size=t.size), t)
    # Undamped resonance: the amplitude grows like t, not exponentially.
    _never(t * np.sin(2 * np.pi * 50.0 * t), t)


@pytest.mark.parametrize("width", [0.03, 0.05, 0.1, 0.17, 0.25, 0.4])
@pytest.mark.parametrize("f", [37.0, 90.0, 300.0])
def test_gaussian_bursts_are_never_flagged(width, f):
    rng = np.random.default_rng(5)
    t = _grid(2.0)
    # A Gaussian burst centred at 1 s rising out of a background 1e-6 below its peak.
    # Widths span the window (0.2 s): the hardest case is a rise time like the window.
    burst = np.exp(-0.5 * ((t - 1.0) / width) ** 2) * np.sin(2 * np.pi * f * t)
    _never(burst + 1e-6 * rng.normal(size=t.size), t)


def test_passing_load_and_pulse_response_are_never_flagged():
    rng = np.random.default_rng(5)
    t = _grid(1.5)
    noise = 1e-7 * rng.normal(size=t.size)
    # A wheel passing a receiver: 1/r with r^2 = r0^2 + (v (t - tc))^2 at 300 km/h,
    # from 60 m away to 0.3 m (a 200x rise) and away again, plus a dynamic ripple.
    v0, r0, tc = 300 / 3.6, 0.3, 0.75
    approach = r0 / np.sqrt(r0**2 + (v0 * (t - tc)) ** 2)
    _never(approach * (1.0 + 0.2 * np.sin(2 * np.pi * 40.0 * t)) + noise, t)
    # The track ahead of a wheel: deflection e^{-lambda |s|} (cos + sin) (Winkler beam,
    # lambda = 1.2 1/m) at 300 km/h — a 100 1/s exponential approach, seen at every
    # point, but the max over the points (the wheel's neighbourhood) stays put.
    x = np.linspace(-24.0, 24.0, 81)
    s_ = x[None, :] - (-29.0 + v0 * t[:, None])
    lam = 1.2
    w = np.exp(-lam * np.abs(s_)) * (np.cos(lam * s_) + np.sin(lam * np.abs(s_)))
    alarm = InstabilityAlarm()
    for tk, wk in zip(t, w, strict=True):
        v = alarm.update(tk, {"upper:ballast_force": wk})
    assert v.stable, v.describe()
    # Response from rest to a half-sine force pulse at 0.3 s: exactly zero before,
    # rising like (t - t1)^2, then a free damped oscillation.
    s = t - 0.3
    pulse = np.where(s > 0, (1 - np.cos(np.minimum(s, 0.01) * np.pi / 0.01)), 0.0)
    response = np.where(s > 0.01, 2 * np.exp(-8 * (s - 0.01)) * np.cos(2 * np.pi * 25 * s), pulse)
    _never(response, t)


def test_floor_silences_growth_below_a_physical_scale():
    t = _grid(1.0)
    x = 1e-25 * np.exp(40.0 * t) * np.sin(2 * np.pi * 300.0 * t)  # peaks at 2.4e-8
    floors = AlarmCriteria(floors={"lower:ground_motion.dq": 1e-6})
    assert _feed(x, t, floors)[1].stable
    assert not _feed(x, t)[1].stable  # without the floor it is flagged
    # The documented limit: the far tail of a burst (rise time ~ the window) out of a
    # background 1e-11 below its peak is locally exponential; a floor at a physically
    # negligible amplitude keeps the alarm quiet there.
    rng = np.random.default_rng(9)
    t = _grid(2.0)
    tail = np.exp(-0.5 * ((t - 1.0) / 0.15) ** 2) * np.sin(2 * np.pi * 37.0 * t)
    _never(tail + 1e-11 * rng.normal(size=t.size), t, floors)


# ---- energy criterion, non-finite, bad criteria -------------------------------------------


def test_energy_created_beyond_the_bound_is_flagged():
    alarm = InstabilityAlarm(AlarmCriteria(window_steps=40, blocks=4))
    t = _grid(1.0)
    v = alarm.verdict
    # Bounded variables; the interface carries a power oscillation of 10 W amplitude
    # (|dW| sums to ~ 2/pi * 10 W * t) while the residual creeps up linearly at 5 W.
    for tk in t:
        W = 10.0 / (2 * np.pi * 20.0) * (1 - np.cos(2 * np.pi * 20.0 * tk))
        v = alarm.update(tk, {"f": np.array([np.sin(2 * np.pi * 20.0 * tk)])},
                         energy_residual=5.0 * tk, interface_work=W)
    assert v.reason == "energy"
    # Exchanged energy after t: 4 * 10/(2 pi 20) J per period (1/20 s) = 6.37 t J, so the
    # ratio 5 t / 6.37 t = 0.785 > 0.5 as soon as the first window (40 steps) is over.
    assert v.evidence["energy_ratio"] == pytest.approx(5.0 / (40.0 / (2 * np.pi)), rel=0.05)
    assert v.t_detected == pytest.approx(0.041, abs=2e-3)


def test_small_energy_residual_is_not_flagged():
    alarm = InstabilityAlarm(AlarmCriteria(window_steps=40, blocks=4))
    for tk in _grid(1.0):
        W = 10.0 / (2 * np.pi * 20.0) * (1 - np.cos(2 * np.pi * 20.0 * tk))
        v = alarm.update(tk, {"f": np.array([1.0])}, energy_residual=0.5 * tk,
                         interface_work=W)
    assert v.stable  # ratio 0.079


def test_non_finite_is_flagged_at_once():
    alarm = InstabilityAlarm()
    alarm.update(0.0, {"a": np.zeros(3)})
    v = alarm.update(0.001, {"a": np.array([0.0, np.inf, 1.0])})
    assert (v.stable, v.reason, v.variable, v.t_detected) == (False, "non-finite", "a", 0.001)
    assert InstabilityAlarm().update(0.0, {}, energy_residual=math.nan).reason == "non-finite"


@pytest.mark.parametrize(
    ("kw", "key"),
    [
        ({"blocks": 2}, "alarm.blocks"),
        ({"window_steps": 5}, "alarm.window_steps"),
        ({"window": -1.0}, "alarm.window"),
        ({"growth_factor": 1.0}, "alarm.growth_factor"),
        ({"min_r2": 1.5}, "alarm.min_r2"),
        ({"energy_bound": 0.0}, "alarm.energy_bound"),
        ({"floors": {"x": -1.0}}, "alarm.floors.x"),
    ],
)
def test_bad_criteria_are_named(kw, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        AlarmCriteria(**kw)


def test_times_must_increase():
    alarm = InstabilityAlarm()
    alarm.update(0.1, {})
    with pytest.raises(ConfigError, match="times must increase"):
        alarm.update(0.1, {})


def test_coupling_series_splits_motion_pairs():
    outputs = {
        "lower": {"ground_motion": np.array([[1.0, -2.0], [3.0, 4.0]]),
                  "receiver_times": np.array([0.1, 0.2])},
        "upper": {"ballast_force": np.array([5.0, 6.0]), "wheel_position": np.array([3.0])},
    }
    out = coupling_series(outputs)
    assert sorted(out) == ["lower:ground_motion.dq", "lower:ground_motion.q",
                           "upper:ballast_force"]  # solver extras are not coupling variables
    np.testing.assert_array_equal(out["lower:ground_motion.dq"], [-2.0, 4.0])
    assert "upper:wheel_position" in coupling_series(outputs, extra=("wheel_position",))


def test_fit_growth_on_exact_exponential():
    t = np.linspace(0.0, 1.0, 10)
    fit = fit_growth(t, 3.0 * np.exp(7.0 * t))
    assert fit.rate == pytest.approx(7.0, rel=1e-12)
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)
    assert fit.curvature < 1e-10
    assert fit.growth == pytest.approx(math.exp(7.0), rel=1e-12)


# ---- physical check: the two-mass oscillator's co-simulation map ----------------------------

MODEL = {"kc": 1000.0, "d1": 5.0, "d2": 5.0}


def _propagator(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Phi, Gamma) of q' = A q + B u with u constant over h (ZOH)."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def _cosim_map(scheme: str, h: float, p: OscillatorParams) -> np.ndarray:
    """The X-T ZOH co-simulation as one linear map over a macro step.

    State z = [x1, v1, x2, v2, gx, gv]: (gx, gv) is the ground motion mass 1
    received for the previous step, with which it computed the ballast force
    it reports at t_n. Jacobi: mass 1 gets q2(t_n), mass 2 gets that reported
    force. Gauss-Seidel (mass 1 first): mass 2 gets the force at t_{n+1},
    computed by mass 1 with q2(t_n) and its new q1.
    """
    A1 = np.array([[0, 1], [-(p.k1 + p.kc) / p.m1, -(p.d1 + p.dc) / p.m1]])
    B1 = np.array([[0, 0], [p.kc / p.m1, p.dc / p.m1]])
    A2 = np.array([[0, 1], [-p.k2 / p.m2, -p.d2 / p.m2]])
    B2 = np.array([[0], [-1 / p.m2]])
    P1, G1 = _propagator(A1, B1, h)
    P2, G2 = _propagator(A2, B2, h)
    T = np.zeros((6, 6))
    T[0:2, 0:2], T[0:2, 2:4] = P1, G1  # mass 1 with q2(t_n) held
    T[4:6, 2:4] = np.eye(2)  # it remembers q2(t_n)
    kc = np.array([p.kc, p.dc])
    if scheme == "jacobi":
        force = np.concatenate([-kc, [0, 0], kc])[None, :]  # kc (g - q1) at t_n
    else:
        force = np.concatenate([[0, 0], kc, [0, 0]])[None, :] - kc[None, :] @ T[0:2, :]
    T[2:4, 2:4] = P2
    T[2:4, :] += G2 @ force
    return T


def _run(scheme: str, h: float, t_end: float):
    cfg = CosimConfig(t_end=t_end, H=h, coupling="x-t", scheme=scheme, order=0,
                      models={"upper": MODEL, "lower": MODEL})
    eps = {"upper": LocalEndpoint(OscillatorSolver(), "mass-1"),
           "lower": LocalEndpoint(OscillatorSolver(), "mass-2")}
    return Cosimulation(cfg, eps, progress=False).run().record


# (scheme, H): Jacobi rho = 1.147 (H = 0.02), 1.042 (0.01), 0.998 (0.002); GS 0.993 (0.01).
CASES = [("jacobi", 0.02, 6.0), ("jacobi", 0.01, 6.0), ("jacobi", 0.002, 6.0),
         ("gauss-seidel", 0.01, 6.0)]


@pytest.mark.parametrize(("scheme", "h", "t_end"), CASES)
def test_oscillator_alarm_agrees_with_spectral_radius(scheme, h, t_end):
    p = OscillatorParams.from_mapping(MODEL)
    T = _cosim_map(scheme, h, p)
    rho = float(np.max(np.abs(np.linalg.eigvals(T))))
    rec = _run(scheme, h, t_end)

    # 1. The map is the co-simulation: same trajectory as the real master + solvers.
    z = np.array([p.x0[0], p.v0[0], p.x0[1], p.v0[1], p.x0[1], p.v0[1]])
    zs = [z]
    for _ in range(rec.n_done):
        zs.append(T @ zs[-1])
    Z = np.array(zs)
    q1 = rec.output("upper", "sleeper_motion")[:, 0, :]
    q2 = rec.output("lower", "ground_motion")[:, 0, :]
    scale = np.max(np.abs(Z[:, :4]), axis=0)
    # Rounding only: both are products of the same exact propagators (~1e-13 per step).
    np.testing.assert_allclose(np.column_stack([q1, q2]) / scale, Z[:, :4] / scale,
                               atol=1e-8, rtol=0)

    # 2. The alarm, fed step by step as the run loop would, with a 2 s window (10 blocks of
    #    0.2 s, longer than the slowest period 0.2 s of the two masses).
    #    A second alarm sees the coupling variables only (no energy monitor).
    alarm = InstabilityAlarm(AlarmCriteria(window=2.0))
    blind = InstabilityAlarm(AlarmCriteria(window=2.0))
    R, W = rec.monitor("residual"), rec.monitor("work_lower")
    alarm.update(rec.times[0], coupling_series(rec.initial))
    blind.update(rec.times[0], coupling_series(rec.initial))
    for i, step in enumerate(rec.steps):
        v = alarm.update(step.t_next, coupling_series(step.outputs), R[i], W[i])
        vb = blind.update(step.t_next, coupling_series(step.outputs))
    assert vb.stable == v.stable
    sigma = math.log(rho) / h
    if rho > 1.02:  # clearly unstable: growth >= 10x within the window
        assert not v.stable, f"rho = {rho}"
        assert v.reason in ("growth", "energy")
        assert v.variable is not None
        # 10 %: the fitted envelope rate against the map's ln(rho)/H.
        assert v.evidence["amplitude_rate"] == pytest.approx(sigma, rel=0.10)
        assert v.t_detected <= 2.5  # the first full window, plus a block
        assert vb.reason == "growth"
        assert vb.rate == pytest.approx(sigma, rel=0.10)
        assert vb.t_detected <= 2.0 + 3 * 0.2  # + the persistence blocks
    else:
        assert rho < 1.0
        assert v.stable, v.describe()
        # And the envelope rate it measures is the map's decay rate (within 10 %).
        rates = [r for k, r in alarm.rates.items() if k != "energy_residual"]
        assert max(rates) == pytest.approx(sigma, rel=0.10)


def test_the_live_indicator_says_in_words_what_the_alarm_sees():
    """The progress display's note: checking before a full window, suspect while a growth
    meets every criterion in fewer than ``persistence`` windows, then UNSTABLE; a decaying
    response is "stable so far" however large the rates its start-up fits."""
    t = _grid(1.0)
    alarm = InstabilityAlarm()
    seen = []
    for tk, x in zip(t, 1e-9 * np.exp(80.0 * t) * np.cos(2 * np.pi * 140.0 * t), strict=True):
        alarm.update(tk, {"x": np.atleast_1d(x)})
        seen.append(alarm.indicator())
    states = list(dict.fromkeys(seen))  # in order of first appearance
    # exp(80 t) grows 10^7-fold over the first 0.2 s window: suspect from the first fit.
    assert states == ["checking stability", "suspect growth (1 of 3 windows)",
                      "suspect growth (2 of 3 windows)", "UNSTABLE"], states
    alarm = InstabilityAlarm()
    for tk in t:
        alarm.update(tk, {"x": np.atleast_1d(np.exp(-5.0 * tk) * np.sin(2 * np.pi * 50 * tk))})
    assert alarm.indicator() == "stable so far"
