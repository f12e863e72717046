"""railcosim.railway.jobs (the study's process pool) and the study's retry of a failed run.

Jobs are tiny Python processes that record when they start and end, so the
tests check what the scheduler promises: never more than ``parallel`` at once,
every exit status returned, a failed job started again by the study's retry,
and on an interrupt no job left running.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
from railcosim.master.interrupts import RunInterrupted, interrupt_signals
from railcosim.railway.jobs import Job, run_jobs
from railcosim.railway.study import _execute

PY = sys.executable


def _job(tmp_path: Path, name: str, code: str) -> Job:
    return Job(name, (PY, "-c", code), tmp_path / f"{name}.log")


def _timed(tmp_path: Path, name: str, seconds: float, rc: int = 0) -> Job:
    stamp = tmp_path / f"{name}.times"
    pid = tmp_path / f"{name}.pid"
    code = (f"import os, time, sys; open({str(pid)!r}, 'w').write(str(os.getpid())); "
            f"t0 = time.time(); time.sleep({seconds}); "
            f"open({str(stamp)!r}, 'w').write(f'{{t0}} {{time.time()}}'); sys.exit({rc})")
    return _job(tmp_path, name, code)


def test_at_most_parallel_at_once_and_every_status(tmp_path):
    jobs = [_timed(tmp_path, f"j{i}", 0.4, rc=i % 2) for i in range(5)]
    ended = []
    status = run_jobs(jobs, 2, on_done=lambda j, rc, w: ended.append((j.name, rc)), poll=0.02)
    assert status == {f"j{i}": i % 2 for i in range(5)}
    assert sorted(ended) == sorted(status.items())
    spans = [tuple(map(float, (tmp_path / f"j{i}.times").read_text().split()))
             for i in range(5)]
    for t, _ in spans:  # at any job's start, at most 2 jobs (itself included) are running
        assert sum(1 for a, b in spans if a <= t < b) <= 2
    assert max(b for _, b in spans) - min(a for a, _ in spans) >= 3 * 0.4 - 0.05  # 3 waves


def test_study_retry_starts_a_failed_run_again(tmp_path, capsys):
    marker = tmp_path / "failed-once"
    code = (f"import pathlib, sys; p = pathlib.Path({str(marker)!r}); "
            "ok = p.exists(); p.touch(); print('lost connection' if not ok else 'fine'); "
            "sys.exit(0 if ok else 1)")
    flaky = _job(tmp_path, "flaky", code)
    steady = _job(tmp_path, "steady", "print('ok')")
    status = _execute([flaky, steady], 2, retries=1)
    assert status == {"flaky": 0, "steady": 0}
    out = capsys.readouterr().out
    assert "flaky: starting again (attempt 2) after: lost connection" in out
    assert (tmp_path / "flaky.log.1").read_text().strip() == "lost connection"
    assert (tmp_path / "flaky.log").read_text().strip() == "fine"
    # Without retries the failure stands.
    marker.unlink()
    assert _execute([_job(tmp_path, "flaky2", code)], 1, retries=0) == {"flaky2": 1}


def test_a_restart_runs_over_its_own_file_and_bad_usage_is_not_retried(tmp_path, capsys):
    argv_file = tmp_path / "argv"
    code = (f"import pathlib, sys; p = pathlib.Path({str(argv_file)!r}); "
            "seen = p.exists(); p.write_text(' '.join(sys.argv[1:])); sys.exit(0 if seen else 1)")
    job = Job("run", (PY, "-c", code), tmp_path / "run.log", again=("--overwrite",))
    assert job.restart().argv == (*job.argv, "--overwrite") and job.restart().restart() == \
        job.restart()
    assert _execute([job], 1, retries=1) == {"run": 0}
    assert argv_file.read_text() == "--overwrite"  # the retry may replace the failed file
    refused = _job(tmp_path, "refused", "import sys; print('already exists'); sys.exit(2)")
    assert _execute([refused], 1, retries=3) == {"refused": 2}
    assert "starting again" not in capsys.readouterr().out.split("refused:")[-1]


def test_interrupt_stops_every_running_job(tmp_path):
    jobs = [_timed(tmp_path, f"long{i}", 60.0) for i in range(2)]
    started: list[int] = []

    def interrupt_soon() -> None:
        time.sleep(1.0)
        import _thread

        _thread.interrupt_main()

    threading.Thread(target=interrupt_soon, daemon=True).start()
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_jobs(jobs, 2, on_done=lambda j, rc, w: started.append(rc), grace=5.0)
    # Both were stopped at once by the SIGINT they were sent (no 60 s sleep finished)
    # and reaped: their pids are gone.
    assert time.monotonic() - t0 < 10.0
    assert not any((tmp_path / f"long{i}.times").exists() for i in range(2))
    for i in range(2):
        pid = int((tmp_path / f"long{i}.pid").read_text())
        assert not Path(f"/proc/{pid}").exists()


def test_sigterm_is_passed_on_to_every_running_job(tmp_path):
    got = [tmp_path / f"got{i}" for i in range(2)]
    code = ("import signal, sys, time\n"
            "def stop(s, f):\n"
            "    open(sys.argv[1], 'w').write(str(s)); sys.exit(0)\n"
            "signal.signal(signal.SIGTERM, stop); signal.signal(signal.SIGINT, stop)\n"
            "time.sleep(60)\n")
    jobs = [Job(f"long{i}", (PY, "-c", code, str(got[i])), tmp_path / f"long{i}.log")
            for i in range(2)]
    threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
    t0 = time.monotonic()
    with interrupt_signals(), pytest.raises(RunInterrupted) as info:
        run_jobs(jobs, 2, grace=5.0)
    assert info.value.signum == signal.SIGTERM
    assert time.monotonic() - t0 < 10.0
    assert [p.read_text() for p in got] == [str(int(signal.SIGTERM))] * 2


def test_study_progress_weighs_the_time_left_by_macro_steps():
    import io

    from railcosim.railway.study import StudyProgress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    steps = {"a": 100, "b": 100, "c": 200, "d": 200}
    sp = StudyProgress(list(steps), 2, steps, stream=Tty(), columns=80)
    assert math.isnan(sp.eta({"a": 1.0, "b": 1.0}))  # nothing done: not known
    sp.finished("a", 10.0)  # 0.1 s a step
    # b has run 5 s (50 of its steps): 450 steps left at 0.1 s over 2 at once.
    assert sp.eta({"b": 5.0}) == pytest.approx(22.5, rel=1e-12)
    lines = sp.lines({"b": 5.0, "c": 1.0}, 80)
    assert lines[0].startswith("study [") and "1/4 runs" in lines[0] and "ETA 00:" in lines[0]
    assert lines[1:] == ["  b: running 00:05", "  c: running 00:01"]
    assert all(len(ln) <= 79 for ln in lines)
    # The monolithic reference, of no known step count, weighs as the mean run.
    sp = StudyProgress(["a", "soft-monolithic"], 1, {"a": 100})
    assert sp.steps["soft-monolithic"] == 100.0


def test_run_jobs_reports_the_running_jobs_on_each_tick(tmp_path):
    seen = []
    jobs = [Job(f"j{i}", (sys.executable, "-c", "import time; time.sleep(0.6)"),
                tmp_path / f"j{i}.log") for i in range(2)]
    status = run_jobs(jobs, 2, on_tick=lambda running: seen.append(dict(running)), poll=0.1)
    assert status == {"j0": 0, "j1": 0}
    assert any(set(s) == {"j0", "j1"} for s in seen)
    assert all(t >= 0.0 for s in seen for t in s.values())
    assert seen[-1] == {}  # the last tick: nothing running
