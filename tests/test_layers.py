"""The package's import graph has no circle: every import counted, the ones inside functions
too (a lazy import is how a circle hides), except those under ``if TYPE_CHECKING``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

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
    assert {"hdd_rro_env.data.drives", "hdd_rro_env.simulation.loop", "hdd_rro_env.data.designs",
            "hdd_rro_env.agents.load"} <= set(graph)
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


#: the layers, in order: a module imports only from its own layer and those before it. agents/
#: holds a policy (a loaded agent) and the harnesses that make and ship one (training, sweeps,
#: exports), where the repository's layout puts them
AGENT_HARNESSES = tuple(f"hdd_rro_env.agents.{m}" for m in ("train", "sweep", "decision_path", "export", "export_c",
                                                             "export_onnx"))
LAYERS = (("hdd_rro_env.data", "hdd_rro_env.plugins", "hdd_rro_env.processes"), ("hdd_rro_env.simulation",),
          ("hdd_rro_env.compensators",), ("hdd_rro_env.envs",), ("hdd_rro_env.baselines", "hdd_rro_env.agents"),
          ("hdd_rro_env.harnesses", *AGENT_HARNESSES), ("hdd_rro_env.cli",))


def _layer(module: str) -> int:
    """The layer of ``module``: the one whose prefix it matches most closely (the package's
    ``__init__`` is the top: it registers the environments and names the layers)."""
    if module == "hdd_rro_env":
        return len(LAYERS) - 1
    best = max(((len(p), i) for i, prefixes in enumerate(LAYERS) for p in prefixes
                if module == p or module.startswith(p + ".")), default=None)
    assert best is not None, f"{module} is in no layer"
    return best[1]


def test_each_layer_imports_only_from_the_layers_before_it():
    graph = _graph()
    assert "hdd_rro_env.simulation.loop" in graph["hdd_rro_env.envs.core"]
    upward = [f"{u} -> {v}" for u, deps in sorted(graph.items()) for v in sorted(deps) if _layer(v) > _layer(u)]
    assert not upward, upward


def test_a_flat_module_name_of_an_earlier_release_imports_the_moved_module_with_a_warning():
    import importlib

    from hdd_rro_env.harnesses.reproduce import thum2009
    from hdd_rro_env.simulation import loop

    with pytest.warns(DeprecationWarning, match=r"hdd_rro_env\.loop is now hdd_rro_env\.simulation\.loop"):
        old = importlib.import_module("hdd_rro_env.loop")
    assert old is loop and old.__spec__.name == "hdd_rro_env.simulation.loop"
    with pytest.warns(DeprecationWarning, match="is now hdd_rro_env.harnesses.reproduce"):
        assert importlib.import_module("hdd_rro_env.reproduce.thum2009") is thum2009
    import hdd_rro_env
    from hdd_rro_env.harnesses import certify

    with pytest.warns(DeprecationWarning, match="hdd_rro_env.certify is now hdd_rro_env.harnesses.certify"):
        assert hdd_rro_env.certify is certify
