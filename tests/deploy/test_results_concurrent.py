"""Results files are never lost: not overwritten unasked, never written by two runs at once.

Real ``railcosim oscillator`` processes (each spawning its two servers) given the same
``-o``:

* a file already there — even one that is no results file — is refused: exit 2 before
  any server starts, the message names the file, says it exists and names
  ``--overwrite``; the file is untouched;
* two runs started together on one path: one writes it, the other is refused at once
  (exit 2), also when both say ``--overwrite`` (the first holds the file's lock while it
  writes); the file is the first run's, complete and readable;
* once the first has finished, ``--overwrite`` replaces its file.
"""

from __future__ import annotations

import subprocess
import time

import h5py
import pytest
from deploy_support import (
    new_tag,
    railcosim_argv,
    run_cli,
    tagged_env,
    wait_no_tagged_processes,
)

SPAWNED = "spawned"  # railcosim.master.servers logs "spawned <name> server at ..." (INFO)


def _args(path, *extra, t_end="3"):
    return ["--log-level", "INFO", "oscillator", "--t-end", t_end, "-H", "1e-3",
            "--no-progress", "-o", str(path), *extra]


def test_an_existing_file_that_is_no_results_file_is_refused_and_kept(tmp_path):
    path = tmp_path / "notes.h5"
    path.write_text("two weeks of hand-written notes\n")
    r = run_cli(_args(path), tag=new_tag(), timeout=60)
    assert r.returncode == 2, r.stderr
    assert f"{path} already exists: not overwritten" in r.stderr and "--overwrite" in r.stderr
    assert SPAWNED not in r.stderr  # refused before any server started
    assert path.read_text() == "two weeks of hand-written notes\n"


@pytest.mark.parametrize("overwrite", [False, True])
def test_two_runs_on_one_file_one_writes_it_the_other_is_refused(tmp_path, overwrite):
    path = tmp_path / "run.h5"
    extra = ("--overwrite",) if overwrite else ()
    tag = new_tag()
    first = subprocess.Popen([*railcosim_argv(), *_args(path, *extra)],
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=tagged_env(tag))
    try:
        deadline = time.monotonic() + 60
        while not path.exists():  # claimed: the first run holds it from here on
            assert first.poll() is None and time.monotonic() < deadline, first.stderr.read()
            time.sleep(0.01)
        second = run_cli(_args(path, *extra), tag=tag, timeout=60)
        _, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0, err
    assert second.returncode == 2, second.stderr
    why = "is being written by another run" if overwrite else "already exists"
    assert f"{path} {why}" in second.stderr, second.stderr
    assert SPAWNED not in second.stderr
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed" and f["time"].shape == (3001,)
    # The first run is done: asked to, a new run replaces its file.
    again = run_cli(_args(path, "--overwrite", t_end="1"), tag=tag, timeout=60)
    assert again.returncode == 0, again.stderr
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed" and f["time"].shape == (1001,)
    assert wait_no_tagged_processes(tag) == []
