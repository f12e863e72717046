"""The layering rules of DESIGN §1 / STYLE principle 6, checked on the real imports.

* physics packages never load ZeroMQ (only their cli/__main__ edge does);
* protocol/ never imports a physics package;
* master/ reaches solvers only through protocol (no physics import at module
  level outside the CLI edge).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PHYSICS = ("vehicle_server", "soil_server", "oscillator_server")


@pytest.mark.parametrize(
    "module", ["vehicle_server.solver", "soil_server.solver", "oscillator_server.solver"]
)
def test_physics_solver_does_not_load_zmq(module):
    code = f"import sys, {module}; sys.exit(1 if 'zmq' in sys.modules else 0)"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, f"{module} pulls in zmq at import time: {proc.stderr}"


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_protocol_imports_no_physics():
    offenders = {
        str(p.relative_to(ROOT)): sorted(_imported_roots(p) & {*PHYSICS, "master"})
        for p in (ROOT / "protocol").rglob("*.py")
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"protocol/ must import no physics or master: {offenders}"


def test_master_imports_physics_only_at_the_cli_edge():
    edge = {"cli.py", "oscillator_demo.py"}
    offenders = {}
    for p in (ROOT / "master").rglob("*.py"):
        if p.name in edge:
            continue
        bad = sorted(_imported_roots(p) & set(PHYSICS))
        if bad:
            offenders[str(p.relative_to(ROOT))] = bad
    assert not offenders, f"master/ must reach solvers through protocol only: {offenders}"
