"""Create the project's own virtual environment (.venv) and install the project into it.

Standard library only: it must run on a fresh machine with nothing but
Python >= 3.11 and pip. The install is skipped when .venv already holds an
install of the same pyproject.toml and extras (a stamp file records it).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PYTHON = BIN / ("python.exe" if os.name == "nt" else "python")


def _say(msg: str) -> None:
    print(f"[railcosim setup] {msg}", file=sys.stderr, flush=True)


def ensure_env(extras: str = "") -> Path:
    """Return the venv's python, creating .venv and pip-installing ``.[extras]`` if needed."""
    if sys.version_info < (3, 11):  # noqa: UP036  (the script may run on an old python3)
        sys.exit(f"railcosim needs Python >= 3.11, this is {sys.version.split()[0]}")
    if not PYTHON.exists():
        _say(f"creating {VENV}")
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
    spec = f".[{extras}]" if extras else "."
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    # One stamp per extras set: main_job and run_tests do not undo each other.
    stamp = VENV / f".railcosim-installed-{extras or 'base'}"
    if not stamp.exists() or stamp.read_text().strip() != digest:
        _say(f"installing {spec} into {VENV} (a few minutes the first time)")
        subprocess.run([str(PYTHON), "-m", "pip", "install", "--quiet", "--upgrade", "pip"],
                       check=True, cwd=ROOT)
        subprocess.run([str(PYTHON), "-m", "pip", "install", "--quiet", "-e", spec],
                       check=True, cwd=ROOT)
        stamp.write_text(digest + "\n")
    return PYTHON


def run(argv: list[str]) -> int:
    """Run argv (first item relative to the venv's bin/ when it is a bare name) from ROOT."""
    return subprocess.call(argv, cwd=ROOT)
