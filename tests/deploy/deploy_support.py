"""Helpers shared by the deployment tests (imported by name; fixtures are in conftest.py).

Process tags: every process a test starts carries ``RAILCOSIM_DEPLOY_TAG=<uuid>``
in its environment (children inherit it), so :func:`tagged_processes` can prove
that none is left behind: it scans ``/proc/*/environ`` for the tag. Also: the
railcosim CLI as a subprocess (:class:`Master`, :func:`run_cli`), log-time and
results-file checks, CURVE key rings, servers started in parallel.
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import subprocess
import sys
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np
from railcosim.protocol.client import SolverClient, Timeouts

HERE = Path(__file__).parent
ROOT = HERE.parents[1]  # the repository

PY = sys.executable
OSC_ARGV = [PY, "-m", "railcosim.oscillator_server", "--log-level", "INFO"]
TAG_VAR = "RAILCOSIM_DEPLOY_TAG"


def railcosim_argv() -> list[str]:
    """The installed ``railcosim`` script beside this interpreter, else ``python -c``."""
    script = Path(PY).with_name("railcosim")
    if script.exists():
        return [str(script)]
    return [PY, "-c", "import sys; from railcosim.railway.cli import main; sys.exit(main())"]


def tagged_env(tag: str) -> dict[str, str]:
    return {**os.environ, TAG_VAR: tag}


def new_tag() -> str:
    return uuid.uuid4().hex


def tagged_processes(tag: str) -> list[int]:
    """PIDs of live (not zombie) processes whose environment holds ``TAG_VAR=tag``."""
    needle = f"{TAG_VAR}={tag}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if needle not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue  # gone meanwhile, or not ours to read
        if state != "Z":
            found.append(int(entry.name))
    return found


def wait_no_tagged_processes(tag: str, timeout: float = 5.0) -> list[int]:
    """Wait until no process carries ``tag``; the survivors after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        left = tagged_processes(tag)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.05)


def free_port() -> int:
    """A loopback TCP port free right now (a test that restarts a server needs a fixed one)."""
    with contextlib.closing(socket.socket()) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class KeyRing:
    """CURVE keys of a small deployment: two servers, one admitted master, one intruder."""

    root: Path
    clients: Path  # the servers' allowed-clients directory (master.key only)

    def secret(self, name: str) -> Path:
        return self.root / f"{name}.key_secret"

    def public(self, name: str) -> Path:
        return self.root / f"{name}.key"

    def master_secret(self) -> Path:
        return self.clients / "master.key_secret"


def run_cli(args: list[str], *, tag: str, timeout: float = 120.0, **kw):
    """Run ``railcosim ARGS`` to completion (bounded), capturing its output."""
    return subprocess.run(
        [*railcosim_argv(), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=tagged_env(tag),
        stdin=subprocess.DEVNULL,
        **kw,
    )


def spawn_all(stack: contextlib.ExitStack, starts: list) -> list:
    """Enter several ``spawn_server(...)`` context managers at once (their imports dominate).

    Returns their ``(endpoint, Popen)`` in order; every one that started is exited (killed
    and reaped) with ``stack``, also when another failed to start.
    """
    with ThreadPoolExecutor(len(starts)) as pool:
        futures = [pool.submit(cm.__enter__) for cm in starts]
        out, failure = [], None
        for cm, fut in zip(starts, futures, strict=True):
            try:
                out.append(fut.result())
                stack.push(cm)
            except Exception as exc:
                failure = failure or exc
    if failure is not None:
        raise failure
    return out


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
