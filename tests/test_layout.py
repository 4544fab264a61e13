"""The layout's rules:

- nothing under ``sago_core/`` imports the front end (``app``) or the benchmarks (``benchmarks``);
- the project's modules import one another without a circle;
- no test imports a private name (``_x``) of a project module;
- ``sago --help`` lists the library's commands and those the app and the benchmarks add.

The imports are read from the source with ``ast``. Every ``import`` statement that runs counts, those
inside functions too: a function-local import closes a circle as surely as one at the top, only later;
those under ``if TYPE_CHECKING:`` never run (a part's type hints may name the object that holds it) and
do not count. ``import a.b.c`` and ``from a.b import c`` (``c`` a module) are edges to ``a.b.c`` alone,
not to the packages above it: Python runs ``a/__init__`` and ``a/b/__init__`` first, but a package's
``__init__`` importing its own submodules, which import one another, is no circle. ``from a.b import
name`` (``name`` not a module) is an edge to ``a.b``, its ``__init__``: a submodule that takes a name
from its own package's ``__init__``, which imports that submodule, is one.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sago_core", "app", "benchmarks")  # the project's top-level packages
FRONT = ("app", "benchmarks")  # what the library must not import


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _project_modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _is_type_checking(node: ast.AST) -> bool:
    """``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``): imports that never run."""
    if not isinstance(node, ast.If):
        return False
    return "TYPE_CHECKING" in (getattr(node.test, "id", None), getattr(node.test, "attr", None))


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    """The project modules that the file ``path`` (module ``name``) imports anywhere in it."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    typing_only = {id(n) for node in ast.walk(tree) if _is_type_checking(node) for b in node.body for n in ast.walk(b)}
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # ``from base import x``: the submodule base.x when there is one, else base itself
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # ``import a.b.f`` of a name: its module
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _project_modules()
    return {name: _imports(path, name, set(mods)) for name, path in mods.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_relative_and_function_local_imports_but_not_typing_ones(tmp_path):
    path = tmp_path / "mod.py"
    path.write_text("from typing import TYPE_CHECKING\nfrom . import b\nif TYPE_CHECKING:\n    from .c import C\n"
                    "def f():\n    from .d import x\n    import e.f.g\n")
    assert _imports(path, "pkg.mod", {"pkg", "pkg.b", "pkg.c", "pkg.d", "e", "e.f"}) == {"pkg.b", "pkg.d", "e.f"}
    graph = _graph()
    assert "sago_core.scene.model" in graph["sago_core.scene.io"]  # ``from .model import``, at the top
    assert "sago_core.plan" in graph["sago_core.eval.real"]  # ``from ..plan import segment``, in a function
    assert "sago_core.eval.composite.build" in graph["sago_core.eval.composite"]  # the package's front door
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_library_imports_neither_the_app_nor_the_benchmarks():
    bad = {name: sorted(t for t in targets if t.split(".")[0] in FRONT)
           for name, targets in _graph().items() if name.split(".")[0] == "sago_core"}
    assert not {k: v for k, v in bad.items() if v}


def test_no_import_circle():
    assert _cycles(_graph()) == []


def test_sago_lists_the_commands_of_the_library_the_app_and_the_benchmarks():
    # serve and bench come from the sago.commands entry points (pyproject.toml), which the library reads
    out = subprocess.run([sys.executable, "-m", "sago_core.cli.main", "--help"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    commands = set(re.search(r"\{([a-z,]+)\}", out.stdout).group(1).split(","))
    assert commands == {"info", "convert", "render", "segment", "eval", "models", "project", "clean", "bench", "serve"}


def _private_names(source: str, known: set[str]) -> set[str]:
    """``module._name`` for each private name that ``source`` takes from a project module (in ``known``):
    ``from module import _name``, or ``alias._name`` / ``alias.sub._name`` on a module it imported.
    Dunders are not private."""
    tree = ast.parse(source)
    aliases: dict[str, str] = {}  # local name -> the project module it is
    found = set()

    def private(name: str) -> bool:
        return name.startswith("_") and not name.startswith("__")

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known:
                    aliases[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            for a in node.names:
                if f"{node.module}.{a.name}" in known:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
                elif node.module in known and private(a.name):
                    found.add(f"{node.module}.{a.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            chain, base = [], node.value
            while isinstance(base, ast.Attribute):
                chain.append(base.attr)
                base = base.value
            if isinstance(base, ast.Name) and base.id in aliases:
                found.add(".".join([aliases[base.id], *reversed(chain), node.attr]))
    return found


def _private_imports() -> list[str]:
    """``tests/x.py: module._name`` for each private name a test takes from a project module (the
    tests' own helper modules, ``tests/_*.py``, are not project modules)."""
    known = set(_project_modules())
    return [f"tests/{p.name}: {name}" for p in sorted((ROOT / "tests").glob("*.py"))
            for name in sorted(_private_names(p.read_text(), known))]


def test_the_private_name_check_sees_both_spellings():
    known = {"pkg", "pkg.mod", "pkg.sub", "pkg.sub.deep"}
    source = ("from pkg.mod import _a, b, __version__\nimport pkg.sub\nfrom pkg import mod as m\n"
              "pkg.sub._c; m._d; pkg.sub.deep._e; m.__name__; other._f\n")
    assert _private_names(source, known) == {"pkg.mod._a", "pkg.sub._c", "pkg.mod._d", "pkg.sub.deep._e"}


# What this rule cannot see: a private attribute of an object (such as ``app._tabs``) or internal state
# reached through a public one (such as a graph's ``memo``); a review has to catch those.
def test_no_test_takes_a_private_name_of_a_project_module():
    assert _private_imports() == []
