"""The layers of docs/ARCHITECTURE.md, checked on the source: who may import whom.

The import graph is read from the source with ``ast`` (every ``import`` and ``from ... import``
of a first-party module, at module level or inside functions; ``if TYPE_CHECKING:`` blocks
excluded), so these tests see lazy imports too.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenegym", "agents")

#: Layers, bottom to top (docs/ARCHITECTURE.md). A module may import its own layer or below.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "base",
        (
            "scenegym.geometry",
            "scenegym.iou_kernels",
            "scenegym.presets",
            "scenegym.scene",
            "scenegym.records",
            "scenegym.sweeps",
            "scenegym.cli_support",
            "scenegym.version",
            "scenegym.progress",
        ),
    ),
    (
        "world",
        (
            "scenegym.maps",
            "scenegym.maps.stats",
            "scenegym.maps.crosswalks",
            "scenegym.traffic",
            "scenegym.traffic.signals",
            "scenegym.traffic.stops",
            "scenegym.traffic.pedestrians",
            "scenegym.traffic.cyclists",
            "scenegym.traffic.vru",
            "scenegym.sensors",
            "scenegym.scenario",
            "scenegym.world",
            "scenegym.realism",
        ),
    ),
    ("bev", ("scenegym.bev", "scenegym.raster")),
    (
        "evaluation",
        (
            "scenegym.metrics",
            "scenegym.targets",
            "scenegym.compliance",
            "scenegym.baselines",
            "scenegym.evaluation",
            "scenegym.bootstrap",
        ),
    ),
    ("dataset", ("scenegym.dataset",)),
    ("apps", ("scenegym.envs", "scenegym.viz", "scenegym.cli", "scenegym")),
    ("learner", ("agents",)),
)

#: First-party modules that may be imported lazily (inside a function): they import torch.
LAZY_ALLOWED = {"scenegym.dataset.samples"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _resolve(name: str) -> str | None:
    """The first-party module an imported dotted name refers to (the longest known prefix)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in MODULES:
            return candidate
    return None


def _imports(module: str) -> list[tuple[str, int, bool]]:
    """``(imported module, line, lazy)`` for every first-party import of ``module``."""
    tree = ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))
    is_pkg = MODULES[module].name == "__init__.py"
    found: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub, lazy)
                continue
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = module.split(".") if is_pkg else module.split(".")[:-1]
                    anchor = anchor[: len(anchor) - child.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                names = [f"{base}.{a.name}" for a in child.names] + [base]
            for name in names:
                target = _resolve(name)
                if target is not None and target != module:
                    found.append((target, child.lineno, lazy))
            visit(child, inner)

    visit(tree, False)
    # `from pkg import sub` yields both pkg.sub and pkg; keep the most specific per line.
    by_line: dict[tuple[int, bool], set[str]] = {}
    for target, line, lazy in found:
        by_line.setdefault((line, lazy), set()).add(target)
    out = []
    for (line, lazy), targets in by_line.items():
        for t in targets:
            if not any(o != t and o.startswith(t + ".") for o in targets):
                out.append((t, line, lazy))
    return sorted(set(out))


GRAPH = {m: _imports(m) for m in MODULES}


def _layer(module: str) -> int:
    best, best_len = -1, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            matches = module == prefix or module.startswith(prefix + ".")
            if matches and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def test_every_module_has_a_layer() -> None:
    missing = [m for m in MODULES if _layer(m) < 0]
    assert not missing, f"modules without a layer in docs/ARCHITECTURE.md / LAYERS: {missing}"


def test_scenegym_never_imports_agents() -> None:
    bad = [
        f"{m}:{line} imports {t}"
        for m, edges in GRAPH.items()
        if m.split(".")[0] == "scenegym"
        for t, line, _ in edges
        if t.split(".")[0] == "agents"
    ]
    assert not bad, bad


def test_imports_go_down_the_layers() -> None:
    bad = []
    for m, edges in GRAPH.items():
        for t, line, _ in edges:
            if _layer(t) > _layer(m):
                bad.append(
                    f"{m} ({LAYERS[_layer(m)][0]}):{line} imports {t} ({LAYERS[_layer(t)][0]})"
                )
    assert not bad, "\n".join(bad)


def _cycles() -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), over runtime imports.

    Importing ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__`` first, so a module that imports
    ``a.b.c`` from outside package ``a.b`` depends on those ``__init__`` modules too.
    """
    edges: dict[str, set[str]] = {m: set() for m in MODULES}
    for m in MODULES:
        for t, _, _ in GRAPH[m]:
            parts = t.split(".")
            for n in range(1, len(parts) + 1):
                target = ".".join(parts[:n])
                if target in MODULES and not m.startswith(target + ".") and target != m:
                    edges[m].add(target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                strong(w)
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

    for v in sorted(MODULES):
        if v not in index:
            strong(v)
    return out


def test_no_import_circles() -> None:
    assert _cycles() == []


def test_first_party_imports_at_module_top() -> None:
    bad = [
        f"{m}:{line} imports {t} inside a function"
        for m, edges in GRAPH.items()
        for t, line, lazy in edges
        if lazy and t not in LAZY_ALLOWED
    ]
    assert not bad, "\n".join(bad)


def test_no_test_module_imports_another() -> None:
    tests = {p.stem for p in (ROOT / "tests").glob("*.py")} - {"conftest", "__init__"}
    bad = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                head = name.removeprefix("tests.").split(".")[0]
                if head in tests and head != path.stem:
                    bad.append(f"{path.name}:{node.lineno} imports {name}")
    assert not bad, bad


def test_architecture_doc_names_every_package() -> None:
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    for _, prefixes in LAYERS:
        for prefix in prefixes:
            if prefix in ("scenegym", "agents"):
                continue
            short = prefix.removeprefix("scenegym.")
            assert re.search(rf"`(scenegym\.)?{re.escape(short)}`", doc), (
                f"docs/ARCHITECTURE.md does not describe `{prefix}`"
            )


_LEFTOVERS = [
    (re.compile(r"HELPERS\.md"), "citation of a docs/HELPERS.md that does not exist"),
    (re.compile(r"#\s*-{8,}|#\s*={3,}|#\s*-{2,3} .* -{2,3}\s*$", re.M), "section-marker comment"),
    (re.compile(r"#.*\b[Ii]ssue\s*#?\d+"), "issue number in a comment"),
    (re.compile(r"not available yet"), "a skip for something not built"),
]


@pytest.mark.parametrize("package", [*PACKAGES, "tests", "benchmarks", "examples"])
def test_no_leftovers(package: str) -> None:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        if path == Path(__file__):
            continue
        text = path.read_text()
        for pattern, what in _LEFTOVERS:
            for match in pattern.finditer(text):
                line = text.count("\n", 0, match.start()) + 1
                bad.append(f"{path.relative_to(ROOT)}:{line}: {what}")
    assert not bad, "\n".join(bad)


def test_no_import_guards_in_the_packages() -> None:
    """No ``try: import scenegym.X / agents.X except ImportError`` inside the packages."""
    bad = []
    for m, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Try):
                continue
            catches = any(
                isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError")
                for h in node.handlers
            )
            first_party = any(
                isinstance(s, (ast.Import, ast.ImportFrom))
                and any(
                    (getattr(s, "module", None) or a.name).split(".")[0] in PACKAGES
                    for a in s.names
                )
                for s in node.body
            )
            if catches and first_party:
                bad.append(f"{m}:{node.lineno}")
    assert not bad, bad
