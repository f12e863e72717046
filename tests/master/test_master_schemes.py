"""The master against in-process fake solvers: calls made and data exchanged.

Fake solvers output known quadratics of time (master_fakes.value_at), so the
input samples the master must send are known in closed form:

* Jacobi, order k: Lagrange extrapolation through outputs at t_n, t_n-1, ...
* Gauss-Seidel: the first solver extrapolates; the second interpolates and
  its last sample equals the first solver's new output at t_{n+1} exactly.

::

    upper (scripted) <--- ground_motion --- lower (scripted)
                     --- ballast_force / sleeper_motion --->
"""

from __future__ import annotations

import numpy as np
import pytest
from master_fakes import DirectEndpoint, ScriptedSolver, value_at
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.couplings import COUPLING_TYPES
from railcosim.master.extrapolation import EXTRAPOLATIONS, lagrange_weights
from railcosim.master.schemes import SCHEMES
from railcosim.protocol.errors import CapabilityMismatch
from railcosim.protocol.signals import sample_nodes


class EventLog:
    def __init__(self):
        self.events: list[tuple[str, str, str]] = []


class LoggingEndpoint(DirectEndpoint):
    """Logs send/receive order (what a scheme does, not what the solver sees)."""

    def __init__(self, name, solver, log):
        super().__init__(name, solver)
        self.log = log

    def send(self, op, args, arrays):
        self.log.events.append(("send", op, self.name))
        return super().send(op, args, arrays)

    def receive(self, request_id, timeout=None):
        rep = super().receive(request_id, timeout)
        self.log.events.append(("receive", rep.op, self.name))
        return rep


def run(scheme, coupling, order, *, first="upper", n_steps=6, H=0.1, startup="reduced", **kw):
    log = EventLog()
    solvers = {r: ScriptedSolver(**kw) for r in ("upper", "lower")}
    eps = {r: LoggingEndpoint(r, s, log) for r, s in solvers.items()}
    cfg = CosimConfig(
        t_end=n_steps * H,
        H=H,
        coupling=coupling,
        scheme=scheme,
        order=order,
        first=first,
        startup=startup,
    )
    res = Cosimulation(cfg, eps, progress=False).run()
    return res, solvers, eps, log


def expected_samples(source, var, n, H, order, n_points, include_new):
    """Lagrange through the newest outputs of ``source`` (closed form of the fake)."""
    t = n * H
    last = n + 1 if include_new else n
    idx = list(range(max(0, last - order), last + 1))
    nodes = np.array([i * H for i in idx])
    ys = np.stack([value_at(source, var, x, n_points) for x in nodes])
    W = lagrange_weights(nodes, sample_nodes(t, H, order))
    return np.tensordot(W, ys, axes=(1, 0))


@pytest.mark.parametrize("order", sorted(EXTRAPOLATIONS))
@pytest.mark.parametrize("coupling", sorted(COUPLING_TYPES))
@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_inputs_sent_are_the_scheme_s_extrapolation(scheme, coupling, order):
    res, solvers, _, _ = run(scheme, coupling, order)
    ct = COUPLING_TYPES[coupling]()
    cls = SCHEMES[scheme]
    first, second = "upper", "lower"
    for role in (first, second):
        got = solvers[role].received
        assert [round(t / 0.1) for t, _, _ in got] == list(range(6))
        for n, (t, H, inputs) in enumerate(got):
            assert t == n * 0.1 and H == 0.1  # exact times, no drift
            assert set(inputs) == set(ct.inputs(role))
            for var, samples in inputs.items():
                src = ct.sources(role)[var]
                new = (not cls.PARALLEL) and role == second
                want = expected_samples(src, var, n, 0.1, order, 3, new)
                np.testing.assert_allclose(samples, want, rtol=1e-12, atol=1e-9)
                if new and order > 0:  # GS: last node is the first solver's new output
                    np.testing.assert_allclose(samples[-1], value_at(src, var, t + H, 3))
    # the record holds what was exchanged
    rec = res.record
    assert rec.n_done == 6
    np.testing.assert_allclose(rec.times, np.arange(7) * 0.1)
    for role in ("upper", "lower"):
        for var in ct.outputs(role):
            np.testing.assert_allclose(
                rec.output(role, var), np.stack([value_at(role, var, 0.1 * i, 3) for i in range(7)])
            )
        for var in ct.inputs(role):
            np.testing.assert_array_equal(
                rec.input(role, var), np.stack([x[2][var] for x in solvers[role].received])
            )


def test_jacobi_sends_to_all_before_receiving_any():
    _, _, _, log = run("jacobi", "x-t", 0)
    steps = [e for e in log.events if e[1] == "step"]
    for i in range(0, len(steps), 4):
        kinds = [k for k, _, _ in steps[i : i + 4]]
        assert kinds == ["send", "send", "receive", "receive"], steps[i : i + 4]


@pytest.mark.parametrize("first", ["upper", "lower"])
def test_gauss_seidel_order_is_configurable(first):
    _, solvers, _, log = run("gauss-seidel", "x-x", 1, first=first)
    steps = [e for e in log.events if e[1] == "step"]
    second = "lower" if first == "upper" else "upper"
    for i in range(0, len(steps), 4):
        assert steps[i : i + 4] == [
            ("send", "step", first),
            ("receive", "step", first),
            ("send", "step", second),
            ("receive", "step", second),
        ]
    # the second solver's input ends on the first solver's output at t_{n+1}
    ct = COUPLING_TYPES["x-x"]()
    for t, H, inputs in solvers[second].received:
        for var, s in inputs.items():
            np.testing.assert_allclose(s[-1], value_at(first, var, t + H, 3))
        assert set(inputs) == set(ct.inputs(second))


def test_call_sequence_and_specs():
    res, _, eps, _ = run("gauss-seidel", "x-t", 2)
    for role, ep in eps.items():
        ops = [c[0] for c in ep.calls]
        assert ops[:3] == ["hello", "configure", "initialize"]
        assert ops[-1] == "finalize"
        assert ops.count("step") == 6
        spec = ep.calls[1][1]["coupling"]
        ct = COUPLING_TYPES["x-t"]()
        assert spec["type"] == "x-t" and spec["role"] == role and spec["input_order"] == 2
        assert tuple(spec["inputs"]) == ct.inputs(role)
        assert tuple(spec["outputs"]) == ct.outputs(role)
    assert res.summaries["upper"]["steps"] == 6


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_startup_iteration_repeats_first_step_with_save_restore(scheme):
    res, solvers, eps, _ = run(scheme, "x-t", 2, startup="iterate")
    for ep in eps.values():
        ops = [c[0] for c in ep.calls]
        i = ops.index("save")
        # step 0: save, then 3 passes with 2 restores between them; no save afterwards
        assert ops[i : i + 6] == ["save", "step", "restore", "step", "restore", "step"]
        assert ops.count("save") == 1 and ops.count("step") == 6 + 2
    assert list(res.record.passes) == [3, 1, 1, 1, 1, 1]
    # later passes interpolate through the previous pass's outputs at t_1:
    # the lower's last input sample in pass 2 is the upper's output at t_1
    t, H, inputs = solvers["lower"].received[1]
    assert t == 0.0
    var = next(iter(inputs))
    np.testing.assert_allclose(inputs[var][-1], value_at("upper", var, H, 3))


def test_no_rollback_falls_back_to_reduced_start_under_auto(caplog):
    res, _, eps, _ = run("jacobi", "x-t", 2, startup="auto", rollback=False)
    assert list(res.record.passes) == [1] * 6
    assert "reduced order" in caplog.text
    assert not any(c[0] == "save" for c in eps["upper"].calls)


def test_explicit_iterate_without_rollback_is_refused_before_configure():
    with pytest.raises(CapabilityMismatch, match=r"rollback = false: use startup = 'auto'"):
        run("jacobi", "x-t", 2, startup="iterate", rollback=False)
    # Order < 2 needs no start-up iteration: nothing to refuse.
    res, _, _, _ = run("jacobi", "x-t", 1, startup="iterate", rollback=False)
    assert list(res.record.passes) == [1] * 6


def test_auto_iterates_when_both_solvers_can_roll_back():
    res, _, eps, _ = run("gauss-seidel", "x-t", 2, startup="auto")
    assert list(res.record.passes)[:1] == [3]
    assert any(c[0] == "save" for c in eps["upper"].calls)


def test_capability_mismatch_stops_before_configure():
    log = EventLog()
    up = ScriptedSolver(coupling={"x-t": ("upper",)})
    lo = ScriptedSolver(coupling={"x-t": ("lower",)})
    eps = {"upper": LoggingEndpoint("vehicle", up, log), "lower": LoggingEndpoint("soil", lo, log)}
    cfg = CosimConfig(t_end=1.0, H=0.5, coupling="x-x")
    with pytest.raises(CapabilityMismatch) as ei:
        Cosimulation(cfg, eps, progress=False).run()
    assert "'vehicle'" in str(ei.value) and "'soil'" in str(ei.value)
    assert {e[1] for e in log.events} == {"hello"}


def test_point_count_mismatch_is_one_error_naming_both():
    eps = {
        "upper": DirectEndpoint("vehicle", ScriptedSolver(n_points=81)),
        "lower": DirectEndpoint("soil", ScriptedSolver(n_points=80)),
    }
    with pytest.raises(CapabilityMismatch, match=r"'vehicle'.*81 coupling points.*'soil'.*80"):
        Cosimulation(CosimConfig(t_end=1.0, H=0.5), eps, progress=False).run()


class _SlowScripted(ScriptedSolver):
    """A ScriptedSolver whose steps take ``delay`` seconds of wall time."""

    def __init__(self, delay, **kw):
        super().__init__(**kw)
        self.delay = delay

    def _step_impl(self, t, H, inputs):
        import time

        time.sleep(self.delay)
        return super()._step_impl(t, H, inputs)


def _jacobi_run(delays, *, order_fixed=False, monkeypatch=None):
    from railcosim.master.schemes.jacobi import Jacobi

    if order_fixed:
        monkeypatch.setattr(Jacobi, "send_order", property(lambda self: self.order_of_roles))
    log = EventLog()
    eps = {r: LoggingEndpoint(r, _SlowScripted(delays[r]), log) for r in ("upper", "lower")}
    cfg = CosimConfig(t_end=0.5, H=0.1, coupling="x-t", scheme="jacobi", order=1)
    res = Cosimulation(cfg, eps, progress=False).run()
    firsts = [e[2] for i, e in enumerate(log.events) if e[:2] == ("send", "step")][::2]
    return res, firsts


def test_jacobi_sends_to_the_slowest_solver_first_without_changing_the_results(monkeypatch):
    res, firsts = _jacobi_run({"upper": 0.0, "lower": 0.01})
    # Step 0 in the configured order (nothing measured yet), then the slow one first.
    assert firsts == ["upper", "lower", "lower", "lower", "lower"]
    _, firsts = _jacobi_run({"upper": 0.01, "lower": 0.0})
    assert firsts == ["upper"] * 5
    fixed, firsts = _jacobi_run({"upper": 0.0, "lower": 0.01}, order_fixed=True,
                                monkeypatch=monkeypatch)
    assert firsts == ["upper"] * 5
    assert res.record.n_done == fixed.record.n_done == 5
    for role in ("upper", "lower"):  # Jacobi builds every input first: order is immaterial
        for var in res.record.initial[role]:
            np.testing.assert_array_equal(
                res.record.output(role, var), fixed.record.output(role, var)
            )
