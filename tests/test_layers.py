"""The package's import graph: no import cycle between modules, and the layers point one way.

Every module of ``octovox_jax`` is parsed with ``ast`` (nothing is imported), and every ``import``
statement counts, also those inside functions: a lazy import is still a dependency. Importing a
submodule runs its package's ``__init__`` first, but that is not counted as a dependency on the
``__init__`` (an ``__init__`` that re-exports its own submodules would otherwise close a cycle with
each of them); ``from package import name`` of a name that is not a submodule does count as one.
Imports spelled as strings (``importlib.import_module``) are not followed.
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "octovox_jax"

# The layers, lowest first, by the first name under octovox_jax ("__init__" is the package's own
# octovox_jax/__init__.py: make(), list_agents(), list_scenes()). A module may import its own layer
# and the layers below it, never one above. A new subpackage or top-level module goes in here.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("_mjx_import",),  # imported first by the packages that use MJX; imports nothing
    ("api", "hoist"),  # the env/trainer contract, and jit with arrays as arguments: import neither
    ("scenes",),
    ("physics", "sensors"),
    ("maps", "semantics"),
    ("env",),
    ("__init__",),
    ("rl",),
    ("eval", "experiments", "export", "app"),
)
# Lower layers that a layer may still not import, and why.
FORBIDDEN: dict[str, tuple[tuple[str, ...], str]] = {
    "rl": (
        ("scenes", "physics", "sensors", "maps", "semantics", "env", "__init__"),
        "the trainers know the env only through the Brax API",
    ),
}


@dataclasses.dataclass(frozen=True)
class Edge:
    """One import: ``source`` (a module) imports ``target`` at ``path:line``."""

    source: str
    target: str
    path: str
    line: int

    def __str__(self) -> str:
        return f"{self.path}:{self.line} imports {self.target}"


def module_files(root: Path, package: str) -> dict[str, Path]:
    """{dotted module name: file} of every module of ``package`` (a folder under ``root``)."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _known_prefix(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of the dotted ``name`` that is one of ``modules``."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in modules:
            return ".".join(parts[:n])
    return None


def import_edges(root: Path, package: str) -> list[Edge]:
    """Every import from one module of ``package`` to another, in file and line order."""
    modules = module_files(root, package)
    edges = set()
    for source, path in modules.items():
        rel = path.relative_to(root).as_posix()
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
            targets = []
            if isinstance(node, ast.Import):
                targets = [_known_prefix(alias.name, modules) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the module's own package, up level - 1
                    here = source.split(".") if is_package else source.split(".")[:-1]
                    here = here[: len(here) - (node.level - 1)]
                    base = ".".join(here + ([base] if base else []))
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in modules else _known_prefix(base, modules))
            for target in targets:
                if target is not None and target != source:
                    edges.add(Edge(source, target, rel, node.lineno))
    return sorted(edges, key=lambda e: (e.path, e.line, e.target))


def layer_of(module: str) -> str:
    """The ``LAYERS`` key of a module: the first name under the package."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def find_cycle(edges: list[Edge]) -> list[Edge] | None:
    """One import cycle as its edges (the first found by a depth-first search), or None."""
    graph: dict[str, list[Edge]] = {}
    for e in edges:
        graph.setdefault(e.source, []).append(e)
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[Edge] = []

    def visit(node: str) -> list[Edge] | None:
        state[node] = 1
        for e in graph.get(node, []):
            if state.get(e.target) == 1:
                start = next(i for i, p in enumerate(path) if p.source == e.target)
                return path[start:] + [e] if path else [e]
            if e.target not in state:
                path.append(e)
                found = visit(e.target)
                if found:
                    return found
                path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def package_edges(edges: list[Edge]) -> list[Edge]:
    """The imports between subpackages (and top-level modules), named by their ``LAYERS`` keys."""
    return [
        dataclasses.replace(e, source=layer_of(e.source), target=layer_of(e.target))
        for e in edges
        if layer_of(e.source) != layer_of(e.target)
    ]


def layer_violations(edges: list[Edge]) -> list[str]:
    """A message for every import that points up the layers or into a ``FORBIDDEN`` layer."""
    rank = {name: i for i, names in enumerate(LAYERS) for name in names}
    out = []
    for e in edges:
        src, dst = layer_of(e.source), layer_of(e.target)
        if rank[dst] > rank[src]:
            out.append(f"{e}: {src} (layer {rank[src]}) may not import {dst} (layer {rank[dst]})")
        elif dst in FORBIDDEN.get(src, ((), ""))[0]:
            out.append(f"{e}: {src} may not import {dst} ({FORBIDDEN[src][1]})")
    return out


@pytest.fixture(scope="module")
def edges() -> list[Edge]:
    return import_edges(ROOT, PACKAGE)


def test_the_graph_is_the_package(edges):
    # A wrong root or a parser that skips imports would make the other tests pass vacuously.
    found = {(e.source, e.target) for e in edges}
    assert ("octovox_jax.env.env", "octovox_jax.scenes.builder") in found
    assert ("octovox_jax.env.env", "octovox_jax.sensors.visibility") in found
    assert ("octovox_jax.scenes", "octovox_jax.scenes.builder") in found
    assert len(module_files(ROOT, PACKAGE)) > 50


def test_every_module_has_a_layer():
    layered = {name for names in LAYERS for name in names}
    missing = sorted({layer_of(m) for m in module_files(ROOT, PACKAGE)} - layered)
    assert not missing, f"not in LAYERS of tests/test_layers.py: {missing}"


def test_no_import_cycle(edges):
    cycle = find_cycle(edges)
    assert cycle is None, (
        "import cycle: "
        + " -> ".join([cycle[0].source] + [e.target for e in cycle])
        + "\n"
        + "\n".join(map(str, cycle))
    )


def test_no_import_cycle_between_subpackages(edges):
    # Layers rule out cycles across layers; this covers the packages that share one.
    cycle = find_cycle(package_edges(edges))
    assert cycle is None, "subpackages import each other:\n" + "\n".join(map(str, cycle))


def test_layers_point_one_way(edges):
    bad = layer_violations(edges)
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_the_checks_find_what_they_look_for(tmp_path):
    # A tiny package: a cycle through a relative import, and an upward import inside a function.
    files = {
        "__init__.py": "",
        "scenes/__init__.py": "from .a import thing\n",
        "scenes/a.py": "from octovox_jax.scenes import b\nthing = 1\n",
        "scenes/b.py": "import octovox_jax.scenes.a\n",
        "physics/__init__.py": "",
        "physics/c.py": "def f():\n    from octovox_jax.env.e import g\n",
        "env/__init__.py": "",
        "env/e.py": "from octovox_jax.physics import c\ng = 1\n",
        "rl/__init__.py": "",
        "rl/r.py": "import octovox_jax.env\n",
    }
    for name, text in files.items():
        (tmp_path / PACKAGE / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / PACKAGE / name).write_text(text)
    edges = import_edges(tmp_path, PACKAGE)
    pairs = {(e.source, e.target) for e in edges}
    assert ("octovox_jax.scenes", "octovox_jax.scenes.a") in pairs  # relative
    assert ("octovox_jax.physics.c", "octovox_jax.env.e") in pairs  # inside a function
    assert ("octovox_jax.rl.r", "octovox_jax.env") in pairs  # a package
    cycle = find_cycle(edges)
    assert cycle is not None
    assert {e.source for e in cycle} in (
        {"octovox_jax.scenes.a", "octovox_jax.scenes.b"},
        {"octovox_jax.physics.c", "octovox_jax.env.e"},
    )
    assert find_cycle([e for e in edges if e.source != "octovox_jax.scenes.b"])
    assert {e.source for e in find_cycle(package_edges(edges))} == {"physics", "env"}
    bad = layer_violations(edges)
    assert len(bad) == 2, bad
    assert bad[0].startswith("octovox_jax/physics/c.py:2 imports octovox_jax.env.e: physics")
    assert bad[1].startswith("octovox_jax/rl/r.py:1 imports octovox_jax.env: rl may not")
