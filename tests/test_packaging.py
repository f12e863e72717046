"""The installed distribution: one import namespace, ``railcosim``, and nothing else.

The wheel is built from this checkout (no build isolation: setuptools comes with the dev
extra) and installed into a fresh virtual environment; its dependencies are reached
through a path file, so nothing is downloaded. From a directory outside the checkout:

* the wheel holds ``railcosim/`` and its metadata only, and every module of every
  package folder;
* ``protocol``, ``master``, ``monolithic``, ``railway`` and the ``*_server`` folders are
  not importable as top-level modules, while every ``railcosim.*`` module is;
* the ``railcosim`` console script is declared and the two-mass oscillator demo runs
  end to end from the installed package (its servers spawned as
  ``python -m railcosim.oscillator_server``).
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import layering
import pytest

ROOT = layering.ROOT


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(out), str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (path,) = out.glob("railcosim-*.whl")
    return path


@pytest.fixture(scope="module")
def fresh_env(wheel, tmp_path_factory) -> Path:
    """A new virtual environment with the wheel installed; its python."""
    home = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(with_pip=False).create(home)
    python = home / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", purelib,
         str(wheel)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # The dependencies (numpy, zmq, ...) from this environment, without its .pth files:
    # a directory named in a path file is added to sys.path, its own .pth are not run, so
    # this checkout's editable install does not leak in.
    deps = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib) / "_test_dependencies.pth").write_text("\n".join(deps) + "\n")
    return python


def _run(python: Path, code: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run([str(python), "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_the_wheel_holds_the_railcosim_namespace_only(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"railcosim"}
    expected = set()
    for mod in layering.modules().values():
        rel = mod.path.relative_to(ROOT / layering.FOLDERS[mod.package])
        expected.add("/".join([*mod.package.split("."), *rel.parts]))
    missing = sorted(expected - set(names))
    assert missing == [], f"modules left out of the wheel: {missing}"
    (entry,) = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry).decode()
    assert "railcosim = railcosim.railway.cli:main" in text


def test_no_bare_top_level_module_after_install(fresh_env, tmp_path):
    code = (
        "import importlib, sys\n"
        f"bare = {list(layering.BARE)!r}\n"
        "found = []\n"
        "for name in bare:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "        found.append(name)\n"
        "    except ModuleNotFoundError:\n"
        "        pass\n"
        "print(found); sys.exit(1 if found else 0)\n"
    )
    proc = _run(fresh_env, code, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_every_railcosim_module_imports_from_the_installed_package(fresh_env, tmp_path):
    names = sorted(n for n in layering.modules() if not n.endswith("__main__"))
    code = (
        "import importlib, sys\n"
        f"names = {names!r}\n"
        "for n in names:\n"
        "    m = importlib.import_module(n)\n"
        f"    assert not m.__file__.startswith({str(ROOT) + os.sep!r}), (n, m.__file__)\n"
        "print(len(names))\n"
    )
    proc = _run(fresh_env, code, tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert int(proc.stdout.strip()) == len(names)


def test_the_installed_package_runs_a_cosimulation(fresh_env, tmp_path):
    """The oscillator demo: the master and two spawned servers, all from the wheel."""
    code = ("import sys; from railcosim.railway.cli import main; "
            "sys.argv = ['railcosim', 'oscillator', '--t-end', '0.5', '-H', '0.01']; main()")
    proc = _run(fresh_env, code, tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "error" in proc.stdout.lower()  # the demo reports its error against the exact one
