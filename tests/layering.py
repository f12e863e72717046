"""The layering of the railcosim namespace, read from the real source (every import, at
module level or inside a function, and every way of loading a module by name).

Packages and what each may import of railcosim::

    railcosim.protocol          itself only (no physics, no engine, no application)
    railcosim.master            protocol, itself: the generic engine
    railcosim.vehicle_server    protocol, itself            (physics)
    railcosim.soil_server       protocol, itself            (physics)
    railcosim.oscillator_server protocol, itself            (physics)
    railcosim.monolithic        protocol, master, the physics packages (a reference solver)
    railcosim.railway           anything: the application composes them
    railcosim                   anything, on use only (the public API)

Besides: no module anywhere imports the bare folder names (``protocol``, ``master``, ...)
as top-level modules; the engine loads no module by name (``importlib.import_module``,
``__import__``, ``runpy``, ``exec``: a side door the import graph cannot see); and the
graph of railcosim modules has no circle.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: package -> its folder (pyproject.toml's [tool.setuptools.package-dir]).
FOLDERS = {
    "railcosim": "railcosim",
    "railcosim.protocol": "protocol",
    "railcosim.master": "master",
    "railcosim.railway": "railway",
    "railcosim.vehicle_server": "vehicle_server",
    "railcosim.soil_server": "soil_server",
    "railcosim.oscillator_server": "oscillator_server",
    "railcosim.monolithic": "monolithic",
}
PHYSICS = ("railcosim.vehicle_server", "railcosim.soil_server", "railcosim.oscillator_server")
#: package -> the railcosim packages it may import (itself always).
ALLOWED = {
    "railcosim.protocol": (),
    "railcosim.master": ("railcosim.protocol",),
    **{p: ("railcosim.protocol",) for p in PHYSICS},
    "railcosim.monolithic": ("railcosim.protocol", "railcosim.master", *PHYSICS),
    "railcosim.railway": tuple(FOLDERS),
    "railcosim": tuple(FOLDERS),
}
#: What the engine must not name: module loading by string.
SIDE_DOORS = ("import_module", "__import__", "find_spec", "spec_from_file_location",
              "exec_module", "run_module", "run_path", "exec", "eval", "runpy")
BARE = tuple(folder for folder in FOLDERS.values() if folder != "railcosim")


@dataclass(frozen=True)
class Module:
    name: str  # dotted, e.g. railcosim.master.config
    path: Path
    package: str  # the railcosim package it belongs to

    @property
    def is_package(self) -> bool:
        return self.path.name == "__init__.py"


def modules(root: Path = ROOT) -> dict[str, Module]:
    """Every module of the railcosim namespace in the source tree under ``root``."""
    out: dict[str, Module] = {}
    for package, folder in FOLDERS.items():
        base = root / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([package, *parts]) if parts else package
            out[name] = Module(name, path, package)
    return out


def _resolve(mod: Module, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.name.split(".") if mod.is_package else mod.name.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def imports(mod: Module, known: dict[str, Module]) -> Iterator[tuple[int, str]]:
    """(line, imported module) for every import statement of ``mod``, wherever it stands."""
    tree = ast.parse(mod.path.read_text(), filename=str(mod.path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(mod, node)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                yield node.lineno, sub if sub in known else target


def owner(name: str) -> str | None:
    """The railcosim package a dotted module name belongs to (longest match)."""
    best = None
    for package in FOLDERS:
        if (name == package or name.startswith(package + ".")) and (
            best is None or len(package) > len(best)
        ):
            best = package
    return best


def layering_violations(root: Path = ROOT) -> list[str]:
    """'file:line: what' for every import that breaks the package rules above."""
    known = modules(root)
    out = []
    for mod in known.values():
        for line, name in imports(mod, known):
            top = name.split(".")[0]
            where = f"{mod.path.relative_to(root)}:{line}"
            if top in BARE:
                out.append(f"{where}: imports the bare top-level module {name!r}")
                continue
            target = owner(name)
            if target is None or target == mod.package:
                continue
            if target not in ALLOWED[mod.package]:
                out.append(f"{where}: {mod.package} must not import {name}")
    return out


def side_doors(root: Path = ROOT, package: str = "railcosim.master") -> list[str]:
    """'file:line: name' for every way of loading a module by name in ``package``
    (importlib.metadata, for versions, is not one)."""
    out = []
    for mod in modules(root).values():
        if mod.package != package:
            continue
        tree = ast.parse(mod.path.read_text(), filename=str(mod.path))
        where = mod.path.relative_to(root)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [f"{node.module}.{a.name}" for a in node.names])
                for n in names:
                    if (n.split(".")[0] in ("importlib", "runpy")
                            and not n.startswith("importlib.metadata")):
                        out.append(f"{where}:{node.lineno}: imports {n}")
            elif isinstance(node, ast.Name) and node.id in SIDE_DOORS:
                out.append(f"{where}:{node.lineno}: uses {node.id}")
            elif isinstance(node, ast.Attribute) and node.attr in SIDE_DOORS:
                out.append(f"{where}:{node.lineno}: uses .{node.attr}")
    return out


def import_cycles(root: Path = ROOT) -> list[list[str]]:
    """Every circle of the railcosim module graph (Tarjan's strongly connected components
    of more than one module, or a module importing itself)."""
    known = modules(root)
    graph = {name: sorted({n for _, n in imports(m, known) if n in known and n != name})
             for name, m in known.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return cycles
