"""The import graph of the ``fedmarl`` namespace, read from the source with ``ast``: no circle, no
bare ``sim`` / ``agents`` / ``coordinator`` import, the floors in order, and an import inside a
function only with a ``# lazy: <reason>`` comment on its line (docs/internals.md, "Imports").

Every import counts, the ones inside functions too: a lazy import is still a dependency, and
hiding a circle in a function body is what this test exists to refuse.
"""

from __future__ import annotations

import ast
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BARE = ("sim", "agents", "coordinator")
LAZY = "# lazy:"

# Which floors a floor may import (itself included). Bottom up: sim, the fedmarl core, agents,
# the coordinator's runtime, the experiment wing, the CLI.
ALLOWED = {
    "sim": {"sim"},
    "core": {"core"},
    "agents": {"agents", "core", "sim"},
    "runtime": {"runtime", "agents", "core", "sim"},
    "experiments": {"experiments", "runtime", "agents", "core", "sim"},
    "cli": {"cli", "experiments", "runtime", "agents", "core", "sim"},
}
# Third-party packages a floor never imports, anywhere.
FORBIDDEN_DEPS = {"sim": {"torch", "zenoh"}, "core": {"torch"}}


def floor(module: str) -> str:
    parts = module.split(".")
    if parts[:2] == ["fedmarl", "sim"]:
        return "sim"
    if parts[:2] == ["fedmarl", "agents"]:
        return "agents"
    if parts[:3] == ["fedmarl", "coordinator", "experiments"]:
        return "experiments"
    if parts[:2] == ["fedmarl", "coordinator"]:
        return "runtime"
    if parts[:2] in (["fedmarl", "cli"], ["fedmarl", "__main__"]):
        return "cli"
    return "core"


@dataclass
class Import:
    source: str  # the importing module
    target: str  # a module of the namespace, or the top-level name of anything else
    line: int
    in_function: bool
    marked: bool  # "# lazy: <reason>" on one of its lines
    internal: bool


@dataclass
class Graph:
    modules: dict[str, Path]
    imports: list[Import] = field(default_factory=list)

    def edges(self) -> dict[str, set[str]]:
        out: dict[str, set[str]] = {m: set() for m in self.modules}
        for i in self.imports:
            if i.internal and i.target != i.source:
                out[i.source].add(i.target)
        return out


def package_dirs(root: Path) -> dict[str, Path]:
    """The installed package -> its folder, from pyproject.toml's setuptools ``package-dir``."""
    doc = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    return {pkg: root / d for pkg, d in doc["tool"]["setuptools"]["package-dir"].items()}


def collect(dirs: dict[str, Path]) -> dict[str, Path]:
    """Module name -> file, for every .py file under each package's folder (the folders are
    side by side: ``sim/`` is ``fedmarl.sim``, not ``fedmarl``'s)."""
    mods: dict[str, Path] = {}
    for pkg, d in dirs.items():
        for p in sorted(d.rglob("*.py")):
            parts = list(p.relative_to(d).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([pkg, *parts])] = p
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    while name:
        if name in mods:
            return name
        name = name.rpartition(".")[0]
    return None


def build_graph(mods: dict[str, Path]) -> Graph:
    g = Graph(mods)
    for mod, path in mods.items():
        text = path.read_text(encoding="utf-8")
        lines = text.splitlines()
        is_pkg = path.name == "__init__.py"

        def visit(node: ast.AST, in_function: bool) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    span = lines[child.lineno - 1 : (child.end_lineno or child.lineno)]
                    marked = any(LAZY in ln and ln.split(LAZY, 1)[1].strip() for ln in span)
                    for target, internal in targets(child):
                        g.imports.append(Import(mod, target, child.lineno, in_function, marked, internal))
                inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                visit(child, inner)

        def targets(node) -> list[tuple[str, bool]]:
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join(pkg + ([base] if base else []))
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            out = []
            for n in names:
                hit = _resolve(n, mods)
                out.append((hit, True) if hit is not None else (n.split(".")[0], False))
            return out

        visit(ast.parse(text, filename=str(path)), False)
    return g


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a path a -> ... -> a) per strongly connected component with more than one
    module (Tarjan), in a stable order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    out = []
    for comp in comps:
        inside = set(comp)
        start = comp[0]
        # breadth-first back to the start, within the component: the shortest circle through it
        prev: dict[str, str] = {}
        frontier, seen, found = [start], {start}, None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(edges[v] & inside):
                    if w == start:
                        found = v
                        break
                    if w not in seen:
                        seen.add(w)
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path = [found]
        while path[-1] != start:
            path.append(prev[path[-1]])
        out.append([start, *reversed(path[:-1]), start] if len(path) > 1 else [start, found, start])
    return out


def problems(g: Graph) -> list[str]:
    """Every rule the graph breaks, one line each."""
    out = []
    for c in cycles(g.edges()):
        out.append("import circle: " + " -> ".join(c))
    for i in g.imports:
        path = g.modules[i.source]
        where = f"{path.relative_to(REPO) if path.is_relative_to(REPO) else path.name}:{i.line}"
        if not i.internal and i.target in BARE:
            out.append(f"{where}: bare `{i.target}` import (import it as fedmarl.{i.target})")
        if i.internal and floor(i.target) not in ALLOWED[floor(i.source)]:
            out.append(f"{where}: {i.source} ({floor(i.source)}) imports {i.target} ({floor(i.target)})")
        if not i.internal and i.target in FORBIDDEN_DEPS.get(floor(i.source), ()):
            out.append(f"{where}: {i.source} ({floor(i.source)}) imports {i.target}")
        if i.in_function and not i.marked:
            out.append(f"{where}: an import inside a function without `{LAZY} <reason>` on its line")
    return sorted(set(out))


@pytest.fixture(scope="module")
def graph() -> Graph:
    return build_graph(collect(package_dirs(REPO)))


def test_the_namespace_is_walked_whole(graph):
    got = set(graph.modules)
    for m in ("fedmarl.cli", "fedmarl.sim.core", "fedmarl.sim.scenarios.encircle_v0", "fedmarl.agents.learners.base"):
        assert m in got
    assert "fedmarl.coordinator.plan" in got and "fedmarl.coordinator.experiments.evaluate" in got
    assert len(graph.imports) > 300


def test_the_package_breaks_no_import_rule(graph):
    found = problems(graph)
    assert not found, "\n".join(found)


def test_the_experiment_wing_is_used_by_nothing_but_the_cli(graph):
    users = {i.source for i in graph.imports if i.internal and floor(i.target) == "experiments"}
    assert {floor(u) for u in users} <= {"experiments", "cli"}, sorted(users)


# --------------------------------------------------------------------------- the checker itself


def _tree(tmp_path: Path, files: dict[str, str]) -> Graph:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    dirs = {"fedmarl": tmp_path / "fedmarl", "fedmarl.sim": tmp_path / "sim", "fedmarl.agents": tmp_path / "agents"}
    return build_graph(collect(dirs))


def test_a_circle_through_a_function_body_is_found_and_printed(tmp_path):
    g = _tree(
        tmp_path,
        {
            "fedmarl/__init__.py": "",
            "agents/__init__.py": "",
            "agents/a.py": "from fedmarl.agents import b\n",
            "agents/b.py": "def f():\n    from fedmarl.agents.c import x  # lazy: a reason\n",
            "agents/c.py": "from fedmarl.agents.a import y\n",
        },
    )
    assert problems(g) == [
        "import circle: fedmarl.agents.a -> fedmarl.agents.b -> fedmarl.agents.c -> fedmarl.agents.a"
    ]


def test_bare_imports_floors_and_unmarked_lazy_imports_are_refused(tmp_path):
    g = _tree(
        tmp_path,
        {
            "fedmarl/__init__.py": "",
            "fedmarl/core.py": "from fedmarl.agents import a\n",
            "sim/__init__.py": "import torch\n",
            "agents/__init__.py": "",
            "agents/a.py": "import sim\n\ndef f():\n    import numpy\n\ndef g():\n    import json  # lazy:\n",
        },
    )
    found = problems(g)
    assert len(found) == 5, found
    assert any("bare `sim` import" in p for p in found)
    assert any("fedmarl.core (core) imports fedmarl.agents.a (agents)" in p for p in found)
    assert any("fedmarl.sim (sim) imports torch" in p for p in found)
    assert sum("without `# lazy: <reason>`" in p for p in found) == 2  # the marker needs its reason too
