#!/usr/bin/env python3
"""What packing a reply's arrays into one frame saves (protocol 1.1, PROTOCOL.md §4.1).

Run by hand (not a test)::

    python bench/bench_packed.py [--scalars 7 30] [--messages 3000]

A reply shaped like the vehicle server's step reply (ballast_force: 81
floats, sleeper_motion: 81 x 2, plus N one-element monitor outputs; N = 7 is
the vehicle's) goes from a ROUTER to a DEALER over TCP loopback in one
process, once one frame per array (protocol 1.0) and once packed, alternating
message by message so a drift of the machine's speed hits both alike. Timed
per message, medians:

* ``encode+send``: :func:`railcosim.protocol.codec.encode_reply` and the server's
  ``send_frames``;
* ``recv+decode``: the client's ``recv_frames`` and ``decode_reply``, once
  the message has arrived (the poll before it is not timed).

The ratio is packed / one frame per array, per row. This is a hot loop:
live, per-message code costs 2-3x as much (docs/performance.md, "Per-message code runs
cold").
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from railcosim.protocol.codec import REPLY_LIMITS, decode_reply, encode_reply
from railcosim.protocol.transport import recv_frames, send_frames


def measure(n_scalars: int, messages: int) -> dict[bool, tuple[float, float]]:
    ctx = zmq.Context()
    router = ctx.socket(zmq.ROUTER)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    dealer = ctx.socket(zmq.DEALER)
    dealer.connect(f"tcp://127.0.0.1:{port}")
    dealer.send_multipart([b"", b"hi"])
    identity = router.recv_multipart()[0]
    rng = np.random.default_rng(1)
    outputs = {"ballast_force": rng.random(81), "sleeper_motion": rng.random((81, 2))}
    outputs.update({f"monitor_{k}": rng.random(1) for k in range(n_scalars)})
    result = {"t": 1e-3, "stats": {"microsteps": 4, "iterations": 0,
                                   "wall_start": 1.0, "wall_end": 1.001}}
    times: dict[bool, tuple[list[float], list[float]]] = {False: ([], []), True: ([], [])}
    try:
        for _ in range(messages):
            for packed in (False, True):
                t0 = time.perf_counter()
                frames = encode_reply(5, "step", result, outputs, pack=packed)
                send_frames(router, [identity, *frames], zmq.NOBLOCK)
                t1 = time.perf_counter()
                if not dealer.poll(5000):
                    raise RuntimeError("no message within 5 s")
                t2 = time.perf_counter()
                reply = decode_reply(recv_frames(dealer), REPLY_LIMITS)
                t3 = time.perf_counter()
                assert len(reply.arrays) == len(outputs)
                times[packed][0].append(t1 - t0)
                times[packed][1].append(t3 - t2)
    finally:
        dealer.close(0)
        router.close(0)
        ctx.term()
    return {p: (statistics.median(a) * 1e6, statistics.median(b) * 1e6)
            for p, (a, b) in times.items()}


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scalars", type=int, nargs="+", default=[7, 30],
                    help="one-element outputs besides the two coupling arrays")
    ap.add_argument("--messages", type=int, default=3000)
    args = ap.parse_args(argv)
    print("== one reply, us per message (medians), hot loop, TCP loopback")
    print(f"{'arrays':>7s} {'':>12s} {'per array':>10s} {'packed':>8s} {'ratio':>6s}")
    for n in args.scalars:
        res = measure(n, args.messages)
        for i, what in enumerate(("encode+send", "recv+decode")):
            plain, packed = res[False][i], res[True][i]
            print(f"{n + 2:7d} {what:>12s} {plain:10.1f} {packed:8.1f} {packed / plain:6.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
