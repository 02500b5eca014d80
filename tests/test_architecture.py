"""The layers of docs/architecture.md: each folder imports only what its arrows point at."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Layer -> the layers it may import, besides itself, the package root (``__version__``) and
#: ``virco.outputs``, the one writer of files that every layer writing to disk goes through.
ALLOWED = {
    "design": set(),
    "codegen": {"design"},
    "harness.world": set(),
    "harness.reference": set(),
    "harness.runners": set(),
    "harness.experiments": {"design", "harness.world", "harness.reference", "harness.runners"},
    "virco": {"design", "codegen", "harness.world", "harness.reference", "harness.runners",
              "harness.experiments"},
}


def _layer(module: list[str]) -> str:
    """``["harness", "world", "plant"]`` -> ``"harness.world"``; the rest by top folder."""
    if module[0] == "harness" and len(module) > 1:
        return "harness." + module[1]
    return module[0] if module[0] in ("design", "codegen") else "virco"


def _imports():
    """(file, line, importing layer, imported module) of every import of virco's own code."""
    for top in ("design", "codegen", "harness", "virco"):
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[0] == "virco":
                parts = parts[1:]
            package = parts[:-1]
            if parts and parts[-1] == "__init__":
                parts = parts[:-1]
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.level:
                    base = package[:len(package) - (node.level - 1)]
                    target = base + (node.module.split(".") if node.module else [])
                elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("virco."):
                    target = node.module.split(".")[1:]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names if a.name.startswith("virco.")]
                    if not names:
                        continue
                    target = names[0].split(".")[1:]
                else:
                    continue
                yield path.relative_to(ROOT), node.lineno, _layer(parts or ["virco"]), target


def test_every_import_follows_an_arrow():
    wrong = []
    for path, line, layer, target in _imports():
        if not target or target == ["outputs"]:  # the root's __version__; the one file writer
            continue
        to = _layer(target)
        if to != layer and to not in ALLOWED[layer]:
            wrong.append(f"{path}:{line}: {layer} imports {'.'.join(target)} ({to})")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle_between_the_modules_of_virco():
    """virco/'s modules (build, report, check, outputs, ...) import each other one way only,
    lazy imports included."""
    graph: dict[str, set[str]] = {}
    for path, _, layer, target in _imports():
        if layer == "virco" and path.parts[0] == "virco" and len(path.parts) == 2 and target \
                and _layer(target) == "virco" and len(target) == 1:
            graph.setdefault(path.stem, set()).add(target[0])

    def reaches(a: str, b: str, seen: set[str]) -> bool:
        return any(n == b or (n not in seen and reaches(n, b, seen | {n}))
                   for n in graph.get(a, ()))

    cycles = sorted(f"{a} <-> {b}" for a in graph for b in graph[a] if reaches(b, a, {b}))
    assert not cycles, cycles
