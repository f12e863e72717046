"""The set-up behind the README's two commands (scripts/_env.py) is quiet: one line per
phase on stderr, pip's output in .venv/install.log, and on a failure the log's last 40
lines and its path.

The environment's python is a stand-in script (no download): it prints 100 numbered
lines per call, as pip would, and exits with the status the test asks for.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _env_module():
    spec = importlib.util.spec_from_file_location("railcosim_env_script", ROOT / "scripts/_env.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


FAKE_PYTHON = """#!/bin/sh
echo "call: $*" >> "{calls}"
i=1
while [ $i -le 100 ]; do echo "pip says line $i of $*"; i=$((i + 1)); done
echo "pip complains on stderr" >&2
exit $(cat "{status}")
"""


@pytest.fixture
def project(tmp_path, monkeypatch):
    """A project root with a pyproject.toml and a .venv whose python is the stand-in."""
    if sys.platform == "win32":
        pytest.skip("the stand-in python is a POSIX shell script")
    env = _env_module()
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    status = tmp_path / "status"
    status.write_text("0")

    def make_venv(home: Path) -> None:
        python = home / env.PYTHON.relative_to(env.VENV)
        python.parent.mkdir(parents=True)
        python.write_text(FAKE_PYTHON.format(calls=tmp_path / "calls", status=status))
        python.chmod(0o755)

    class FakeBuilder:
        def __init__(self, **kwargs):
            assert kwargs == {"with_pip": True, "clear": True}

        def create(self, home):
            make_venv(Path(home))

    monkeypatch.setattr(env.venv, "EnvBuilder", FakeBuilder)
    return env, tmp_path, status


def test_the_setup_says_one_line_per_phase_and_logs_pip(project, capfd):
    env, root, _ = project
    python = env.ensure_env("plots", root=root)
    out, err = capfd.readouterr()
    assert out == ""
    assert err.splitlines() == [
        "[railcosim setup] creating .venv",
        "[railcosim setup] upgrading pip (log: .venv/install.log)",
        "[railcosim setup] installing railcosim[plots] (log: .venv/install.log; "
        "a few minutes the first time)",
        "[railcosim setup] .venv ready",
    ]
    assert python == root / ".venv" / env.PYTHON.relative_to(env.VENV)
    log = (root / ".venv/install.log").read_text()
    assert log.count("pip says line") == 200 and "pip complains on stderr" in log
    calls = (root / "calls").read_text().splitlines()
    assert len(calls) == 2 and calls[0].endswith("install --upgrade pip")
    assert calls[1].endswith("install -e .[plots]")
    # Done once: the same pyproject.toml and extras install nothing again, and say nothing.
    env.ensure_env("plots", root=root)
    assert capfd.readouterr() == ("", "")
    assert len((root / "calls").read_text().splitlines()) == 2
    # Another extras set is its own install.
    env.ensure_env("dev", root=root)
    err = capfd.readouterr().err
    assert "installing railcosim[dev]" in err and "creating" not in err


def test_a_failed_install_prints_the_logs_tail_and_path(project, capfd):
    env, root, status = project
    env.ensure_env("", root=root)
    capfd.readouterr()
    (root / "pyproject.toml").write_text("[project]\nname = 'changed'\n")  # install again
    status.write_text("3")
    with pytest.raises(SystemExit) as info:
        env.ensure_env("", root=root)
    assert info.value.code == 3
    out, err = capfd.readouterr()
    lines = err.splitlines()
    assert out == ""
    assert lines[0] == "[railcosim setup] upgrading pip (log: .venv/install.log)"
    assert lines[1] == ("[railcosim setup] upgrading pip failed (exit status 3); the last 40 "
                        "lines of .venv/install.log:")
    shown = lines[2:-1]
    assert len(shown) == env.TAIL_LINES
    # the last 40 lines of the log: 39 of pip's stdout, then what it said on stderr
    assert shown[0].strip() == "pip says line 62 of -m pip --disable-pip-version-check " \
                               "install --upgrade pip"
    assert shown[-1].strip() == "pip complains on stderr"
    assert lines[-1] == f"[railcosim setup] the whole log: {root / '.venv/install.log'}"
    # not stamped: the next call tries again
    status.write_text("0")
    env.ensure_env("", root=root)
    assert "installing railcosim " in capfd.readouterr().err
