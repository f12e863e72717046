"""Run command lines as subprocesses, a fixed number at a time (the study's runs).

Each :class:`Job` is an argv, extra environment and a log file (stdout and
stderr). :func:`run_jobs` starts the next job as soon as one finishes, so at
most ``parallel`` run at once, and returns every job's exit status. On an
interrupt (or any error) the running jobs get one signal — the interrupt's own,
SIGINT or SIGTERM (:class:`railcosim.master.interrupts.RunInterrupted`), SIGINT
otherwise; a ``railcosim run`` closes its results file, finalizes its sessions
and stops its servers on either — then SIGKILL after ``grace`` seconds, and the
interrupt is re-raised: nothing is left behind. Jobs run in their own session,
so a Ctrl-C at the terminal reaches them only through this one signal (a second
one could cut their clean-up short).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Job", "run_jobs"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Job:
    """One command line; ``again``: the arguments its restart adds (a study's run:
    ``--overwrite``, to run over the results file its failed attempt left)."""

    name: str
    argv: tuple[str, ...]
    log_file: Path
    env: Mapping[str, str] = field(default_factory=dict)
    again: tuple[str, ...] = ()

    def restart(self) -> Job:
        """The same job with :attr:`again` added (once)."""
        extra = tuple(a for a in self.again if a not in self.argv)
        return dataclasses.replace(self, argv=self.argv + extra) if extra else self


def _stop(procs: Mapping[str, subprocess.Popen[bytes]], grace: float,
          signum: int = signal.SIGINT) -> None:
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signum)
    deadline = time.monotonic() + grace
    for p in procs.values():
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_jobs(
    jobs: Sequence[Job],
    parallel: int,
    *,
    on_done: Callable[[Job, int, float], None] | None = None,
    on_tick: Callable[[Mapping[str, float]], None] | None = None,
    grace: float = 20.0,
    poll: float = 0.2,
) -> dict[str, int]:
    """Run ``jobs`` at most ``parallel`` at a time; ``name -> exit status``.

    ``on_done(job, status, wall_seconds)`` is called as each one ends;
    ``on_tick(running)`` every ``poll`` seconds with each running job's name -> its
    seconds so far (a progress display).
    """
    pending = list(jobs)
    running: dict[str, tuple[Job, subprocess.Popen[bytes], float]] = {}
    status: dict[str, int] = {}
    try:
        while pending or running:
            while pending and len(running) < max(1, parallel):
                job = pending.pop(0)
                job.log_file.parent.mkdir(parents=True, exist_ok=True)
                with open(job.log_file, "wb") as out:
                    proc = subprocess.Popen(
                        list(job.argv), stdin=subprocess.DEVNULL, stdout=out,
                        stderr=subprocess.STDOUT, env={**os.environ, **job.env},
                        start_new_session=True,
                    )
                running[job.name] = (job, proc, time.monotonic())
                log.info("started %s (pid %d)", job.name, proc.pid)
            for name, (job, proc, t0) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                del running[name]
                status[name] = rc
                if on_done is not None:
                    on_done(job, rc, time.monotonic() - t0)
            if on_tick is not None:
                now = time.monotonic()
                on_tick({n: now - t0 for n, (_, _, t0) in running.items()})
            if running:
                time.sleep(poll)
    except BaseException as exc:
        signum = getattr(exc, "signum", signal.SIGINT)  # RunInterrupted's, passed on
        _stop({n: p for n, (_, p, _) in running.items()}, grace, signum)
        raise
    return status
