"""Ctrl-C during ``railcosim oscillator``: servers stopped, results file marked "interrupted"."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py


def children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(x) for x in (task / "children").read_text().split()}
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_ctrl_c_stops_servers_and_marks_the_file(tmp_path):
    path = tmp_path / "run.h5"
    proc = subprocess.Popen(
        [sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING",
         "oscillator", "--t-end", "1000", "-H", "1e-3", "-o", str(path), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 60
        kids: set[int] = set()
        while time.monotonic() < deadline:  # running: both servers up, file started
            kids = children(proc.pid)
            if len(kids) >= 2 and path.exists():
                break
            time.sleep(0.1)
        assert len(kids) >= 2 and path.exists(), proc.stderr.read() if proc.poll() else kids
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    for pid in kids:
        assert not alive(pid), f"server {pid} still running after Ctrl-C"
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "interrupted"
        assert f["time"].shape[0] >= 1
