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


def small_model(n_coupling: int = 5, **integrator: Any) -> dict[str, Any]:
    """Soft soil (Table 3), 0.6 m elements as in scenarios/ci.toml, on a box small enough
    for the CI budget: 5 sleepers -> 15 x 9 x 7 nodes, 2835 DOF."""
    return {
        "material": "soft",
        "mesh": {"element_size": 0.6, "margin_x": 2.4, "half_width": 4.8, "depth": 3.6},
        "track": {"n_coupling": n_coupling, "spacing": 0.6},
        "receivers": {"distances": [0.0, 1.2, 2.4, 3.6]},
        "integrator": integrator or {"kind": "hht"},
    }


def moving_load(positions: np.ndarray, *, speed: float = 40.0, width: float = 1.5,
                force: float = 5e4, x0: float = -2.4) -> Callable[[float], np.ndarray]:
    """Ballast forces (N, downward) of a wheel load passing at ``speed``: each sleeper
    carries force * exp(-((x_i - x0 - speed t) / width)^2) (the track spreads the
    wheel's load over a few sleepers)."""
    xs = np.asarray(positions, dtype=float)

    def at(t: float) -> np.ndarray:
        return force * np.exp(-(((xs - x0 - speed * t) / width) ** 2))

    return at


def coupling(spec: tuple) -> Any:
    from railcosim.protocol.solver import CouplingSpec

    return CouplingSpec(*spec)


def run_endpoint(ep: Any, model: Mapping[str, Any], spec: tuple, inputs: Callable[[float], Any],
                 n_steps: int, H: float) -> dict[str, np.ndarray]:
    """configure, initialize, ``n_steps`` ZOH steps with ``inputs(t)``, finalize; the
    outputs of every step stacked (receiver samples concatenated)."""
    name = spec[2][0]
    ep.configure(dict(model), coupling(spec))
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
            n_steps: int, H: float) -> dict[str, np.ndarray]:
    """The same run on the built-in soil, in this process (through the runtime)."""
    from railcosim.protocol.local import LocalEndpoint
    from railcosim.soil_server.solver import SoilSolver

    ep = LocalEndpoint(SoilSolver(), "soil")
    ep.hello()
    return run_endpoint(ep, model, spec, inputs, n_steps, H)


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


