"""The import contract of dipr_ros (docs: ARCHITECTURE.md, "Layers"): every import of a dipr_ros
module points to its own layer or below, read from the source with `ast` (nothing is imported).

    tools/, ros/       command lines and the node
    app/               ROS-free per-stream logic shared by the node and dipr_replay
    network/, sim/     the learned matcher (a core plug-in), the simulators
    io/                PointCloud2, bags, trajectories, pair files, output files
    core/              config, geometry, pyramid, matching, LGR, classifier, pipeline

and no two modules import each other, directly or around a circle, with imports at module level
or deferred into a function alike (a deferred import hides a circle from Python, not from a
reader: node_main imports register_node, never the other way round).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dipr_ros"
LAYER = {"core": 0, "io": 1, "network": 2, "sim": 2, "app": 3, "tools": 4, "ros": 4}
# the top-level dipr_ros/__init__.py and the weights folder sit with the core
TOP = 0
# imports within one layer between different packages that are allowed
SIDEWAYS = {("network", "sim"), ("tools", "ros")}
# the one import above the core's layer the core may make: the learned matcher's plug-in, looked up
# by name (core/matchers/__init__.py: PLUGINS) and imported on first use
CORE_PLUGINS = {"dipr_ros.network"}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        package = name if parts[-1] == "__init__" else name.rpartition(".")[0]
        yield path, name, package


def _package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path, package: str):
    """(imported module, imported names, line, at module level) of every dipr_ros import."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    top |= {
        id(n)
        for stmt in tree.body
        if isinstance(stmt, (ast.If, ast.Try))
        for n in ast.walk(stmt)
        if isinstance(n, (ast.Import, ast.ImportFrom))
    }
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [a.name for a in node.names]
            yield target, names, node.lineno, id(node) in top
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node.lineno, id(node) in top


def _import_string_literals(path: Path):
    """importlib targets named by string literals (import_module("dipr_ros...."))."""
    for node in ast.walk(ast.parse(path.read_text())):
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and node.value.startswith("dipr_ros.")
        ):
            yield node.value, node.lineno


ALL = list(_modules())


def test_every_package_has_a_layer():
    packages = {_package_of(name) for _, name, _ in ALL} - {"", "weights"}
    assert packages == set(LAYER), packages ^ set(LAYER)


def wrong_arrows(path: Path, name: str, package: str) -> list[str]:
    """The imports of module `name` (file `path`) that break the contract."""
    own = _package_of(name)
    own_layer = LAYER.get(own, TOP)
    wrong = []
    for target, names, line, top_level in _imports(path, package):
        if not target.startswith("dipr_ros"):
            continue
        to = _package_of(target)
        if not to and names:  # `from dipr_ros import x`: the subpackage x
            to = names[0] if names[0] in LAYER else ""
        if to == own or not to:
            continue
        if own == "core" and target in CORE_PLUGINS | {f"{p}.{n}" for p in CORE_PLUGINS for n in names}:
            if top_level:
                wrong.append(f"line {line}: {target} imported at module level (plug-ins load on use)")
            continue
        to_layer = LAYER[to]
        if to_layer > own_layer or (to_layer == own_layer and (own, to) not in SIDEWAYS):
            wrong.append(f"line {line}: {own} -> {to} ({target})")
    return wrong


def private_imports(path: Path, name: str, package: str) -> list[str]:
    """Private names (_x) that module `name` imports from another package."""
    own = _package_of(name)
    return [
        f"line {line}: {target}.{n}"
        for target, names, line, _ in _imports(path, package)
        if target.startswith("dipr_ros") and _package_of(target) != own
        for n in names
        if n.startswith("_") and not n.startswith("__")
    ]


@pytest.mark.parametrize("path, name, package", ALL, ids=[n for _, n, _ in ALL])
def test_imports_point_down(path, name, package):
    wrong = wrong_arrows(path, name, package)
    assert not wrong, f"{name}: " + "; ".join(wrong)


@pytest.mark.parametrize("path, name, package", ALL, ids=[n for _, n, _ in ALL])
def test_no_private_names_across_packages(path, name, package):
    wrong = private_imports(path, name, package)
    assert not wrong, f"{name} imports private names of another package: {wrong}"


def import_graph(modules) -> dict:
    """{module: {imported dipr_ros module: first line}} over (path, name, package) triples, every
    import statement counted (module level or in a function). `from pkg import x` is an import of
    the submodule pkg.x when there is one, else of pkg; the parents a submodule import runs first
    are not counted (a package's __init__ importing its submodules is no circle)."""
    known = {name for _, name, _ in modules}
    graph = {}
    for path, name, package in modules:
        edges = graph.setdefault(name, {})
        for target, names, line, _ in _imports(path, package):
            if not target.startswith("dipr_ros"):
                continue
            for to in [f"{target}.{n}" if f"{target}.{n}" in known else target for n in names] or [target]:
                while to not in known and "." in to:
                    to = to.rpartition(".")[0]
                if to in known and to != name:
                    edges.setdefault(to, line)
    return graph


def import_cycles(graph: dict) -> list[list[str]]:
    """The circles of `graph`: its strongly connected components of more than one module
    (Tarjan), each sorted, in order."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def _describe(graph: dict, cycle: list[str]) -> str:
    members = set(cycle)
    return ", ".join(
        f"{a} (line {line}) -> {b}" for a in cycle for b, line in sorted(graph[a].items()) if b in members
    )


def test_no_import_cycles():
    graph = import_graph(ALL)
    cycles = import_cycles(graph)
    assert not cycles, "modules that import each other: " + "; ".join(_describe(graph, c) for c in cycles)


def test_the_cycle_check_catches_a_deferred_circle(tmp_path):
    """A module-level import one way and a deferred one back (register_node <-> node_main as it
    was) is a circle; a package __init__ importing its submodule is not; neither is one way."""
    files = {
        "ros/__init__.py": "from .node import Node\n",
        "ros/node.py": "import sys\nfrom .main import main, usage\n",
        "ros/main.py": "def main():\n    from . import node\n\ndef usage():\n    pass\n",
        "ros/other.py": "from ..ros import node\nfrom .node import Node\n",
    }
    modules = []
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(exist_ok=True)
        path.write_text(text)
        parts = ["dipr_ros", *Path(rel).with_suffix("").parts]
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules.append((path, name, name if parts[-1] == "__init__" else name.rpartition(".")[0]))
    graph = import_graph(modules)
    assert graph["dipr_ros.ros.other"] == {"dipr_ros.ros.node": 1}
    cycles = import_cycles(graph)
    assert cycles == [["dipr_ros.ros.main", "dipr_ros.ros.node"]]
    assert _describe(graph, cycles[0]) == (
        "dipr_ros.ros.main (line 2) -> dipr_ros.ros.node, dipr_ros.ros.node (line 2) -> dipr_ros.ros.main"
    )
    (tmp_path / "ros/node.py").write_text("import sys\n")  # one way only
    assert import_cycles(import_graph(modules)) == []


def test_the_core_names_only_its_plug_ins():
    """A string like 'dipr_ros.network' in the core is a plug-in's module, nothing else."""
    for path, name, _ in ALL:
        if _package_of(name) == "core":
            for literal, line in _import_string_literals(path):
                assert literal in CORE_PLUGINS, f"{name} line {line}: {literal}"


def test_the_contract_catches_wrong_arrows(tmp_path):
    """The checker itself finds an io module importing the app, a sideways import, the network
    imported by the core at module level, and a private name across packages."""
    bad = tmp_path / "bad.py"
    bad.write_text(
        "import numpy\nfrom ..app.jobs import Job\nfrom ..core.config import _check_value\n"
        "from .pairs import PairSample\n"
    )
    assert wrong_arrows(bad, "dipr_ros.io.bad", "dipr_ros.io") == ["line 2: io -> app (dipr_ros.app.jobs)"]
    assert private_imports(bad, "dipr_ros.io.bad", "dipr_ros.io") == [
        "line 3: dipr_ros.core.config._check_value"
    ]
    bad.write_text("from ..network.config import NetworkConfig\n")
    assert wrong_arrows(bad, "dipr_ros.sim.bad", "dipr_ros.sim") == [
        "line 1: sim -> network (dipr_ros.network.config)"
    ]
    bad.write_text(
        "import dipr_ros.network\n\ndef f():\n    import dipr_ros.network\n    from ...tools import eval\n"
    )
    assert wrong_arrows(bad, "dipr_ros.core.matchers.bad", "dipr_ros.core.matchers") == [
        "line 1: dipr_ros.network imported at module level (plug-ins load on use)",
        "line 5: core -> tools (dipr_ros.tools)",
    ]


# dipr_batch: the engine (Dask distributed, an optional extra) is imported by its adapter only, and
# the adapter by the command line only, when it starts the engine: the rest of the batch logic runs
# and is tested without the engine installed
ENGINE_IMPORTS = {"dask", "distributed"}
ENGINE_ADAPTER = "dipr_ros.tools.batch.engine_dask"


def _external_imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_only_the_batch_engine_adapter_imports_the_engine():
    wrong = [
        name for path, name, _ in ALL if name != ENGINE_ADAPTER and _external_imports(path) & ENGINE_IMPORTS
    ]
    assert not wrong, f"import the engine outside {ENGINE_ADAPTER}: {wrong}"
    users = []
    for path, name, package in ALL:
        for target, names, _line, top_level in _imports(path, package):
            if target == ENGINE_ADAPTER or (target == "dipr_ros.tools.batch" and "engine_dask" in names):
                users.append((name, top_level))
    assert users == [("dipr_ros.tools.batch.cli", False)], users
