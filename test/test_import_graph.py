"""The import graph of remote_core, msg_bridge and remote_ros, read statically from the source.

Every ``import`` and ``from ... import`` of every module counts, including those inside
functions (a local import hides a cycle; it does not break it), except those under
``if TYPE_CHECKING:`` (annotations only, never run). An edge goes to the module imported: for
``from a.b import c`` to ``a.b.c`` where that is a module of ours, else to ``a.b``; packages a
dotted name passes through are not edges (Python runs their ``__init__`` first either way, and a
package's ``__init__`` importing its own modules is how the registries fill). Any cycle fails,
named module by module. The layering rules of DESIGN.md are checked on the same walk, with
TYPE_CHECKING imports counted too: remote_core never imports rclpy or rosbags, msg_bridge never
imports remote_core.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("remote_core", "msg_bridge", "remote_ros")
FORBIDDEN = {"remote_core": ("rclpy", "rosbags"), "msg_bridge": ("remote_core",)}


def module_files(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` file of ``packages`` under ``root``."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, type_checking: bool) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import statement in ``tree``, at any depth; those under ``if TYPE_CHECKING:``
    only with ``type_checking`` (their ``else`` branch always)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test) and not type_checking:
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def imported_names(
    module: str, path: Path, modules: dict[str, Path], type_checking: bool
) -> set[str]:
    """The dotted names ``module`` (source ``path``) imports (module doc), relative imports
    resolved; names of ``modules`` where a ``from`` import names one of them."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = set()
    for node in _imports(ast.parse(path.read_text(), str(path)), type_checking):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
            continue
        base = node.module or ""
        if node.level:
            anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
            base = ".".join([*anchor, base] if base else anchor)
        for alias in node.names:
            child = f"{base}.{alias.name}"
            names.add(child if child in modules else base)
    return names


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports at run time (module doc)."""
    modules = module_files(root, packages)
    return {
        module: {name for name in imported_names(module, path, modules, False) if name in modules}
        - {module}
        for module, path in modules.items()
    }


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected component of more than one
    module, found by Tarjan's algorithm; empty for an acyclic graph."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph.get(node, ())):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return [_cycle_in(graph, component) for component in components]


def _cycle_in(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """A shortest cycle through the first (sorted) module of ``component``."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for target in sorted(graph[node] & component):
                if target == start:
                    return [*paths[node], start]
                if target not in paths:
                    paths[target] = [*paths[node], target]
                    following.append(target)
        frontier = following
    raise AssertionError(f"no cycle through {start} in {sorted(component)}")


def test_the_packages_import_graph_has_no_cycle() -> None:
    graph = import_graph(ROOT, PACKAGES)
    assert "remote_core.tracker" in graph and "remote_ros.tracker_node" in graph
    found = [" -> ".join(cycle) for cycle in cycles(graph)]
    assert not found, "import cycles (break them by moving what both sides need lower):\n" + (
        "\n".join(found)
    )


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layering_remote_core_never_imports_ros_and_msg_bridge_never_imports_remote_core(
    package: str,
) -> None:
    modules = module_files(ROOT, PACKAGES)
    offending = sorted(
        f"{module} imports {name}"
        for module, path in modules.items()
        if module.split(".")[0] == package
        for name in imported_names(module, path, modules, type_checking=True)
        if name.split(".")[0] in FORBIDDEN[package]
    )
    assert not offending, "\n".join(offending)


def test_the_walk_sees_local_and_relative_imports_and_skips_type_checking(tmp_path) -> None:
    """The checks above can fail: a two-module cycle hidden by a local import and a relative
    one are found; a TYPE_CHECKING import is no edge; a package importing its own module is
    no cycle."""
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "from pkg import a\n",
        "a.py": "from pkg.b import thing\n",
        "b.py": "def f():\n    from pkg import a\n\nthing = 1\n",
        "c.py": (
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import d\n"
            "else:\n    import json\n"
        ),
        "d.py": "import pkg.c\nimport rclpy.node\n",
        "sub/__init__.py": "",
        "sub/e.py": "from . import f\n",
        "sub/f.py": "from ..sub.e import name\n",
    }
    for name, text in files.items():
        (package / name).write_text(text)
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.c"] == set() and graph["pkg.d"] == {"pkg.c"}
    assert graph["pkg.sub.e"] == {"pkg.sub.f"} and graph["pkg.sub.f"] == {"pkg.sub.e"}
    assert graph["pkg"] == {"pkg.a"} and graph["pkg.b"] == {"pkg.a"}
    found = sorted(cycles(graph))
    assert found == [["pkg.a", "pkg.b", "pkg.a"], ["pkg.sub.e", "pkg.sub.f", "pkg.sub.e"]]
    modules = module_files(tmp_path, ("pkg",))
    assert "rclpy.node" in imported_names("pkg.d", package / "d.py", modules, True)
    assert "pkg.d" in imported_names("pkg.c", package / "c.py", modules, True)
