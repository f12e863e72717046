"""Create the project's own virtual environment (.venv) and install the project into it.

Standard library only: it must run on a fresh machine with nothing but
Python >= 3.11 and pip. The install is skipped when .venv already holds an
install of the same pyproject.toml and extras (a stamp file records it).

The set-up says one line per phase on stderr ("creating .venv", "installing
railcosim[plots] (log: .venv/install.log)", ...); pip's own output goes to the log
file only. When a phase fails, the log's last lines and its path are printed and the
script exits with pip's status.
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

#: Lines of the log printed when a phase fails.
TAIL_LINES = 40
#: The log of the install, inside the environment it describes.
LOG_NAME = "install.log"


class SetupFailed(SystemExit):
    """A phase of the set-up failed; its exit status is the failed command's."""


def _say(msg: str) -> None:
    print(f"[railcosim setup] {msg}", file=sys.stderr, flush=True)


def _shown(path: Path, root: Path) -> str:
    """``path`` relative to the project root when it is inside it (what a user types)."""
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _tail(log: Path, n: int = TAIL_LINES) -> list[str]:
    try:
        return log.read_text(errors="replace").splitlines()[-n:]
    except OSError:
        return []


def _fail(what: str, status: int, log: Path, root: Path) -> SetupFailed:
    lines = _tail(log)
    print(f"[railcosim setup] {what} failed (exit status {status}); the last {len(lines)} "
          f"lines of {_shown(log, root)}:", file=sys.stderr)
    for line in lines:
        print(f"    {line}", file=sys.stderr)
    print(f"[railcosim setup] the whole log: {log}", file=sys.stderr, flush=True)
    return SetupFailed(status or 1)


def _phase(what: str, argv: list[str], log: Path, root: Path, note: str = "") -> None:
    """Run one command of the set-up with its output appended to ``log``."""
    _say(f"{what} (log: {_shown(log, root)}{note})")
    with log.open("a") as out:
        out.write(f"\n$ {' '.join(argv)}\n")
        out.flush()
        status = subprocess.call(argv, cwd=root, stdout=out, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL)
    if status != 0:
        raise _fail(what, status, log, root)


def ensure_env(extras: str = "", *, root: Path = ROOT) -> Path:
    """Return the venv's python, creating ``root/.venv`` and pip-installing ``.[extras]``
    into it if needed."""
    if sys.version_info < (3, 11):  # noqa: UP036  (the script may run on an old python3)
        sys.exit(f"railcosim needs Python >= 3.11, this is {sys.version.split()[0]}")
    home = root / VENV.name
    python = home / PYTHON.relative_to(VENV)
    log = home / LOG_NAME
    if not python.exists():
        _say(f"creating {_shown(home, root)}")
        try:
            venv.EnvBuilder(with_pip=True, clear=True).create(home)
        except subprocess.CalledProcessError as exc:  # ensurepip, with its output
            log.parent.mkdir(parents=True, exist_ok=True)
            log.write_text(f"$ {exc.cmd}\n{exc.output or ''}")
            raise _fail(f"creating {_shown(home, root)}", exc.returncode, log, root) from None
    spec = f".[{extras}]" if extras else "."
    digest = hashlib.sha256((root / "pyproject.toml").read_bytes()).hexdigest()
    # One stamp per extras set: main_job and run_tests do not undo each other.
    stamp = home / f".railcosim-installed-{extras or 'base'}"
    if not stamp.exists() or stamp.read_text().strip() != digest:
        log.write_text("")
        pip = [str(python), "-m", "pip", "--disable-pip-version-check", "install"]
        _phase("upgrading pip", [*pip, "--upgrade", "pip"], log, root)
        name = f"railcosim[{extras}]" if extras else "railcosim"
        _phase(f"installing {name}", [*pip, "-e", spec], log, root,
               note="; a few minutes the first time")
        stamp.write_text(digest + "\n")
        _say(f"{_shown(home, root)} ready")
    return python


def run(argv: list[str]) -> int:
    """Run argv from ROOT; its exit status."""
    return subprocess.call(argv, cwd=ROOT)
