"""Spin-then-block waiting (railcosim.protocol.spin): the policy, the estimate, the loop,
and a client.

The speed it buys is measured by bench/bench_wakeup.py and
bench/bench_master_overhead.py, not here; these tests pin down behaviour:
what spins, for how long at most, and that deadlines and errors are unchanged.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from railcosim.protocol.client import SolverClient, Timeouts
from railcosim.protocol.errors import DeadlineExceeded
from railcosim.protocol.server import SolverServer
from railcosim.protocol.solver import (
    Capabilities,
    ConfigureResult,
    CouplingSpec,
    OutputInfo,
    Solver,
    StepResult,
)
from railcosim.protocol.spin import (
    DEFAULT_SPIN_BUDGET,
    MAX_SPIN_BUDGET,
    LatencyEstimate,
    SpinWait,
    spin,
)


@pytest.mark.parametrize("bad", [-1e-6, MAX_SPIN_BUDGET * 1.01, float("inf"), float("nan"),
                                 True, "0.001", None])
def test_policy_refuses_what_is_not_a_budget(bad):
    with pytest.raises(ValueError, match=r"spin-wait budget must be a number of seconds"):
        SpinWait(bad)
    with pytest.raises(ValueError, match=r"^endpoints\.spin_wait: "):
        SpinWait.checked(bad, "endpoints.spin_wait")


def test_estimate_spins_for_fast_servers_only():
    est = LatencyEstimate(SpinWait(1e-3))
    assert est.budget() == 1e-3  # unknown yet: the handshake is answered at once
    est.observe(2e-4)
    assert est.typical == 2e-4 and est.budget() == 1e-3
    for _ in range(8):  # the server turns slow (an FE step of 5 ms): stop spinning
        est.observe(5e-3)
    assert est.typical > 1e-3 and est.budget() == 0.0
    for _ in range(20):  # and fast again: spin again
        est.observe(1e-4)
    assert est.budget() == 1e-3
    before = est.typical
    for junk in (float("nan"), float("inf"), -1.0):  # clock oddities are ignored
        est.observe(junk)
    assert est.typical == before
    assert LatencyEstimate(SpinWait(0.0)).budget() == 0.0  # off means off


def test_estimate_is_a_moving_average_with_the_stated_weight():
    est = LatencyEstimate(SpinWait())
    est.observe(1.0)
    est.observe(0.0)
    assert est.typical == pytest.approx(1.0 - LatencyEstimate.WEIGHT)


def test_spin_stops_when_done_and_never_polls_with_no_budget():
    calls = []
    spin(lambda: len(calls) >= 3, lambda: calls.append(1), 1.0, time.monotonic() + 10)
    assert len(calls) == 3
    spin(lambda: False, lambda: calls.append(1), 0.0, time.monotonic() + 10)
    assert len(calls) == 3


def test_spin_is_bounded_by_its_budget_and_by_the_deadline():
    # Upper bounds generous for a loaded CI machine (the loop yields the CPU);
    # the lower bounds are what the contract says: it waited at least that long.
    t0 = time.monotonic()
    spin(lambda: False, lambda: None, 0.02, t0 + 10)
    waited = time.monotonic() - t0
    assert 0.02 <= waited < 2.0
    t0 = time.monotonic()
    spin(lambda: False, lambda: None, 10.0, t0 + 0.02)  # the deadline comes first
    waited = time.monotonic() - t0
    assert 0.02 <= waited < 2.0


class _Sleepy(Solver):
    """Steps take ``delay`` s (set through the model); outputs zero."""

    CAPABILITIES = Capabilities(name="sleepy", version="0", coupling={"x-t": ("lower",)})

    def _configure_impl(self, model, coupling):
        self.delay = float(model["delay"])
        return ConfigureResult(n_points=1, outputs={"ground_motion": OutputInfo((1, 2), "m")})

    def _initialize_impl(self, t0):
        return {"ground_motion": np.zeros((1, 2))}

    def _step_impl(self, t, H, inputs):
        time.sleep(self.delay)
        return StepResult(outputs={"ground_motion": np.zeros((1, 2))})


def _served(solver):
    """Serve ``solver`` on a thread for one test; yields its endpoint."""
    server = SolverServer(solver, "tcp://127.0.0.1:*")
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.endpoint
    server.close()
    thread.join(5)


@pytest.fixture
def sleepy_server():
    yield from _served(_Sleepy())


def _session(client, delay):
    client.hello()
    spec = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",), 0, 1)
    client.configure({"delay": delay}, spec)
    client.initialize(0.0)


def _step(client, n):
    return client.step(n * 1e-3, 1e-3, {"ballast_force": np.zeros((1, 1))})


def test_client_learns_whether_to_spin_from_the_replies(sleepy_server):
    with SolverClient(sleepy_server, "sleepy") as c:
        assert c.latency.policy.budget == DEFAULT_SPIN_BUDGET
        _session(c, 0.03)  # 30 ms steps: far beyond the 2 ms budget
        for n in range(6):
            _step(c, n)
        assert c.latency.typical > DEFAULT_SPIN_BUDGET and c.latency.budget() == 0.0
        c.finalize()
    with SolverClient(sleepy_server, "sleepy", spin_wait=SpinWait(0.05)) as c:
        _session(c, 0.0)  # instant steps: spin
        for n in range(6):
            _step(c, n)
        assert c.latency.typical < 0.05 and c.latency.budget() == 0.05


def test_spinning_client_keeps_its_deadline(sleepy_server):
    # A spin budget longer than the deadline: the deadline wins, the error is the usual one.
    timeouts = Timeouts(step=0.05)
    with SolverClient(sleepy_server, "sleepy", timeouts=timeouts,
                      spin_wait=SpinWait(MAX_SPIN_BUDGET)) as c:
        _session(c, 0.5)
        t0 = time.monotonic()
        with pytest.raises(DeadlineExceeded, match=r"0\.05 s deadline"):
            _step(c, 0)
        assert time.monotonic() - t0 < 0.45  # gave up at the deadline, not after the step


# ---- slow servers: block until shortly before the reply is due, then spin ------------


def test_wake_after_is_half_a_budget_before_the_expected_reply():
    est = LatencyEstimate(SpinWait(2e-3))
    assert est.wake_after() is None  # nothing known yet
    est.observe(1e-3)
    assert est.wake_after() is None  # fast: spins from the start instead
    est.typical = 12e-3  # an FE step of 12 ms
    assert est.wake_after() == pytest.approx(12e-3 - 1e-3)
    off = LatencyEstimate(SpinWait(0.0))
    off.typical = 12e-3
    assert off.wake_after() is None  # spin_wait = 0: never spins, never wakes early


class _Variable(_Sleepy):
    """A step takes as many seconds as the first input sample says (0..1 s)."""

    CAPABILITIES = Capabilities(name="variable", version="0", coupling={"x-t": ("lower",)})

    def _step_impl(self, t, H, inputs):
        self.delay = min(1.0, max(0.0, float(inputs["ballast_force"].samples[0, 0])))
        return super()._step_impl(t, H, inputs)


@pytest.fixture
def variable_server():
    yield from _served(_Variable())


def _timed_step(client, n, seconds):
    t0 = time.monotonic()
    client.step(n * 1e-3, 1e-3, {"ballast_force": np.full((1, 1), seconds)})
    return time.monotonic() - t0


def test_slow_server_is_blocked_on_then_spun_for_near_its_reply(variable_server, monkeypatch):
    import railcosim.protocol.client as client_module

    calls = []
    real_spin = client_module.spin

    def recording_spin(done, poll_once, budget, deadline):
        calls.append((time.monotonic(), budget))
        real_spin(done, poll_once, budget, deadline)

    with SolverClient(variable_server, "variable") as c:
        _session(c, 0.0)
        for n in range(6):  # learn: 40 ms per step
            _timed_step(c, n, 0.04)
        assert c.latency.wake_after() is not None
        monkeypatch.setattr(client_module, "spin", recording_spin)
        t0 = time.monotonic()
        _timed_step(c, 6, 0.04)
        # It blocked first (no spin from the send), then spun with the whole budget.
        assert len(calls) == 1
        when, budget = calls[0]
        assert budget == DEFAULT_SPIN_BUDGET
        assert when - t0 > 0.02  # well after the send: the 40 ms reply was nearly due
        # A reply that comes long before it is due is taken at once, not at the wake time.
        assert _timed_step(c, 7, 0.002) < 0.03  # the wake time is ~39 ms after the send


def test_slow_server_keeps_its_deadline_with_the_early_wake(variable_server):
    with SolverClient(variable_server, "variable", timeouts=Timeouts(step=0.15)) as c:
        _session(c, 0.0)
        for n in range(6):
            _timed_step(c, n, 0.04)
        assert c.latency.wake_after() is not None
        t0 = time.monotonic()
        with pytest.raises(DeadlineExceeded, match=r"0\.15 s deadline"):
            _timed_step(c, 6, 0.5)
        assert 0.14 <= time.monotonic() - t0 < 0.45


def test_gather_wakes_for_the_slowest_and_takes_every_reply(variable_server):
    from railcosim.protocol.client import gather

    with SolverClient(variable_server, "slow") as slow, \
            SolverClient(variable_server, "fast") as fast:
        _session(slow, 0.0)
        for n in range(6):
            _timed_step(slow, n, 0.04)
        assert slow.latency.wake_after() is not None
        # The same server serves one session: a second client only pings, answered at once.
        t0 = time.monotonic()
        pending = [
            (slow, slow.send("step", {"t": 6e-3, "H": 1e-3, "order": 0},
                             {"ballast_force": np.full((1, 1), 0.04)})),
            (fast, fast.send("ping", {}, {})),
        ]
        replies = gather(pending)
        assert [r.op for r in replies] == ["step", "ping"]
        assert 0.035 < time.monotonic() - t0 < 0.4
