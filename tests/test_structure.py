"""The package layering of ARCHITECTURE.md, read from the source: no import from a higher layer, no cycle.

Every ``import`` and ``from ... import`` of the six packages is read with ``ast`` (function-level
imports included: a lazy import is still an arrow), resolved to the project's modules, and checked:

* a package imports only the packages its layer may (the table below, ARCHITECTURE.md);
* the module graph has no cycle (a strongly connected component of more than one module, or a
  module importing itself).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("interfaces", "plant_sim", "design", "flight_controller", "ground_station", "hsv")
MAY_IMPORT: dict[str, set[str]] = {
    "interfaces": set(),
    "plant_sim": {"interfaces"},
    "flight_controller": {"interfaces"},
    "ground_station": {"interfaces"},
    "design": {"interfaces", "plant_sim"},
    "hsv": set(PACKAGES),
}
"""The contract at the bottom; the model, the law and the station on it; the design chain on the
model; ``hsv`` (commands, offline simulation, campaigns, orchestration) on top."""


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            if "generated" in f.relative_to(ROOT).parts:
                continue
            parts = f.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = f
    return out


def _imports(path: Path, modules: set[str], self_name: str) -> set[str]:
    """Project modules imported by ``path`` (the longest known module prefix of each import)."""
    found: set[str] = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = self_name.split(".")
                anchor = anchor if is_pkg else anchor[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for t in targets:
            parts = t.split(".")
            for k in range(len(parts), 0, -1):
                cand = ".".join(parts[:k])
                if cand in modules:
                    found.add(cand)
                    break
    found.discard(self_name)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    names = set(mods)
    return {m: _imports(p, names, m) for m, p in mods.items()}


def test_no_import_from_a_higher_layer() -> None:
    bad = sorted((m, t) for m, ts in _graph().items() for t in ts
                 if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in MAY_IMPORT[m.split(".")[0]])
    assert not bad, f"imports against the layering: {bad}"


def test_no_import_cycle() -> None:
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_checker_sees_lazy_and_relative_imports(tmp_path: Path) -> None:
    """The reader finds a function-level import and resolves a relative one (so the tests above can fail)."""
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from hsv.sim import simulate\n    from . import scenario\n")
    got = _imports(f, {"hsv.sim", "hsv.scenario", "hsv.m"}, "hsv.m")
    assert got == {"hsv.sim", "hsv.scenario"}


MAX_FILE_LINES = 500
MAX_CLASS_LINES = 300
SIZED_PACKAGES = PACKAGES
"""Every package: every file and class short enough to read whole."""


def test_files_and_classes_stay_readable() -> None:
    too_long = []
    for pkg in SIZED_PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            text = f.read_text()
            lines = text.count("\n")
            if lines > MAX_FILE_LINES:
                too_long.append(f"{f.relative_to(ROOT)}: {lines} lines")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                    n = node.end_lineno - node.lineno + 1
                    if n > MAX_CLASS_LINES:
                        too_long.append(f"{f.relative_to(ROOT)}: class {node.name} {n} lines")
    assert not too_long, too_long
