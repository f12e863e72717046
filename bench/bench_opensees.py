#!/usr/bin/env python3
"""The built-in soil server against the OpenSees soil server, same meshes, one run.

Run by hand from the repository root (not a test; needs the opensees extra)::

    python bench/bench_opensees.py [--sizes 50e3,200e3] [--steps 10] [--H 1e-3] [--accuracy]
                                   [--local]

For each target size a soft-soil box of 0.6 m elements (the scenarios'
element size; 21 coupling sleepers, proportions about 2 : 1 : 1) is served by
three server processes, each driven over the protocol by a SolverClient with
the same ZOH ballast forces (a 50 kN wheel load passing at 40 m/s):

* ``builtin-explicit``: soil_server as the scenarios run it (central
  differences, its own stable microstep, matrix-free, numba threads);
* ``builtin-hht``: soil_server with HHT-alpha at dt = H (PARDISO);
* ``opensees``: examples/opensees_soil, HHT-alpha at dt = H (SparseSPD).

builtin-hht and opensees integrate the same discrete system with the same
integrator and step: equal accuracy by construction (their outputs agree to
~1e-7, printed); builtin-explicit is the production configuration (PPV
within 5 % of the others, tests/opensees). The first step of the implicit
servers factorises the effective matrix; it is reported on its own
("first step") and left out of the medians. Per macro step: median wall time
(server side, the reply's stats.wall_time), the server's CPU time per step
(/proc/<pid>/stat, all threads, averaged over the timed steps: includes the
request handling), DOF x macro steps per second, and the peak
resident memory of each server. Ratios are taken within the run, against
OpenSees. The machine's other jobs inflate every figure: compare the ratios
of one run, and the CPU column where the load was high.

``--accuracy`` first measures what "equal accuracy" means on the tests' small
box (2835 DOF): the OpenSees server equals the built-in HHT at the same
microstep; against a converged run (H = 0.125 ms), the built-in explicit at
H = 1 ms is about as accurate as HHT (hence OpenSees) at H = 0.5 ms, i.e.
OpenSees needs about two microsteps per 1 ms macro step to match it.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcosim.protocol.client import SolverClient, Timeouts  # noqa: E402
from railcosim.protocol.solver import CouplingSpec, Interface  # noqa: E402
from railcosim.protocol.testing import spawn_server  # noqa: E402

log = logging.getLogger("bench_opensees")

H_ELEM = 0.6
N_COUPLING = 21
#: name -> (server command, integrator kind; None: OpenSees' own HHT-alpha ``analysis``).
SERVERS = {
    "builtin-explicit": (["-m", "railcosim.soil_server"], "explicit"),
    "builtin-hht": (["-m", "railcosim.soil_server"], "hht"),
    "opensees": (["-m", "examples.opensees_soil"], None),
}


def interface(n: int) -> Interface:
    """``n`` sleepers 0.6 m apart with the paper's ballast: what the vehicle declares."""
    coords = np.zeros((n, 3))
    coords[:, 0] = (np.arange(n) - (n - 1) / 2.0) * 0.6
    return Interface(coords, "sleeper", 0.6, {"stiffness": 25.5e6, "damping": 40e3})


def coupling(n: int) -> CouplingSpec:
    return CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",),
                        interface=interface(n))


def soil_model(name: str, box: dict[str, float], receivers: list[float], H: float
               ) -> dict[str, Any]:
    """The model of server ``name`` in its own schema: the built-in soil's ``mesh`` and
    ``integrator``, or the OpenSees soil's ``box`` and ``analysis`` (dt = H)."""
    kind = SERVERS[name][1]
    model: dict[str, Any] = {"material": "soft", "receivers": {"distances": receivers}}
    if kind is None:
        model.update(box={k: v for k, v in box.items() if k != "memory_limit"},
                     analysis={"dt": H})
        if "memory_limit" in box:
            model["memory_limit"] = box["memory_limit"]
    else:
        model.update(mesh=dict(box), integrator={"kind": kind, **({"dt": H} if kind == "hht"
                                                                  else {})})
    return model


def model_for(name: str, n_dofs: float, H: float) -> dict[str, Any]:
    """A box of about ``n_dofs`` DOF: ny = nz = n nodes, nx = 2n (module doc)."""
    n = (n_dofs / 6.0) ** (1.0 / 3.0)
    half_x = (n - 0.5) * H_ELEM  # nx = 2 n_hi + 1 ~ 2n
    zone = 0.5 * (N_COUPLING - 1) * 0.6 + 0.15
    box = {"element_size": H_ELEM, "margin_x": max(half_x - zone, 0.6),
           "half_width": (n - 1) * H_ELEM, "depth": (n - 1) * H_ELEM, "memory_limit": 20e9}
    return soil_model(name, box, [0.0, 1.2, 2.4, 4.8], H)


def ballast_forces(t: float) -> np.ndarray:
    xs = (np.arange(N_COUPLING) - (N_COUPLING - 1) / 2) * 0.6
    return 5e4 * np.exp(-(((xs + 3.0 - 40.0 * t) / 1.5) ** 2))


def _cpu_seconds(pid: int) -> float:
    """utime + stime of process ``pid`` (all its threads), seconds."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _peak_rss(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) * 1024.0
    return math.nan


def _drive(ep: Any, pid: int, name: str, model: dict[str, Any], steps: int,
           H: float) -> dict[str, Any]:
    """configure, initialize, 1 + ``steps`` steps of ``ep`` (served by process ``pid``)."""
    ep.hello()
    w0 = time.perf_counter()
    info = dict(ep.configure(model, coupling(N_COUPLING)).result["info"])
    configure_s = time.perf_counter() - w0
    ep.initialize(0.0)
    walls, outputs = [], []
    first = first_cpu = cpu0 = 0.0
    micro = 0
    for k in range(steps + 1):
        c_before = _cpu_seconds(pid)
        rep = ep.step(k * H, H, {"ballast_force": ballast_forces(k * H)[None, :]})
        wall = float(rep.result["stats"]["wall_time"])
        micro = int(rep.result["stats"]["microsteps"])
        outputs.append(np.array(rep.arrays["ground_motion"]).tolist())
        if k == 0:
            first = wall
            cpu0 = _cpu_seconds(pid)  # CPU ticks are 10 ms: sum over the timed steps
            first_cpu = cpu0 - c_before
        else:
            walls.append(wall)
    cpu_total = _cpu_seconds(pid) - cpu0
    # Below ~10 ticks the CPU figure says nothing: report it as unknown.
    cpu = cpu_total / steps if cpu_total >= 0.1 else math.nan
    rss = _peak_rss(pid)
    ep.finalize()
    dofs = int(info["n_dofs"])
    wall = statistics.median(walls)
    return {
        "server": name, "dofs": dofs, "configure_s": configure_s, "first_step_s": first,
        "first_step_cpu_s": first_cpu, "step_s": wall, "step_cpu_s": cpu, "microsteps": micro,
        "dof_steps_per_s": dofs / wall, "peak_rss_gib": rss / 2**30, "ground_motion": outputs,
    }


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def bench_server(name: str, n_dofs: float, steps: int, H: float) -> dict[str, Any]:
    """One server process driven over the protocol (the normal mode)."""
    argv = SERVERS[name][0]
    with spawn_server([sys.executable, *argv, "--log-level", "WARNING"], timeout=120.0,
                      env=_env(), cwd=ROOT) as (endpoint, proc):
        c = SolverClient(endpoint, name, timeouts=Timeouts(
            step=7200.0, per_op={"configure": 600.0, "initialize": 600.0, "finalize": 60.0}))
        try:
            return _drive(c, proc.pid, name, model_for(name, n_dofs, H), steps, H)
        finally:
            c.close()


def bench_local(name: str, n_dofs: float, steps: int, H: float) -> dict[str, Any]:
    """The same solver in a worker process of its own, through LocalEndpoint (runtime and
    codec, no sockets): for the large OpenSees runs, whose long first step can stall the
    server process' ZeroMQ I/O thread past the 2 s heartbeat on a loaded host."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", name, "--sizes",
           str(n_dofs), "--steps", str(steps), "--H", str(H)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"worker {name} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _worker(name: str, n_dofs: float, steps: int, H: float) -> None:
    from railcosim.protocol.local import LocalEndpoint

    if name == "opensees":
        from examples.opensees_soil.solver import OpenSeesSoilSolver

        solver: Any = OpenSeesSoilSolver()
    else:
        from railcosim.soil_server.solver import SoilSolver

        solver = SoilSolver()
    model = model_for(name, n_dofs, H)
    out = _drive(LocalEndpoint(solver, name), os.getpid(), name, model, steps, H)
    print(json.dumps(out, allow_nan=True))


# ---- accuracy: what "equal accuracy" means here ------------------------------------------

ACCURACY_T = 0.06  # s: the load passes the 5 sleepers of the small box


def _small_model(name: str, H: float) -> dict[str, Any]:
    """tests/opensees' small box: soft soil, 0.6 m elements, 5 sleepers, 2835 DOF."""
    box = {"element_size": H_ELEM, "margin_x": 2.4, "half_width": 4.8, "depth": 3.6}
    return soil_model(name, box, [0.0, 1.2, 2.4, 3.6], H)


def _small_run(ep: Any, name: str, H: float) -> dict[str, np.ndarray]:
    xs = (np.arange(5) - 2) * 0.6
    ep.hello()
    ep.configure(_small_model(name, H), coupling(5))
    ep.initialize(0.0)
    gm, rv = [], []
    for k in range(round(ACCURACY_T / H)):
        f = 5e4 * np.exp(-(((xs + 2.4 - 40.0 * k * H) / 1.5) ** 2))
        rep = ep.step(k * H, H, {"ballast_force": f[None, :]})
        gm.append(np.array(rep.arrays["ground_motion"]))
        rv.append(np.array(rep.arrays["receiver_velocity"]))
    ep.finalize()
    return {"v": np.stack(gm)[:, 2, 1], "ppv": np.abs(np.concatenate(rv)[:, :, 2]).max(axis=0)}


def accuracy_study() -> None:
    """Errors at H = 1 and 0.5 ms against a converged run (H = 0.125 ms) of the same box.

    The OpenSees soil equals the built-in HHT at the same microstep (checked here once
    more, and in tests/opensees), so the HHT rows are the OpenSees server's accuracy.
    """
    from railcosim.protocol.local import LocalEndpoint
    from railcosim.soil_server.solver import SoilSolver

    def builtin(kind: str, H: float) -> dict[str, np.ndarray]:
        return _small_run(LocalEndpoint(SoilSolver(), "soil"), f"builtin-{kind}", H)

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with spawn_server([sys.executable, "-m", "examples.opensees_soil", "--log-level", "WARNING"],
                      timeout=120.0, env=env, cwd=ROOT) as (endpoint, _):
        c = SolverClient(endpoint, "opensees", timeouts=Timeouts(step=600.0))
        try:
            ops = _small_run(c, "opensees", 1e-3)
        finally:
            c.close()
    same = builtin("hht", 1e-3)
    log.info("accuracy (2835 DOF box, 50 kN load passing at 40 m/s, %g s):", ACCURACY_T)
    log.info("  OpenSees vs built-in HHT at dt = H = 1 ms: mid-sleeper velocity max rel. "
             "difference %.2g", np.max(np.abs(ops["v"] - same["v"])) / np.max(np.abs(same["v"])))
    Hf = 1.25e-4
    refs = {"explicit": builtin("explicit", Hf), "hht": builtin("hht", Hf)}
    log.info("  %-26s %16s %14s %s", "run (error vs converged)", "mid-sleeper L2", "peak",
             "PPV at each receiver")
    for H in (1e-3, 5e-4):
        for kind in ("explicit", "hht"):
            r = builtin(kind, H)
            ref = refs[kind]  # the two converged references differ by ~0.6 %
            vr = ref["v"][round(H / Hf) - 1 :: round(H / Hf)]
            l2 = np.linalg.norm(r["v"] - vr) / np.linalg.norm(vr)
            peak = abs(np.abs(r["v"]).max() / np.abs(vr).max() - 1.0)
            err = np.abs(r["ppv"] / ref["ppv"] - 1.0)
            label = f"{'built-in explicit' if kind == 'explicit' else 'HHT (= OpenSees)'} H={H:g}"
            log.info("  %-26s %15.2f%% %13.2f%% %s", label, 100 * l2, 100 * peak,
                     " ".join(f"{100 * e:.2f}%" for e in err))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="50e3,200e3", help="target DOF counts, comma-separated")
    ap.add_argument("--steps", type=int, default=10, help="timed macro steps per server")
    ap.add_argument("--H", type=float, default=1e-3, help="macro step (s)")
    ap.add_argument("--servers", default=",".join(SERVERS), help="which servers, comma-separated")
    ap.add_argument("--accuracy", action="store_true",
                    help="also the accuracy study on a small box (what equal accuracy means)")
    ap.add_argument("--local", action="store_true",
                    help="each solver in a worker process through LocalEndpoint (no sockets)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        _worker(args.worker, float(args.sizes), args.steps, args.H)
        return
    logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stdout)
    log.setLevel(logging.INFO)  # the in-process solvers of --accuracy stay quiet
    log.info("load average at start: %.2f on %d cores (other jobs inflate every figure)",
             os.getloadavg()[0], os.cpu_count() or 1)
    if args.accuracy:
        accuracy_study()
    names = args.servers.split(",")
    for size in (float(s) for s in args.sizes.split(",")):
        rows = {}
        for name in names:
            t0 = time.perf_counter()
            run = bench_local if args.local else bench_server
            rows[name] = run(name, size, args.steps, args.H)
            log.info("  %s done in %.0f s", name, time.perf_counter() - t0)
        _report(rows, args.H)


def _report(rows: dict[str, dict[str, Any]], H: float) -> None:
    any_row = next(iter(rows.values()))
    log.info("\n%d DOF, H = %g s, median of the timed steps:", any_row["dofs"], H)
    log.info("%-17s %9s %11s %10s %10s %9s %13s %10s %9s", "server", "configure",
             "first step", "(CPU)", "step [ms]", "CPU [ms]", "DOF*steps/s", "microsteps",
             "peak GiB")
    for r in rows.values():
        log.info("%-17s %8.1fs %10.2fs %9.2fs %10.1f %9.1f %13.3g %10d %9.2f", r["server"],
                 r["configure_s"], r["first_step_s"], r["first_step_cpu_s"], 1e3 * r["step_s"],
                 1e3 * r["step_cpu_s"], r["dof_steps_per_s"], r["microsteps"],
                 r["peak_rss_gib"])
    ops = rows.get("opensees")
    if ops is None:
        return
    for name, r in rows.items():
        if name == "opensees":
            continue
        gm, ref = np.asarray(r["ground_motion"]), np.asarray(ops["ground_motion"])
        diff = float(np.max(np.abs(gm - ref)) / max(np.max(np.abs(ref)), 1e-300))
        cpu_ratio = ops["step_cpu_s"] / r["step_cpu_s"]
        log.info("%s vs opensees: %.1fx faster per macro step (wall), %.1fx (CPU); "
                 "first step %.1fx; ground motion max rel. difference %.2g (explicit: the "
                 "integrators differ most at the load's onset; accuracy: tests/opensees)",
                 name, ops["step_s"] / r["step_s"], cpu_ratio,
                 ops["first_step_s"] / r["first_step_s"], diff)


if __name__ == "__main__":
    main()
