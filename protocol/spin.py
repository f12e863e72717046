"""Spin-then-block waiting for the replies of fast solvers.

Why: a process that blocks (``poll`` with a timeout) lets its CPU go idle,
and on many machines waking an idle CPU is expensive. On the 2-vCPU VM this
project is developed on (nested virtualisation, ``cpuidle`` driver none: an
idle vCPU halts at once) a blocked master pays roughly 100-300 us per reply
just to be woken, more than a no-op solver takes to answer
(bench/bench_wakeup.py measures it; figures in docs/performance.md). On
bare metal the cost is a few microseconds; either way a master that keeps
its CPU busy for the short time a fast solver needs answers sooner.

What: before it blocks, a client polls its socket without waiting, yielding
the CPU between polls (``sched_yield``: any runnable process on that CPU,
a solver included, runs first; nothing is starved), for at most
:attr:`SpinWait.budget` seconds. Only for solvers that are fast: each client
keeps a running estimate of its server's reply latency
(:class:`LatencyEstimate`, updated from every reply, whether it spun or not)
and spins only while that estimate is within the budget. A soil step of
9 ms never spins; a vehicle step of 1 ms or a no-op server does. The cost
is bounded by the budget per request and paid only where it buys latency;
``SpinWait(0)`` turns it off (shared nodes whose CPU accounting matters).

Slow solvers: wake up early. Blocking on a reply that takes 10 ms costs the
same wake-up when it lands, on the critical path. So for a server whose
estimate exceeds the budget the client blocks only until half a budget
before the reply is due (:meth:`LatencyEstimate.wake_after`: the estimate
minus ``budget / 2``, measured from the send), then spins for up to the
budget, then blocks again: the timer's wake-up happens while the solver is
still computing. A reply that comes sooner is taken at once (the blocking
poll returns for it); one that comes later than the spin only costs the
spin. The CPU spent is bounded by the budget per request, as for fast
servers. With a raw exchange and a 10 ms server this saves a few hundred
microseconds per round trip on a VM whose idle vCPUs halt.

Nothing here changes what is waited for or for how long: deadlines,
heartbeats and the monitor's lost-connection events work as before (the
spin stops at the deadline and the same sockets are serviced).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["DEFAULT_SPIN_BUDGET", "MAX_SPIN_BUDGET", "LatencyEstimate", "SpinWait", "spin"]

#: s: covers a no-op server's or a vehicle step's reply on the development VM.
DEFAULT_SPIN_BUDGET = 2e-3
#: s: beyond this a busy-wait costs more CPU than any wake-up saves.
MAX_SPIN_BUDGET = 0.1

_yield: Callable[[], object] = getattr(os, "sched_yield", None) or (lambda: time.sleep(0))


@dataclass(frozen=True)
class SpinWait:
    """How long a client may busy-wait for a reply before it blocks (s; 0 = never)."""

    budget: float = DEFAULT_SPIN_BUDGET

    def __post_init__(self) -> None:
        b = self.budget
        if isinstance(b, bool) or not isinstance(b, int | float) or not (
            0.0 <= b <= MAX_SPIN_BUDGET
        ):
            raise ValueError(
                f"spin-wait budget must be a number of seconds in [0, {MAX_SPIN_BUDGET}], "
                f"got {b!r}"
            )

    @classmethod
    def checked(cls, budget: object, name: str = "spin_wait") -> SpinWait:
        """A policy from user input; ValueError naming ``name`` if out of range."""
        try:
            return cls(budget)  # type: ignore[arg-type]
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None


class LatencyEstimate:
    """Running estimate of one server's reply latency, and the spin it earns.

    An exponential moving average (weight :attr:`WEIGHT` for the newest
    reply): a few slow replies in a row turn spinning off, a few fast ones on.
    Before the first reply the estimate is unknown and the client spins (the
    first request is the handshake, answered at once).
    """

    WEIGHT = 0.25

    def __init__(self, policy: SpinWait):
        self.policy = policy
        self.typical: float | None = None

    def observe(self, latency: float) -> None:
        if not math.isfinite(latency) or latency < 0.0:
            return
        if self.typical is None:
            self.typical = latency
        else:
            self.typical += self.WEIGHT * (latency - self.typical)

    def budget(self) -> float:
        """Seconds to spin before blocking on the next reply (0 when it would not pay)."""
        b = self.policy.budget
        if b <= 0.0 or (self.typical is not None and self.typical > b):
            return 0.0
        return b

    def wake_after(self) -> float | None:
        """For a server too slow to spin for from the start: seconds after the send at
        which to stop blocking and spin for :attr:`SpinWait.budget` (half a budget before
        the reply is due); None when the client spins at once or never spins."""
        b = self.policy.budget
        t = self.typical
        if b <= 0.0 or t is None or t <= b:
            return None
        return t - 0.5 * b


def spin(done: Callable[[], bool], poll_once: Callable[[], None], budget: float,
         deadline: float) -> None:
    """Call ``poll_once`` (which must not block) until ``done()``, ``budget`` s or ``deadline``.

    ``deadline`` is a :func:`time.monotonic` instant. The CPU is yielded
    between polls.
    """
    if budget <= 0.0:
        return
    end = min(time.monotonic() + budget, deadline)
    while not done():
        poll_once()
        if done() or time.monotonic() >= end:
            return
        _yield()
