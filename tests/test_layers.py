"""The package's import graph has no circle: every import counted, the ones inside functions
too (a lazy import is how a circle hides), except those under ``if TYPE_CHECKING``."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: where each installed package's source lives (agents/ and baselines/ install inside the package)
SOURCES = {"hdd_rro_env": ROOT / "hdd_rro_env", "hdd_rro_env.agents": ROOT / "agents",
           "hdd_rro_env.baselines": ROOT / "baselines"}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg, folder in SOURCES.items():
        for p in folder.rglob("*.py"):
            parts = p.relative_to(folder).with_suffix("").parts
            name = ".".join((pkg, *parts)).removesuffix(".__init__")
            if not any(part.startswith(".") or part == "__pycache__" for part in parts):
                mods[name] = p
    return mods


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    typing_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            typing_only |= {id(n) for n in ast.walk(node)}
    return [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom) and id(n) not in typing_only]


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        deps = set()
        for node in _imports(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module
                deps |= {target, *(f"{target}.{a.name}" for a in node.names)}
            else:
                deps |= {a.name for a in node.names}
        # a module's own package is imported before it: not an edge back to the package
        graph[name] = {d for d in deps if d in mods and d != name and not name.startswith(d + ".")}
    return graph


def test_no_module_of_the_package_imports_itself_through_others():
    graph = _graph()
    assert {"hdd_rro_env.drives", "hdd_rro_env.loop", "hdd_rro_env.designs", "hdd_rro_env.agents.load"} <= set(graph)
    state, path, circles = {}, [], []

    def visit(u):
        state[u] = "open"
        path.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                circles.append(" -> ".join(path[path.index(v):] + [v]))
            elif v not in state:
                visit(v)
        path.pop()
        state[u] = "done"

    for u in sorted(graph):
        if u not in state:
            visit(u)
    assert not circles, circles
