"""Coupling types: consistent links, capability and coupling-point checks.

Parametrised over COUPLING_TYPES, so a new type is checked automatically.
"""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.master.couplings import COUPLING_TYPES, SolverInfo
from railcosim.protocol.errors import CapabilityMismatch
from railcosim.protocol.solver import COUPLING_ROLES
from railcosim.protocol.variables import VARIABLES

TYPES = sorted(COUPLING_TYPES)


def info(role, coupling=None, orders=(0, 1, 2), n=3, pos=None, name=None):
    caps = {
        "name": name or f"solver-{role}",
        "version": "1",
        "coupling": coupling if coupling is not None else {t: ["upper", "lower"] for t in TYPES},
        "input_orders": list(orders),
        "rollback": True,
    }
    return SolverInfo(role, f"srv-{role}", f"tcp://host-{role}:1", caps, n, pos)


@pytest.mark.parametrize("name", TYPES)
def test_links_are_consistent(name):
    ct = COUPLING_TYPES[name]()
    assert name == ct.NAME
    for role in COUPLING_ROLES:
        other = next(r for r in COUPLING_ROLES if r != role)
        assert ct.inputs(role), f"{name}: {role} receives nothing"
        for var in ct.inputs(role):  # every input is an output of the other side
            assert var in ct.outputs(other)
            assert ct.sources(role)[var] == other
        for var in (*ct.inputs(role), *ct.outputs(role)):
            assert var in VARIABLES
        spec = ct.spec(role, 2)
        assert (spec.type, spec.role, spec.input_order) == (name, role, 2)
        assert spec.inputs == ct.inputs(role) and spec.outputs == ct.outputs(role)
        # the energy monitor's terms refer to what this role has
        term = ct.POWER[role]
        for var, where in (term.force, term.velocity):
            assert var in (ct.inputs(role) if where == "input" else ct.outputs(role))
    # both sides see the ground motion: the vehicle always receives it (paper Eq. 3a, 5a)
    assert "ground_motion" in ct.inputs("upper")


def test_paper_variables():
    assert COUPLING_TYPES["x-t"]().inputs("lower") == ("ballast_force",)
    assert COUPLING_TYPES["x-x"]().inputs("lower") == ("sleeper_motion",)
    assert "soil_ballast_force" in COUPLING_TYPES["x-x"]().outputs("lower")


@pytest.mark.parametrize("name", TYPES)
def test_mismatch_names_both_sides(name):
    ct = COUPLING_TYPES[name]()
    others = {t: ["upper", "lower"] for t in TYPES if t != name}
    solvers = {"upper": info("upper"), "lower": info("lower", coupling=others, name="soilsim")}
    with pytest.raises(CapabilityMismatch) as ei:
        ct.check_capabilities(solvers, 0)
    msg = str(ei.value)
    assert "srv-upper" in msg and "srv-lower" in msg and "soilsim" in msg
    assert f"cannot play role 'lower' in '{name}'" in msg
    # wrong role only
    solvers["lower"] = info("lower", coupling={name: ["upper"]})
    with pytest.raises(CapabilityMismatch, match="cannot play role 'lower'"):
        ct.check_capabilities(solvers, 0)
    # input order not declared
    solvers["lower"] = info("lower", orders=(0,))
    with pytest.raises(CapabilityMismatch, match="input order 2"):
        ct.check_capabilities(solvers, 2)
    solvers["lower"] = info("lower")
    ct.check_capabilities(solvers, 2)  # everything declared: no error


@pytest.mark.parametrize("name", TYPES)
def test_coupling_points_must_agree(name):
    ct = COUPLING_TYPES[name]()
    with pytest.raises(CapabilityMismatch, match=r"3 coupling points.*has 4"):
        ct.check_points({"upper": info("upper", n=3), "lower": info("lower", n=4)})
    x = np.array([-0.6, 0.0, 0.6])
    ct.check_points({"upper": info("upper", pos=x), "lower": info("lower", pos=x + 1e-9)})
    ct.check_points({"upper": info("upper", pos=x), "lower": info("lower", pos=None)})
    with pytest.raises(CapabilityMismatch, match=r"positions differ.*by up to 0\.01"):
        ct.check_points({"upper": info("upper", pos=x), "lower": info("lower", pos=x + 0.01)})


@pytest.mark.parametrize("name", TYPES)
def test_check_outputs(name):
    ct = COUPLING_TYPES[name]()
    outs = {v: np.zeros((2, *VARIABLES[v].per_point)) for v in ct.outputs("upper")}
    assert ct.check_outputs("upper", outs, 2) is None
    assert "shape" in ct.check_outputs("upper", outs, 3)
    first = ct.outputs("upper")[0]
    del outs[first]
    assert first in ct.check_outputs("upper", outs, 2)


def test_interface_power():
    ct = COUPLING_TYPES["x-t"]()
    f = np.array([2.0, 3.0])
    gm = np.array([[0.0, 5.0], [0.0, -1.0]])
    # upper: own force x received ground velocity = 2*5 + 3*(-1)
    assert ct.interface_power("upper", {"ground_motion": gm}, {"ballast_force": f}) == 7.0
    assert ct.interface_power("lower", {"ballast_force": f}, {"ground_motion": gm}) == 7.0
