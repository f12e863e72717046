"""The master does a step's bookkeeping while the solvers compute the next one.

:class:`railcosim.master.cosimulation.Cosimulation` (module doc, "Overlap"): the energy
monitor, record, results file and alarm of macro step n run after step n+1's
first request is sent and before the master waits for a reply, and nothing
is lost when step n+1 fails, at its send or at its wait.
"""

from __future__ import annotations

import numpy as np
import pytest
from master_fakes import DirectEndpoint, ScriptedSolver
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.results import ResultsWriter
from railcosim.master.schemes import SCHEMES
from railcosim.protocol.errors import RunError, ServerLost
from railcosim.railway.results_reader import read_results

N_STEPS, H = 6, 0.1


class Timeline:
    def __init__(self) -> None:
        self.events: list[tuple[str, int | None, str]] = []  # (what, macro step, who)


class TimelineEndpoint(DirectEndpoint):
    """Logs step sends and receives; ``lose_at``: send of that step raises ServerLost."""

    def __init__(self, name, solver, timeline, lose_at=None, fail_at=None):
        super().__init__(name, solver)
        self.timeline, self.lose_at, self.fail_at = timeline, lose_at, fail_at

    def send(self, op, args, arrays):
        if op == "step":
            self.timeline.events.append(("send", self.macro_step, self.name))
            if self.macro_step == self.lose_at:
                raise ServerLost("connection closed (test)", server=self.name,
                                 endpoint=self.address, op=op, macro_step=self.macro_step)
        return super().send(op, args, arrays)

    def receive(self, request_id, timeout=None):
        if self._pending_op(request_id) == "step":
            self.timeline.events.append(("wait", self.macro_step, self.name))
            if self.macro_step == self.fail_at:
                self._pending.pop(request_id)
                raise RunError("solver failed (test)", server=self.name,
                               endpoint=self.address, op="step", macro_step=self.macro_step)
        return super().receive(request_id, timeout)

    def _pending_op(self, request_id):
        got = self._pending.get(request_id)
        return getattr(got, "op", None)


class TimelineWriter(ResultsWriter):
    def __init__(self, path, timeline):
        super().__init__(path)
        self.timeline = timeline

    def append(self, rec):
        self.timeline.events.append(("book", rec.n, "master"))
        super().append(rec)


def run(tmp_path, scheme, **faults):
    tl = Timeline()
    eps = {r: TimelineEndpoint(r, ScriptedSolver(), tl, **faults.get(r, {}))
           for r in ("upper", "lower")}
    cfg = CosimConfig(t_end=N_STEPS * H, H=H, coupling="x-t", scheme=scheme, order=0)
    path = tmp_path / f"{scheme}.h5"
    sim = Cosimulation(cfg, eps, results=TimelineWriter(path, tl), progress=False)
    return sim, path, tl


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_step_n_is_booked_after_step_n_plus_1_is_sent_and_before_its_wait(tmp_path, scheme):
    sim, path, tl = run(tmp_path, scheme)
    res = sim.run()
    ev = tl.events
    booked = [i for i, e in enumerate(ev) if e[0] == "book"]
    assert [ev[i][1] for i in booked] == list(range(N_STEPS))  # each step once, in order
    for n in range(N_STEPS - 1):
        first_send = ev.index(next(e for e in ev if e[:2] == ("send", n + 1)))
        first_wait = ev.index(next(e for e in ev if e[:2] == ("wait", n + 1)))
        assert first_send < booked[n] < first_wait, (n, ev)
    # the last step has no successor: booked after its own replies
    assert booked[-1] > max(i for i, e in enumerate(ev) if e[:2] == ("wait", N_STEPS - 1))
    # and the record is what it was without the overlap: every step, its monitor filled
    assert res.record.n_done == N_STEPS
    assert all(set(s.monitor) >= {"residual", "work_lower"} for s in res.record.steps)
    r = read_results(path)
    assert r.status == "completed" and r.time.size == N_STEPS + 1
    np.testing.assert_allclose(r.monitors["residual"], res.record.monitor("residual"))


@pytest.mark.parametrize("fault", ["lose_at", "fail_at"])
@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_a_step_that_fails_keeps_every_completed_step(tmp_path, scheme, fault):
    """Step 3 of the first solver fails at its send (lost connection: step 2 is not booked
    yet) or at its wait (step 2 booked just before): either way the file holds steps 0-2."""
    sim, path, tl = run(tmp_path, scheme, upper={fault: 3})
    with pytest.raises((ServerLost, RunError)) as err:
        sim.run()
    assert err.value.macro_step == 3 and err.value.server == "upper"
    assert [e[1] for e in tl.events if e[0] == "book"] == [0, 1, 2]
    r = read_results(path)
    assert r.status.startswith("failed: ") and r.time.size == 4
    np.testing.assert_allclose(r.time, np.arange(4) * H)
