"""Set-up negotiation (master/cosimulation.py ``setup``): every model is validated before
any session starts, upper first, and the interface the upper solver declares goes on to
the lower solver's validate and configure.

::

    master            upper (declares points)            lower (builds from them)
      | hello ------------>|                                  |
      | hello ------------------------------------------------>|
      | validate(model) -->|  <- interface                     |
      | validate(model, coupling.interface) ------------------>|
      | configure -------->|  <- interface                     |
      | configure(model, coupling.interface) ----------------->|

Driven through LocalEndpoint (the real runtime and codec, protocol 1.2) around the
two-mass oscillator, whose upper side declares its one coupling point.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.solver import OscillatorSolver
from railcosim.protocol.errors import ErrorCode, RemoteSetupError
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.solver import ConfigureResult, CouplingSpec, Solver

MODEL = OscillatorParams().to_mapping()


class Spy(OscillatorSolver):
    """An oscillator that records every validate and configure it is asked for."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[str, dict[str, Any], CouplingSpec | None]] = []

    def validate(self, model, coupling=None) -> ConfigureResult:
        self.seen.append(("validate", dict(model), coupling))
        return super().validate(model, coupling)

    def configure(self, model, coupling) -> ConfigureResult:
        self.seen.append(("configure", dict(model), coupling))
        return super().configure(model, coupling)


class NoValidation(Spy):
    """A solver that implements no validation: configure checks its model."""

    def _validate_impl(self, model, coupling):
        return Solver._validate_impl(self, model, coupling)  # the base: UNSUPPORTED


def _sim(upper, lower, models=None, coupling="x-t") -> Cosimulation:
    cfg = CosimConfig(t_end=0.1, H=0.01, coupling=coupling, scheme="gauss-seidel",
                      models=models or {"upper": MODEL, "lower": MODEL})
    eps = {"upper": LocalEndpoint(upper, "upper"), "lower": LocalEndpoint(lower, "lower")}
    return Cosimulation(cfg, eps)


@pytest.mark.parametrize("coupling", ["x-t", "x-x"])
def test_models_are_validated_upper_first_and_the_interface_goes_on(coupling):
    up, lo = Spy(), Spy()
    sim = _sim(up, lo, coupling=coupling)
    sim.setup()
    assert [op for op, _, _ in up.seen] == ["validate", "configure"]
    assert [op for op, _, _ in lo.seen] == ["validate", "configure"]
    declared = up.configure(MODEL, up.seen[-1][2]).interface
    assert declared is not None
    for op, _, spec in lo.seen:  # the lower got the upper's points, both times
        assert spec is not None and spec.interface is not None, op
        assert np.array_equal(spec.interface.coordinates, declared.coordinates)
        assert spec.interface.element == declared.element
    for _, _, spec in up.seen:  # the upper declares; it is told nothing
        assert spec.interface is None
    result = sim.run()
    assert result.record.n_done == 10


def test_a_bad_model_is_refused_by_validate_before_any_session_starts():
    up, lo = Spy(), Spy()
    sim = _sim(up, lo, models={"upper": MODEL, "lower": {**MODEL, "k2": -1.0}})
    with pytest.raises(RemoteSetupError) as info:
        sim.setup()
    err = info.value
    assert err.op == "validate" and err.server == "lower"
    assert err.code == ErrorCode.INVALID_ARGUMENT and err.details["field"] == "model.k2"
    # Nothing was configured: no server holds a session for a run that cannot start.
    assert [op for op, _, _ in up.seen + lo.seen] == ["validate", "validate"]


def test_a_solver_without_validation_is_checked_by_its_configure():
    up, lo = NoValidation(), Spy()
    sim = _sim(up, lo, models={"upper": {**MODEL, "m1": 0.0}, "lower": MODEL})
    with pytest.raises(RemoteSetupError) as info:
        sim.setup()
    assert info.value.op == "configure" and info.value.details["field"] == "model.m1"
    assert [op for op, _, _ in lo.seen] == ["validate"]  # checked, never configured
