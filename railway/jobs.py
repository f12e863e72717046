"""Run command lines as subprocesses, a fixed number at a time (the study's runs).

Each :class:`Job` is an argv, extra environment and a log file (stdout and
stderr). :func:`run_jobs` starts the next job as soon as one finishes, so at
most ``parallel`` run at once, and returns every job's exit status. On
Ctrl-C (or any error) the running jobs get one SIGINT — a ``railcosim run``
stops its servers and closes its results file on it — then SIGKILL after
``grace`` seconds, and the interrupt is re-raised: nothing is left behind.
Jobs run in their own session, so a Ctrl-C at the terminal reaches them
only through this one SIGINT (a second one could cut their clean-up short).
"""

from __future__ import annotations

import contextlib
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
    name: str
    argv: tuple[str, ...]
    log_file: Path
    env: Mapping[str, str] = field(default_factory=dict)


def _stop(procs: Mapping[str, subprocess.Popen[bytes]], grace: float) -> None:
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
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
    grace: float = 20.0,
    poll: float = 0.2,
) -> dict[str, int]:
    """Run ``jobs`` at most ``parallel`` at a time; ``name -> exit status``.

    ``on_done(job, status, wall_seconds)`` is called as each one ends.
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
            if running:
                time.sleep(poll)
    except BaseException:
        _stop({n: p for n, (_, p, _) in running.items()}, grace)
        raise
    return status
