"""The import graph of envs/, agents/, mjx_parkour/ and configs/: no cycles, imports point one way.

Read statically with ``ast``, so every import counts: module level, inside functions and under
``if TYPE_CHECKING:``. envs/ and agents/ never import each other, and neither imports
mjx_parkour/ or configs/ (they meet in mjx_parkour/).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "agents", "mjx_parkour", "configs")
# (importer package, imported package) pairs that would point the wrong way.
FORBIDDEN = {
    ("envs", "agents"),
    ("agents", "envs"),
    ("envs", "mjx_parkour"),
    ("agents", "mjx_parkour"),
    ("envs", "configs"),
    ("agents", "configs"),
}


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """Maps each module of ``packages`` under ``root`` to the modules of ``packages`` it imports.

    ``from pkg import name`` counts as importing ``pkg.name`` when that is a module, else ``pkg``.
    """
    files = {_module_name(p, root): p for pkg in packages for p in (root / pkg).rglob("*.py")}
    graph = {}
    for name, path in files.items():
        is_package = path.name == "__init__.py"
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolve against this module's package
                    anchor = name.split(".")[: len(name.split(".")) - node.level + is_package]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names
                ]
            for target in targets:
                while target and target not in files:  # `import envs.terrain.x` -> envs.terrain
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges.add(target)
        graph[name] = edges
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The groups of modules that import each other, directly or not (Tarjan's SCCs of size > 1)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while not group or group[-1] != node:
                group.append(stack.pop())
            if len(group) > 1:
                cycles.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(cycles)


def test_no_import_cycles():
    cycles = import_cycles(import_graph(ROOT))
    assert not cycles, "modules that import each other: " + "; ".join(map(" <-> ".join, cycles))


def test_imports_point_one_way():
    graph = import_graph(ROOT)
    # The graph is not empty: the packages meet where the layering says they do.
    assert {"envs.parkour_env", "agents.ppo"} <= graph["mjx_parkour.rollout"]
    wrong = sorted(
        f"{src} imports {dst}"
        for src, dsts in graph.items()
        for dst in dsts
        if (src.split(".")[0], dst.split(".")[0]) in FORBIDDEN
    )
    assert not wrong, "imports against the layering (envs, agents -> mjx_parkour):\n" + "\n".join(
        wrong
    )


def test_walker_sees_every_kind_of_import(tmp_path: Path):
    files = {
        "pa/__init__.py": "",
        "pa/a.py": "from pa import b\n",
        "pa/b.py": "def f():\n    from pa.c import g\n",
        "pa/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import a\n",
        "pb/__init__.py": "",
        "pb/d.py": "import pa.a\nfrom pa import *\nimport numpy\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(exist_ok=True)
        (tmp_path / rel).write_text(text)
    graph = import_graph(tmp_path, ("pa", "pb"))
    assert graph["pa.a"] == {"pa.b"} and graph["pa.b"] == {"pa.c"} and graph["pa.c"] == {"pa.a"}
    assert graph["pb.d"] == {"pa.a", "pa"}
    assert import_cycles(graph) == [["pa.a", "pa.b", "pa.c"]]
    graph["pa.c"] = set()
    assert import_cycles(graph) == []


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_package_is_walked(pkg):
    assert any(name.split(".")[0] == pkg for name in import_graph(ROOT))
