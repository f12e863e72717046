"""Every file, module and name the documentation points to exists.

Scanned: every Markdown file of the repository, and the docstrings and comments of
every Python file (tokenize: a path in a string the code builds at run time is not a
reference). Checked there:

* file paths ending in .py, .md, .toml, .yml or .sh (``tests/<area>/<name>.py``,
  ``docs/results.md``, ``scenarios/ci.toml``, ``../PROTOCOL.md`` in a link): the file
  exists, relative to the repository root, to the file that names it or to a package
  folder; a bare file name (``cli.py``) exists somewhere in the repository (in a
  Markdown code block, where a bare name is usually the user's own file, only names
  with a directory are checked); ``<path>.py::<name>`` names a top-level function or
  class of that file;
* dotted names under ``railcosim.`` (``railcosim.master.cosimulation.Cosimulation``):
  the module exists in the namespace's folders and, when the name goes on, the first
  name after it is defined at its top level (def, class, assignment, import, or in
  ``__all__``), and a name after a class is defined in that class's body.

Left alone: names with placeholders (``<role>``, ``{name}``, ``*``), URLs, and paths
under directories the tools create (results/, build/, .venv/). The last test runs the
checker on a copy of the tree: dangling names planted there are found, and
references of every form that exist are not flagged.
"""

from __future__ import annotations

import ast
import io
import os
import re
import shutil
import tokenize
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import layering

ROOT = layering.ROOT
#: Directories never scanned nor required to exist: tool output and caches.
SKIP_DIRS = {".git", ".venv", "build", "results", "soil_snapshots", "node_modules",
             "__pycache__", ".hypothesis", ".mypy_cache", ".ruff_cache", ".pytest_cache",
             "shared"}
EXTENSIONS = ("py", "md", "toml", "yml", "sh")
#: A relative path or file name with one of EXTENSIONS (optionally ::name after a .py).
_PATH_RE = re.compile(
    r"(?<![\w/.{<*-])((?:\.\.?/)*(?:[A-Za-z0-9_.-]+/)*[A-Za-z0-9_-][A-Za-z0-9_.-]*\."
    rf"(?:{'|'.join(EXTENSIONS)}))(?:::([A-Za-z_]\w*))?(?![\w{{<*/-])")
#: A dotted name under railcosim, not part of a longer token ("railcosim.state-tree").
_DOTTED_RE = re.compile(r"(?<![\w.-])railcosim(?:\.[A-Za-z_]\w*)+(?![\w-])")


@dataclass(frozen=True)
class Dangling:
    file: str
    line: int
    ref: str
    why: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.ref}: {self.why}"


def _files(root: Path, suffix: str) -> Iterator[Path]:
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS
                       and not d.endswith(".egg-info")]
        for name in filenames:
            if name.endswith(suffix):
                yield Path(dirpath) / name


def _python_text(path: Path) -> Iterator[tuple[int, str]]:
    """(line, text) of every docstring and comment of a Python file."""
    source = path.read_text(encoding="utf-8")
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return
    scopes: list[ast.AST] = [tree]
    while scopes:  # the module, its classes and functions, nested ones included
        node = scopes.pop()
        body = getattr(node, "body", [])
        if body and isinstance(body[0], ast.Expr) and isinstance(
                body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            yield body[0].lineno, body[0].value.value
        for child in body:
            if isinstance(child, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                scopes.append(child)
            elif isinstance(child, ast.If | ast.Try | ast.With | ast.For | ast.While):
                scopes += [c for c in ast.iter_child_nodes(child) if isinstance(
                    c, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)]
    if "#" not in source:
        return
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string


def _text_chunks(root: Path) -> Iterator[tuple[Path, int, str, bool]]:
    """(file, line, text, in a Markdown code block)."""
    for path in _files(root, ".md"):
        fenced = False
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if line.lstrip().startswith("```"):
                fenced = not fenced
                continue
            yield path, i, line, fenced
    for path in _files(root, ".py"):
        for first, text in _python_text(path):
            for i, line in enumerate(text.splitlines()):
                yield path, first + i, line, False


@cache
def _basenames(root: Path) -> frozenset[str]:
    names = set()
    for ext in EXTENSIONS:
        names |= {p.name for p in _files(root, f".{ext}")}
    return frozenset(names)


def _module_file(root: Path, dotted: list[str]) -> Path | None:
    """The file of module ``railcosim.<...>`` in the source tree, or None."""
    folder = layering.FOLDERS.get(".".join(dotted[:2])) if len(dotted) >= 2 else None
    if len(dotted) == 1:
        base = root / "railcosim"
        rest: list[str] = []
    elif folder is None:
        return None
    else:
        base, rest = root / folder, dotted[2:]
    path = base.joinpath(*rest)
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def _bound(body: list[ast.stmt]) -> set[str]:
    """The names a block of statements binds (defs, classes, assignments, imports, also
    under ``if`` and ``try``: TYPE_CHECKING and optional imports)."""
    out: set[str] = set()
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            out.add(node.name)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                out |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, ast.AnnAssign | ast.AugAssign) and isinstance(
                node.target, ast.Name):
            out.add(node.target.id)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            out |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, ast.If | ast.Try):
            for part in (node.body, node.orelse,
                         *[h.body for h in getattr(node, "handlers", [])]):
                out |= _bound(part)
    return out


def _class_names(node: ast.ClassDef) -> frozenset[str]:
    """What a class body binds, plus the attributes its methods set on ``self``."""
    inner = _bound(node.body)
    for item in node.body:
        if isinstance(item, ast.FunctionDef):
            inner |= {t.attr for t in ast.walk(item) if isinstance(t, ast.Attribute)
                      and isinstance(t.value, ast.Name) and t.value.id == "self"}
    return frozenset(inner)


@cache
def _names(path: Path) -> tuple[frozenset[str], dict[str, frozenset[str]]]:
    """Top-level names of a module (those in ``__all__`` and the lazy ``_API`` too), and
    the names defined in each of its classes."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = _bound(tree.body)
    classes = {n.name: _class_names(n) for n in tree.body if isinstance(n, ast.ClassDef)}
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id in ("__all__", "_API") for t in node.targets):
            top |= {c.value for c in ast.walk(node.value)
                    if isinstance(c, ast.Constant) and isinstance(c.value, str)}
    return frozenset(top), classes


def _check_dotted(root: Path, ref: str) -> str | None:
    parts = ref.split(".")
    for n in range(len(parts), 0, -1):
        path = _module_file(root, parts[:n])
        if path is not None:
            break
    else:
        return "no such module in the namespace"
    rest = parts[n:]
    if not rest:
        return None
    top, classes = _names(path)
    if rest[0] not in top:
        return f"{'.'.join(parts[:n])} defines no {rest[0]!r}"
    if len(rest) > 1 and rest[0] in classes and rest[1] not in classes[rest[0]]:
        return f"class {'.'.join(parts[:n + 1])} defines no {rest[1]!r}"
    return None


def _check_path(root: Path, where: Path, ref: str, name: str | None) -> str | None:
    if ref.startswith(tuple(f"{d}/" for d in SKIP_DIRS)):
        return None
    candidates = [root / ref, where.parent / ref]
    if "/" in ref and not ref.startswith("."):  # a package path: railcosim/<pkg>/<mod>.py
        head, _, tail = ref.partition("/")
        if head == "railcosim" and "/" in tail:
            sub, _, rest = tail.partition("/")
            folder = layering.FOLDERS.get(f"railcosim.{sub}")
            if folder:
                candidates.append(root / folder / rest)
        # a path inside a package named from that package's folder (soil_server: cli.py)
        candidates += [root / d / ref for d in layering.FOLDERS.values()]
        candidates += [p.parent / ref for p in where.parents if root in p.parents or p == root]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        if "/" not in ref and ref in _basenames(root):
            return None
        return "no such file"
    if name is not None and found.suffix == ".py":
        top, _ = _names(found)
        if name not in top:
            return f"{ref} defines no {name!r}"
    return None


def dangling(root: Path = ROOT) -> list[Dangling]:
    """Every reference under ``root`` to a file, module or name that does not exist."""
    out = []
    for path, line, text, example in _text_chunks(root):
        text = re.sub(r"https?://\S+", "", text)
        rel = path.relative_to(root).as_posix()
        for m in _PATH_RE.finditer(text):
            if example and "/" not in m.group(1):
                continue
            why = _check_path(root, path, m.group(1), m.group(2))
            if why:
                out.append(Dangling(rel, line, m.group(0), why))
        for m in _DOTTED_RE.finditer(text):
            ref = m.group(0).rstrip(".")
            why = _check_dotted(root, ref)
            if why:
                out.append(Dangling(rel, line, ref, why))
    return out


# ---- the tests -----------------------------------------------------------------------


@cache
def _found_in_repository() -> tuple[Dangling, ...]:
    return tuple(dangling(ROOT))


def test_every_referenced_file_module_and_name_exists():
    found = _found_in_repository()
    assert not found, "\n".join(map(str, found))


def _copy_tree(dst: Path) -> Path:
    """The repository's files of the checked kinds (all the checker reads), copied."""
    for ext in EXTENSIONS:
        for p in _files(ROOT, f".{ext}"):
            target = dst / p.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, target)
    return dst


def test_a_copy_with_planted_names_flags_the_dangling_ones_only(tmp_path):
    """Dangling names planted in a copy of the tree are found, each where it was
    planted; references that exist, in every form a reference may take (a link relative
    to the file, a bare module name, a path inside a package folder, a name in
    ``__all__`` or the lazy API, an attribute set in a method, a method, a placeholder,
    a tool's output, a URL, a user's file in a shell example), are not."""
    root = _copy_tree(tmp_path / "repo")
    doc = root / "docs" / "ARCHITECTURE.md"
    doc.write_text(doc.read_text() + "\nSee tests/master/test_master_startup.py and\n"
                   "[the old notes](old-notes.md), bench/bench_nothing.py::main.\n")
    energy = root / "master" / "energy.py"
    text = energy.read_text()
    first = text.index('"""') + 3
    energy.write_text(text[:first] + "Tested by test_energy_residual.py; see "
                      "railcosim.master.cosimulation.NoSuchLoop and "
                      "railcosim.master.no_such_module.\n" + text[first:])
    cli = root / "railway" / "cli.py"
    cli.write_text(cli.read_text() + "\n# railcosim.railway.cli.LazyGroup.no_such_method\n")
    readme_test = root / "tests" / "test_readme.py"
    readme_test.write_text(readme_test.read_text().replace(
        '"""', '"""Runs tests/test_readme.py::test_no_such_test. ', 1))
    (root / "docs" / "new.md").write_text(
        "[protocol](../PROTOCOL.md), cli.py, soil_server/mesh.py, "
        "railcosim.railway.scenario.load_scenario, railcosim.run, "
        "railcosim.protocol.client.SolverClient.send, railcosim.protocol.ops."
        "EndpointMethods.session_token, "
        "tests/<area>/test_x.py, results/quick/main-job.h5, build/lib/x.py, "
        "the format \"railcosim.state-tree\", "
        "tests/master/test_master_convergence.py::test_converges_with_order_k_plus_one "
        "https://example.org/missing.md\n```\n$ railcosim run my-own.toml\n```\n")
    before = {(d.file, d.ref) for d in _found_in_repository()}
    found = {(d.file, d.ref) for d in dangling(root)} - before
    assert found == {
        ("docs/ARCHITECTURE.md", "tests/master/test_master_startup.py"),
        ("docs/ARCHITECTURE.md", "old-notes.md"),
        ("docs/ARCHITECTURE.md", "bench/bench_nothing.py::main"),
        ("master/energy.py", "test_energy_residual.py"),
        ("master/energy.py", "railcosim.master.cosimulation.NoSuchLoop"),
        ("master/energy.py", "railcosim.master.no_such_module"),
        ("railway/cli.py", "railcosim.railway.cli.LazyGroup.no_such_method"),
        ("tests/test_readme.py", "tests/test_readme.py::test_no_such_test"),
    }, sorted(found)
