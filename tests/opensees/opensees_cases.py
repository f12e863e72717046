"""Shared cases of the OpenSees soil tests (imported by name: pytest puts this folder on
sys.path; no conftest.py and no __init__.py, as in the other test folders).

The OpenSees server runs in its own process (``python -m examples.opensees_soil``,
as a third party's would) and is driven over the protocol. OpenSees is never run
inside the pytest process: MKL (loaded by pypardiso for the built-in soil's HHT)
and OpenSees' SparseSPD solver crash each other in one process (segfault,
measured).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SERVER_ARGV = [sys.executable, "-m", "examples.opensees_soil", "--log-level", "WARNING"]

XT = ("x-t", "lower", ("ballast_force",), ("ground_motion",))
XX = ("x-x", "lower", ("sleeper_motion",), ("ground_motion", "soil_ballast_force"))


def _opensees_problem() -> str | None:
    """Why OpenSeesPy cannot run here, or None. Checked in a subprocess: a failing
    import of its shared library (missing libblas3/liblapack3) can abort the process."""
    if importlib.util.find_spec("openseespy") is None:
        return "OpenSeesPy is not installed (pip install 'railcosim[opensees]')"
    proc = subprocess.run(
        [sys.executable, "-c", "import openseespy.opensees as ops; ops.wipe()"],
        capture_output=True, text=True, timeout=60,
    )
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no message"]
        return (f"OpenSeesPy does not load ({tail[0]}); on Debian/Ubuntu it needs "
                "apt-get install libblas3 liblapack3")
    return None


_PROBLEM = _opensees_problem()

#: Mark for every test that starts the OpenSees server.
needs_opensees = pytest.mark.skipif(_PROBLEM is not None, reason=_PROBLEM or "")


def spawn_opensees(*extra: str, log_file: Path | None = None):  # type: ignore[no-untyped-def]
    """The OpenSees soil server in its own process, from the repository root."""
    from railcosim.protocol.testing import spawn_server

    return spawn_server([*SERVER_ARGV, *extra], timeout=120.0, cwd=ROOT, log_file=log_file)


#: The small box of these tests: soft soil (Table 3), 0.6 m elements as in the CI scenario,
#: on a box small enough for the CI budget: 5 points -> 15 x 9 x 7 nodes, 2835 DOF.
BOX = {"element_size": 0.6, "margin_x": 2.4, "half_width": 4.8, "depth": 3.6}
RECEIVERS = {"distances": [0.0, 1.2, 2.4, 3.6]}
BALLAST = {"stiffness": 25.5e6, "damping": 40e3}  # paper Table 2


def small_model(**analysis: Any) -> dict[str, Any]:
    """The small box in the OpenSees soil's own schema (``analysis``: its HHT-alpha)."""
    model: dict[str, Any] = {"material": "soft", "box": dict(BOX),
                             "receivers": dict(RECEIVERS)}
    if analysis:
        model["analysis"] = analysis
    return model


def builtin_model(model: Mapping[str, Any] | None = None, **integrator: Any) -> dict[str, Any]:
    """An OpenSees-schema ``model`` (default: :func:`small_model`'s) translated to the
    built-in soil's schema (a scenario's [soil] section for it, plus the receivers):
    ``box`` is its ``mesh``, ``footprint`` the same key; ``integrator``
    (default: its HHT-alpha) replaces ``analysis``."""
    model = small_model() if model is None else model
    out: dict[str, Any] = {k: v for k, v in model.items() if k in ("material", "receivers")}
    if "box" in model:
        out["mesh"] = dict(model["box"])
    if "footprint" in model:
        out["footprint"] = dict(model["footprint"])
    out["integrator"] = integrator or {"kind": "hht"}
    return out


def interface(n: int, spacing: float = 0.6) -> Any:
    """``n`` coupling sleepers ``spacing`` apart, x = 0 at the middle one, with the paper's
    ballast element: what the vehicle server declares."""
    from railcosim.protocol.solver import Interface

    coords = np.zeros((n, 3))
    coords[:, 0] = (np.arange(n) - (n - 1) / 2.0) * spacing
    return Interface(coords, kind="sleeper", spacing=spacing, element=dict(BALLAST))


def moving_load(positions: np.ndarray, *, speed: float = 40.0, width: float = 1.5,
                force: float = 5e4, x0: float = -2.4) -> Callable[[float], np.ndarray]:
    """Ballast forces (N, downward) of a wheel load passing at ``speed``: each sleeper
    carries force * exp(-((x_i - x0 - speed t) / width)^2) (the track spreads the
    wheel's load over a few sleepers)."""
    xs = np.asarray(positions, dtype=float)

    def at(t: float) -> np.ndarray:
        return force * np.exp(-(((xs - x0 - speed * t) / width) ** 2))

    return at


def coupling(spec: tuple, n: int | None = None) -> Any:
    """The CouplingSpec ``spec``, carrying the interface of ``n`` sleepers when given."""
    from railcosim.protocol.solver import CouplingSpec

    return CouplingSpec(*spec, interface=None if n is None else interface(n))


def run_endpoint(ep: Any, model: Mapping[str, Any], spec: tuple, inputs: Callable[[float], Any],
                 n_steps: int, H: float, n: int = 5) -> dict[str, np.ndarray]:
    """configure (with the interface of ``n`` sleepers), initialize, ``n_steps`` ZOH steps
    with ``inputs(t)``, finalize; the outputs of every step stacked (receiver samples
    concatenated)."""
    name = spec[2][0]
    ep.configure(dict(model), coupling(spec, n))
    ep.initialize(0.0)
    out: dict[str, list[np.ndarray]] = {}
    for k in range(n_steps):
        t = k * H
        rep = ep.step(t, H, {name: np.asarray(inputs(t))[None, ...]})
        for key, a in rep.arrays.items():
            out.setdefault(key, []).append(np.array(a))
    ep.finalize()
    return {k: np.concatenate(v) if k.startswith("receiver") else np.stack(v)
            for k, v in out.items()}


def builtin(model: Mapping[str, Any], spec: tuple, inputs: Callable[[float], Any],
            n_steps: int, H: float, n: int = 5) -> dict[str, np.ndarray]:
    """The same run on the built-in soil (``model`` in its schema), in this process
    (through the runtime)."""
    from railcosim.protocol.local import LocalEndpoint
    from railcosim.soil_server.solver import SoilSolver

    ep = LocalEndpoint(SoilSolver(), "soil")
    ep.hello()
    return run_endpoint(ep, model, spec, inputs, n_steps, H, n)


def client(endpoint: str, step_timeout: float = 120.0) -> Any:
    from railcosim.protocol.client import SolverClient, Timeouts

    c = SolverClient(endpoint, "opensees-soil", timeouts=Timeouts(step=step_timeout))
    c.hello()
    return c


def ppv(receiver_velocity: np.ndarray) -> np.ndarray:
    """PPV of each receiver: max |v_z| over the samples (paper Eq. 6b)."""
    return np.abs(receiver_velocity[:, :, 2]).max(axis=0)


def relative_error(a: np.ndarray, ref: np.ndarray) -> float:
    """max |a - ref| / max |ref|."""
    return float(np.max(np.abs(a - ref)) / np.max(np.abs(ref)))


