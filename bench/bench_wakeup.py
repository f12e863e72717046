#!/usr/bin/env python3
"""What waking a blocked process costs on this machine, and what spin-then-block buys.

Run by hand (not a test)::

    python bench/bench_wakeup.py [--steps 1500] [--repeats 3] [--work-us 150]

A raw ZeroMQ exchange, no railcosim code: one DEALER client and two ROUTER
echo servers (separate processes, loopback), Gauss-Seidel pattern (one
round trip after the other, 162 floats each way). Each side may burn
``--work-us`` of CPU per message before answering or sending (a busy loop:
what a solver's or the master's Python does). Reported per exchange of two
round trips, medians:

* ``idle`` (no work on either side) against ``work`` (work on both: 4 x
  work-us added): the difference minus the work added is what the idle time
  costs. On bare metal it is ~0; on a VM whose idle vCPUs halt it is hundreds
  of microseconds, because a process that blocked long enough for its vCPU
  to halt is woken through the hypervisor.
* the client blocking in ``poll`` against the client spinning (``poll(0)``
  with ``sched_yield``, as :mod:`railcosim.protocol.spin` does) while the servers
  block: the spin keeps the master's vCPU awake.
* servers spinning as well (three processes busy-waiting on two cores,
  yielding). In this raw exchange it helps a little more; in railcosim's
  servers it bought nothing measurable and risks a solver losing its core to
  a spinning neighbour, so the servers block (docs/performance.md).

Also prints the cpuidle driver and governor (``none`` = halt at once).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time
from pathlib import Path

import numpy as np
import zmq


def _busy(us: float) -> None:
    end = time.perf_counter() + us * 1e-6
    while time.perf_counter() < end:
        pass


def _recv(sock: zmq.Socket, mode: str):
    if mode == "block":
        return sock.recv_multipart(copy=False)
    while True:
        try:
            return sock.recv_multipart(zmq.NOBLOCK, copy=False)
        except zmq.Again:
            os.sched_yield()


def _server(endpoint: str, work_us: float, mode: str) -> None:
    ctx = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.linger = 0
    sock.bind(endpoint)
    header, reply = b"\x80" * 120, np.zeros(162)
    while True:
        msg = _recv(sock, mode)
        if len(msg) == 2:  # [identity, b"stop"]
            break
        _busy(work_us)
        sock.send_multipart([msg[0], b"", header, reply], copy=False)
    ctx.destroy(0)


def _client(endpoints: list[str], work_us: float, mode: str, steps: int) -> float:
    ctx = zmq.Context()
    socks = []
    for ep in endpoints:
        s = ctx.socket(zmq.DEALER)
        s.linger = 0
        s.connect(ep)
        socks.append(s)
    time.sleep(0.2)
    header, payload = b"\x80" * 120, np.ones(162)
    times = []
    for _ in range(steps + 100):
        t0 = time.perf_counter()
        for s in socks:
            _busy(work_us)
            s.send_multipart([b"", header, payload], copy=False)
            _recv(s, mode)
        times.append(time.perf_counter() - t0)
    for s in socks:
        s.send_multipart([b"stop"])
    ctx.destroy(0)
    return float(np.median(times[100:]))


def _run(work_us: float, client_mode: str, server_mode: str, steps: int, port: int) -> float:
    eps = [f"tcp://127.0.0.1:{port}", f"tcp://127.0.0.1:{port + 1}"]
    procs = [mp.Process(target=_server, args=(e, work_us, server_mode)) for e in eps]
    for p in procs:
        p.start()
    time.sleep(0.3)
    try:
        return _client(eps, work_us, client_mode, steps)
    finally:
        for p in procs:
            p.join(5)
            if p.is_alive():
                p.kill()


def _cpuidle() -> str:
    base = Path("/sys/devices/system/cpu/cpuidle")
    parts = []
    for name in ("current_driver", "current_governor_ro", "current_governor"):
        f = base / name
        if f.exists():
            parts.append(f"{name}={f.read_text().strip()}")
    return ", ".join(parts) or "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work-us", type=float, default=150.0)
    ap.add_argument("--port", type=int, default=5991)
    a = ap.parse_args()
    w = a.work_us
    cases = [  # (label, work on each side, client wait, server wait)
        ("idle, client blocks", 0.0, "block", "block"),
        (f"work {w:g} us, client blocks", w, "block", "block"),
        (f"work {w:g} us, client spins", w, "spin", "block"),
        (f"work {w:g} us, all spin", w, "spin", "spin"),
    ]
    print(f"cpuidle: {_cpuidle()}; {os.cpu_count()} CPUs")
    print("Gauss-Seidel exchange: two sequential round trips, 162 floats each way; "
          f"medians of {a.repeats} runs x {a.steps} exchanges, interleaved")
    got: dict[str, list[float]] = {c[0]: [] for c in cases}
    for _ in range(a.repeats):
        for label, work, cm, sm in cases:
            got[label].append(_run(work, cm, sm, a.steps, a.port))
    idle = statistics.median(got[cases[0][0]])
    print(f"{'case':>32s} {'us/exchange':>12s} {'minus work':>11s} {'vs idle':>8s}")
    for label, work, _, _ in cases:
        t = statistics.median(got[label])
        added = 4 * work * 1e-6  # two messages, work on both sides of each
        print(f"{label:>32s} {t * 1e6:12.0f} {(t - added) * 1e6:11.0f} "
              f"{(t - added) / idle:8.2f}")
    print("'minus work' above the idle figure = the price of waking from idle "
          "(~0 on bare metal).")


if __name__ == "__main__":
    main()
