"""The layering of the railcosim namespace, checked on the real imports (tests/layering.py).

* protocol imports no physics, no engine, no application;
* the engine (railcosim.master) imports only protocol, by any means: no import of a
  solver package or of the application, and no module loaded by name;
* the physics packages import only protocol, and load no ZeroMQ (their cli/__main__
  edge aside);
* nothing imports the bare folder names as top-level modules;
* no import circle.

Each rule is also shown to fail on a planted violation, in a copy of the source tree.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import layering
import pytest

ROOT = layering.ROOT


@pytest.mark.parametrize("module", ["railcosim.vehicle_server.solver",
                                    "railcosim.soil_server.solver",
                                    "railcosim.oscillator_server.solver"])
def test_physics_solver_does_not_load_zmq(module):
    code = f"import sys, {module}; sys.exit(1 if 'zmq' in sys.modules else 0)"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, f"{module} pulls in zmq at import time: {proc.stderr}"


def test_engine_import_loads_no_solver_and_no_application():
    """Importing the whole engine loads protocol and nothing else of railcosim."""
    code = (
        "import sys, pkgutil, importlib, railcosim.master as m\n"
        "for info in pkgutil.walk_packages(m.__path__, 'railcosim.master.'):\n"
        "    importlib.import_module(info.name)\n"
        "bad = sorted(n for n in sys.modules if n.startswith('railcosim.') and\n"
        "             not n.startswith(('railcosim.master', 'railcosim.protocol')))\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_namespace_covers_every_source_folder():
    names = layering.modules()
    assert "railcosim.master.cosimulation" in names
    assert "railcosim.railway.scenario" in names
    assert "railcosim.master.couplings.xt" in names
    assert len(names) > 100  # every module of every folder, not a few


def test_layering_holds():
    assert layering.layering_violations() == []


def test_engine_has_no_side_door():
    assert layering.side_doors() == []


def test_no_import_circle():
    assert layering.import_cycles() == []


def test_tests_benches_and_examples_use_the_namespace():
    """No bare ``import protocol`` / ``from master...`` anywhere outside the packages."""
    offenders = []
    for folder in ("tests", "bench", "examples", "scripts"):
        for path in (ROOT / folder).rglob("*.py"):
            tree = layering.ast.parse(path.read_text(), filename=str(path))
            for node in layering.ast.walk(tree):
                names = []
                if isinstance(node, layering.ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, layering.ast.ImportFrom) and node.level == 0:
                    names = [node.module or ""]
                offenders += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                              if n.split(".")[0] in layering.BARE]
    assert offenders == []


# ---- each rule fails on a planted violation ------------------------------------------


@pytest.fixture()
def tree_copy(tmp_path):
    """A copy of the package folders, to plant violations in."""
    for folder in layering.FOLDERS.values():
        shutil.copytree(ROOT / folder, tmp_path / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _plant(root: Path, rel: str, text: str) -> None:
    (root / rel).write_text(text)


@pytest.mark.parametrize("source", [
    'import importlib\n\ndef f():\n    return importlib.import_module("railcosim.soil_server")\n',
    'def f():\n    return __import__("railcosim.vehicle_server")\n',
    'from importlib import import_module\n',
    'import runpy\n',
    'def f(code):\n    exec(code)\n',
])
def test_a_planted_side_door_in_the_engine_is_found(tree_copy, source):
    assert layering.side_doors(tree_copy) == []
    _plant(tree_copy, "master/planted.py", source)
    found = layering.side_doors(tree_copy)
    assert found and all(f.startswith("master/planted.py:") for f in found), found


def test_reading_the_version_is_not_a_side_door(tree_copy):
    _plant(tree_copy, "master/planted.py", "from importlib import metadata\n")
    assert layering.side_doors(tree_copy) == []


@pytest.mark.parametrize(("rel", "source", "what"), [
    ("master/planted.py", "def f():\n    from railcosim.soil_server import mesh\n",
     "railcosim.master must not import railcosim.soil_server.mesh"),
    ("master/planted.py", "from railcosim.railway.scenario import Scenario\n",
     "railcosim.master must not import railcosim.railway.scenario"),
    ("protocol/planted.py", "import railcosim.master.config\n",
     "railcosim.protocol must not import railcosim.master.config"),
    ("soil_server/planted.py", "from railcosim.vehicle_server.solver import MONITORED\n",
     "railcosim.soil_server must not import railcosim.vehicle_server.solver"),
    ("monolithic/planted.py", "from ..railway import scenario\n",
     "railcosim.monolithic must not import railcosim.railway.scenario"),
    ("railway/planted.py", "import master.config\n",
     "imports the bare top-level module 'master.config'"),
])
def test_a_planted_layering_violation_is_found(tree_copy, rel, source, what):
    _plant(tree_copy, rel, source)
    found = layering.layering_violations(tree_copy)
    assert len(found) == 1 and found[0].startswith(f"{rel}:") and what in found[0], found


def test_a_planted_import_circle_is_found(tree_copy):
    _plant(tree_copy, "master/planted_a.py", "def f():\n    from . import planted_b\n")
    _plant(tree_copy, "master/planted_b.py", "from .planted_a import f\n")
    assert layering.import_cycles(tree_copy) == [
        ["railcosim.master.planted_a", "railcosim.master.planted_b"]]
