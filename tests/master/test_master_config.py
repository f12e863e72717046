"""Run configuration: parsed once, unknown keys rejected by name."""

from __future__ import annotations

import pytest
from railcosim.master.config import ConfigError, CosimConfig


def test_exact_step_count_and_times_without_drift():
    c = CosimConfig(t_end=1.0, H=1e-4)
    assert c.n_steps == 10000
    assert c.time(9999) == 9999 * 1e-4  # computed from n, never accumulated
    assert CosimConfig(t_end=0.3, H=0.1).n_steps == 3


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"t_end": 1.0, "H": 0.3}, "integer multiple"),
        ({"t_end": 1.0, "H": -0.1}, "config.H"),
        ({"t_end": 0.0, "H": 0.1}, "config.t_end"),
        ({"t_end": 1.0, "H": 0.1, "coupling": "x-y"}, "config.coupling"),
        ({"t_end": 1.0, "H": 0.1, "scheme": "newton"}, "config.scheme"),
        ({"t_end": 1.0, "H": 0.1, "order": 3}, "config.order"),
        ({"t_end": 1.0, "H": 0.1, "order": 1.0}, "config.order"),
        ({"t_end": 1.0, "H": 0.1, "first": "soil"}, "config.first"),
        ({"t_end": 1.0, "H": 0.1, "models": {"middle": {}}}, "config.models.middle"),
        ({"t_end": float("nan"), "H": 0.1}, "config.t_end"),
    ],
)
def test_bad_values_are_named(kw, match):
    with pytest.raises(ConfigError, match=match):
        CosimConfig(**kw)


def test_unknown_key_is_rejected_by_name():
    with pytest.raises(ConfigError, match=r"config\.dt: unknown key"):
        CosimConfig.from_mapping({"t_end": 1.0, "H": 0.1, "dt": 0.1})
    with pytest.raises(ConfigError, match=r"config\.H: required"):
        CosimConfig.from_mapping({"t_end": 1.0})


def test_frozen_and_round_trips():
    c = CosimConfig.from_mapping({"t_end": 1.0, "H": 0.25, "models": {"upper": {"a": 1}}})
    with pytest.raises(AttributeError):
        c.H = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        c.models["upper"]["a"] = 2  # type: ignore[index]
    assert CosimConfig.from_mapping(c.to_mapping()) == c
    assert c.models["lower"] == {}
