"""Shared helpers for the deployment tests: key rings, process tags, the railcosim CLI.

Every process a test starts carries ``RAILCOSIM_DEPLOY_TAG=<uuid>`` in its
environment (children inherit it), so :func:`tagged_processes` can prove that
none is left behind: it scans ``/proc/*/environ`` for the tag.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

HERE = Path(__file__).parent
ROOT = HERE.parents[1]  # the repository
sys.path.insert(0, str(HERE))

PY = sys.executable
OSC_ARGV = [PY, "-m", "oscillator_server", "--log-level", "INFO"]
TAG_VAR = "RAILCOSIM_DEPLOY_TAG"


def railcosim_argv() -> list[str]:
    """The installed ``railcosim`` script beside this interpreter, else ``python -c``."""
    script = Path(PY).with_name("railcosim")
    if script.exists():
        return [str(script)]
    return [PY, "-c", "import sys; from master.cli import main; sys.exit(main())"]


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


@pytest.fixture(scope="session")
def keyring(tmp_path_factory) -> KeyRing:
    from protocol.security import generate_keys

    root = tmp_path_factory.mktemp("keys")
    clients = root / "clients"
    for name in ("upper", "lower", "intruder"):
        generate_keys(name, root)
    generate_keys("master", clients)
    # The secret stays beside the public key here for the test's convenience; on real
    # hosts only master.key is copied into each server's clients directory.
    return KeyRing(root, clients)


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
