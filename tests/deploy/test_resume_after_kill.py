"""Acceptance: SIGKILL the master of a real run, `railcosim resume` it, and the results
file holds what the uninterrupted run wrote, bit for bit.

Real processes throughout: `railcosim run scenarios/ci.toml` spawns a vehicle and a soil
server; the master kills itself with SIGKILL after a known macro step (the documented
test hook RAILCOSIM_TEST_KILL_AFTER_STEP of railcosim.master.checkpoint), which takes its
servers down with it (--exit-with-parent) and leaves the results file as a kill leaves
it (status "running", rows after the last checkpoint possibly half written). `railcosim
resume` starts new servers, imports their states and goes on. The reference is an
uninterrupted run of the same scenario without checkpoints: every dataset must be equal
byte for byte, the wall-clock ones (wall_time, wall_start, wall_end, master_wall_time)
excepted, which no two runs share.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from railcosim.master.checkpoint import KILL_AFTER_ENV, checkpoint_path, read_checkpoint

ROOT = Path(__file__).resolve().parents[2]
CI = ROOT / "scenarios" / "ci.toml"
CLI = [sys.executable, "-c", "from railcosim.railway.cli import main; main()",
       "--log-level", "WARNING"]
TIMING = ("wall_time", "wall_start", "wall_end", "master_wall_time")
EVERY, KILL_AT = 40, 150  # checkpoints at 40, 80, 120: the kill loses steps 121..150


def _railcosim(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})}, cwd=ROOT, check=False)


def _datasets(path: Path) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, (o.shape, o.dtype.str, o[()].tobytes()))
                     if isinstance(o, h5py.Dataset) and not n.endswith(TIMING) else None)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("reference") / "ci.h5"
    done = _railcosim("run", str(CI), "-o", str(path), "--no-progress")
    assert done.returncode == 0, done.stderr
    return path


def test_a_killed_run_resumed_writes_the_uninterrupted_run_bit_for_bit(reference, tmp_path):
    path = tmp_path / "ci.h5"
    killed = _railcosim("run", str(CI), "-o", str(path), "--no-progress",
                        "--checkpoint-every", str(EVERY), env={KILL_AFTER_ENV: str(KILL_AT)})
    assert killed.returncode == -signal.SIGKILL, (killed.returncode, killed.stderr)
    ck = read_checkpoint(checkpoint_path(path))
    assert ck.steps == KILL_AT // EVERY * EVERY
    with h5py.File(path, "r", locking=False) as f:
        assert f.attrs["status"] == "running"  # as the kill left it

    resumed = _railcosim("resume", str(path), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    assert "completed (240/240 macro steps)" in resumed.stdout, resumed.stdout
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"
        assert f.attrs["resumed_at_steps"] == f"[{ck.steps}]"
    want, got = _datasets(reference), _datasets(path)
    assert sorted(got) == sorted(want)
    differ = [name for name in want if got[name] != want[name]]
    assert not differ, differ
    assert not checkpoint_path(path).exists()  # the run ended: its checkpoint is gone


def test_resume_refusals_name_what_is_wrong_and_change_nothing(reference, tmp_path):
    # no checkpoint beside a file (a completed run removes its own): usage error, exit 2
    missing = _railcosim("resume", str(reference), "--no-progress")
    assert missing.returncode == 2 and "no checkpoint at" in missing.stderr, missing.stderr
    # a results file that cannot be opened after the kill: named, the checkpoint kept
    path = tmp_path / "ci.h5"
    killed = _railcosim("run", str(CI), "-o", str(path), "--no-progress",
                        "--checkpoint-every", str(EVERY), env={KILL_AFTER_ENV: "50"})
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    path.write_bytes(b"\0" * 4096)  # what a kill mid-write can leave of an HDF5 file
    broken = _railcosim("resume", str(path), "--no-progress")
    assert broken.returncode == 2 and "cannot be opened to resume" in broken.stderr
    assert path.read_bytes() == b"\0" * 4096 and checkpoint_path(path).exists()
    # a checkpoint of another run's file (same name, another run): mismatch, exit 2
    other = tmp_path / "other"
    other.mkdir()
    (other / "ci.h5").write_bytes(reference.read_bytes())
    checkpoint_path(other / "ci.h5").write_bytes(checkpoint_path(path).read_bytes())
    with h5py.File(other / "ci.h5", "r+") as f:
        f.attrs["status"] = "running"
    mismatch = _railcosim("resume", str(other / "ci.h5"), "--no-progress")
    assert mismatch.returncode == 2 and "does not match the checkpoint" in mismatch.stderr
    assert "created at" in mismatch.stderr
