"""Helpers shared by the deployment tests: a master CLI subprocess, log and results checks."""

from __future__ import annotations

import re
import subprocess
import time
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np
from conftest import railcosim_argv, tagged_env

from protocol.client import SolverClient, Timeouts

H = 1e-3  # the macro step of every run here

FAILURE = re.compile(
    r"server '(?P<server>[^']+)', at (?P<endpoint>\S+), op '(?P<op>[^']+)', "
    r"macro step (?P<step>\d+)"
)


def log_time(text: str, needle: str) -> float:
    """Unix time of the first log line containing ``needle`` (logging's asctime, local)."""
    for line in text.splitlines():
        if needle in line:
            stamp = " ".join(line.split()[:2])
            return datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()
    raise AssertionError(f"no log line with {needle!r} in:\n{text[-3000:]}")


def wait_for_log(path: Path, needle: str, timeout: float = 10.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace")
        if needle in text:
            return text
        time.sleep(0.05)
    raise AssertionError(f"{needle!r} not logged within {timeout} s:\n{path.read_text()[-3000:]}")


class Master:
    """``railcosim oscillator [--upper --lower]`` as a subprocess, stderr to a file.

    ``prefix`` goes in front of the command (``ip netns exec NS`` for another host).
    The run is long (``t_end``): the tests here interrupt it.
    """

    def __init__(
        self,
        tmp: Path,
        tag: str,
        upper: str | None,
        lower: str | None,
        *extra: str,
        prefix: tuple[str, ...] = (),
        t_end: float = 100.0,
    ):
        self.results = tmp / "run.h5"
        self.stderr_path = tmp / "master.log"
        args = ["--log-level", "INFO", "oscillator", "--t-end", str(t_end), "-H", str(H)]
        args += ["--scheme", "jacobi", "--order", "1", "--no-progress", "-o", str(self.results)]
        if upper is not None:
            args += ["--upper", upper, "--lower", lower]
        with open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen(
                [*prefix, *railcosim_argv(), *args, *extra],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
                env=tagged_env(tag),
            )

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def wait(self, timeout: float = 30.0) -> tuple[int, float]:
        """(exit status, unix time of the exit as seen by polling every 10 ms)."""
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None:
            if time.monotonic() > deadline:
                raise AssertionError(f"master still running after {timeout} s:\n{self.stderr}")
            time.sleep(0.01)
        return self.proc.returncode, time.time()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def wait_running(endpoint: str, min_t: float = 0.02, timeout: float = 60.0) -> float:
    """Ping ``endpoint`` (as another peer) until its solver is RUNNING at t >= min_t."""
    deadline = time.monotonic() + timeout
    with SolverClient(endpoint, "probe", timeouts=Timeouts(default=2.0)) as probe:
        while time.monotonic() < deadline:
            r = probe.ping().result
            if r["state"] == "RUNNING" and (r["t"] or 0.0) >= min_t:
                return float(r["t"])
            time.sleep(0.02)
    raise AssertionError(f"{endpoint} not running at t >= {min_t} within {timeout} s")


def check_failure(master: Master, server: str, endpoint: str) -> int:
    """The master failed naming server, endpoint, op 'step' and a step; returns that step."""
    m = FAILURE.search(master.stderr)
    assert m is not None, master.stderr
    assert "co-simulation failed" in master.stderr and "partial results in" in master.stderr
    assert (m["server"], m["endpoint"], m["op"]) == (server, endpoint, "step"), m.groupdict()
    return int(m["step"])


def check_results(path: Path, n_done: int, status: str = "failed: ") -> None:
    """Readable, with exactly the n_done completed steps, finite, on the macro grid."""
    with h5py.File(path, "r") as f:
        assert str(f.attrs["status"]).startswith(status), f.attrs["status"]
        t = f["time"][()]
        assert t.shape == (n_done + 1,)
        assert np.allclose(t, H * np.arange(n_done + 1), rtol=0, atol=1e-12)
        for role, var in (("upper", "sleeper_motion"), ("lower", "ground_motion")):
            x = f[f"outputs/{role}/{var}"][()]
            assert x.shape[0] == n_done + 1 and np.isfinite(x).all()
        assert f["inputs/lower/ballast_force"].shape[0] == n_done
