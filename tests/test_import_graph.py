"""The packages of agrivln import each other one way only (``/work/shared/design/architecture.md``).

Every module under ``src/agrivln`` is parsed with ``ast``; every import counts, including those
inside functions and under ``TYPE_CHECKING``. Each import is mapped to the top-level part of
agrivln it names (a sub-package such as ``data``, a top-level module such as ``actions``, or the
root package ``agrivln`` itself), giving the package graph.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import agrivln

SRC = Path(agrivln.__file__).parent

# The layers of the architecture, lowest first: a part may import the parts of lower layers,
# never those of its own layer or a higher one. From the design's arrows
#     cli -> demo -> evaluation, report, world, live, train -> agents -> perception, models
#     evaluation, report -> protocol -> data -> actions, _time
# with the order inside a row that today's code needs (and that keeps the graph acyclic):
# perception may use models; evaluation runs the world's closed loop; report, live and train
# sit on evaluation (report reads run folders through it). Parts that do not exist yet are
# listed so that their imports are checked the day they land.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("_time",),
    ("_limits",),  # the documented bounds
    ("_text", "_secrets"),  # text from outside shown safely; credentials never written
    ("_bounded",),  # bounded file reads and checked JSON
    ("_atomic",),  # crash-safe writes of a whole file
    ("_sqlite",),
    ("_extras",),  # which optional extras import  # the SQLite file of the response and perception caches
    ("_cluster",),  # joining a Ray cluster (the ray extra, loaded lazily)
    ("actions",),
    ("agrivln",),  # the root package: __version__
    ("data",),
    ("protocol",),
    ("models",),
    ("perception",),
    ("agents",),
    ("world",),
    ("options",),  # every command's options, declared once (over agents, protocol, models)
    ("evaluation",),
    ("report", "live", "train"),
    ("reproduce",),  # agrivln reproduce: experiments of run folders, priced, tabulated
    ("demo",),
    ("cli",),
    ("__main__",),  # python -m agrivln
)
RANK = {part: level for level, parts in enumerate(LAYERS) for part in parts}

# What the design says in words, checked on its own so a failure reads as the rule it breaks.
NEVER: dict[str, tuple[str, ...]] = {
    "data": ("protocol",),
    "protocol": ("agents", "models"),
    "models": ("agents",),
}


def _part_of(module: Path) -> str:
    parts = module.relative_to(SRC).parts
    if len(parts) == 1:
        return "agrivln" if parts[0] == "__init__.py" else parts[0][:-3]
    return parts[0]


def _imported_parts(module: Path, text: str | None = None) -> set[tuple[str, int]]:
    """``(part, line)`` of every agrivln part that ``module`` (or ``text`` as if it were
    ``module``) imports."""
    if text is None:
        text = module.read_text(encoding="utf-8")
    tree = ast.parse(text, filename=str(module))
    package = list(("agrivln",) + module.relative_to(SRC).parts[:-1])
    found: set[tuple[str, int]] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "agrivln":  # from agrivln import data, __version__
                names = [f"agrivln.{alias.name}" for alias in node.names]
            else:
                names = [target]
        for name in names:
            pieces = name.split(".")
            if pieces[0] != "agrivln":
                continue
            sub = pieces[1] if len(pieces) > 1 else "agrivln"
            if len(pieces) > 1 and not _is_part(sub):
                sub = "agrivln"  # a name defined in agrivln/__init__.py
            found.add((sub, node.lineno))
    return found


def _is_part(name: str) -> bool:
    return (SRC / name).is_dir() or (SRC / f"{name}.py").is_file() or name in RANK


def _graph() -> dict[tuple[str, str], list[str]]:
    """``(importer, imported)`` -> where (``file:line``), for imports between parts."""
    edges: dict[tuple[str, str], list[str]] = defaultdict(list)
    for module in sorted(SRC.rglob("*.py")):
        source = _part_of(module)
        for target, line in _imported_parts(module):
            if target != source:
                edges[(source, target)].append(f"{module.relative_to(SRC.parent)}:{line}")
    return edges


def _cycles(edges) -> list[list[str]]:
    """The strongly connected parts with more than one member (Tarjan's algorithm)."""
    nodes = sorted({n for edge in edges for n in edge})
    succ = defaultdict(list)
    for a, b in edges:
        succ[a].append(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in succ[node]:
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in nodes:
        if node not in index:
            visit(node)
    return found


def test_the_graph_is_read_from_every_kind_of_import():
    """Imports inside functions, under TYPE_CHECKING, relative and ``from agrivln import`` count."""
    edges = _graph()
    assert ("cli", "data") in edges and ("protocol", "data") in edges
    assert ("evaluation", "agrivln") in edges  # from agrivln import __version__ (in a function)
    assert ("evaluation", "agents") in edges
    text = "\n".join(
        [
            "from typing import TYPE_CHECKING",
            "if TYPE_CHECKING:",
            "    from agrivln.models import ChatModel",
            "def f():",
            "    import agrivln.train._fit",
            "    from ..world import WorldEnv",
            "    from agrivln import demo",
        ]
    )
    found = {part for part, _ in _imported_parts(SRC / "report" / "_probe.py", text)}
    assert found == {"models", "train", "world", "demo"}


def test_no_two_packages_import_each_other():
    """No cycle at all in the graph of agrivln's packages (direct or through others)."""
    edges = _graph()
    cycles = _cycles(edges)
    detail = [
        f"{a} -> {b} ({edges[(a, b)][0]})"
        for cycle in cycles
        for a in cycle
        for b in cycle
        if (a, b) in edges
    ]
    assert cycles == [], "import cycles between packages:\n  " + "\n  ".join(detail)


def test_imports_run_the_way_the_architecture_allows():
    """Each part imports only parts of lower layers (architecture.md's arrows)."""
    edges = _graph()
    unknown = sorted({n for edge in edges for n in edge} - set(RANK))
    assert unknown == [], f"parts missing from LAYERS in this test: {unknown} (add them)"
    wrong = [
        f"{a} (layer {RANK[a]}) imports {b} (layer {RANK[b]}) at {', '.join(where[:3])}"
        for (a, b), where in sorted(edges.items())
        if RANK[b] >= RANK[a]
    ]
    assert wrong == [], "imports against the architecture's direction:\n  " + "\n  ".join(wrong)


def test_what_the_design_says_each_package_knows_nothing_of():
    """data knows nothing of protocol; protocol nothing of agents or models; models not agents."""
    edges = _graph()
    for source, forbidden in NEVER.items():
        for target in forbidden:
            assert (source, target) not in edges, (
                f"{source} imports {target} at {', '.join(edges[(source, target)])}"
            )
