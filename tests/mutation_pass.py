"""A mutation pass over one source file: which small changes to it do the given tests catch?

    python tests/mutation_pass.py design/hold.py tests/test_plausibility.py tests/test_design_doc.py

Each mutant changes one site of the file's syntax tree: a comparison made strict or loose (or
``==`` and ``!=`` swapped), ``+``/``-`` or ``*``/``/`` swapped, ``and``/``or`` swapped, a
``not`` dropped, a numeric constant other than 0 and 1 scaled by ten (an integer: plus one).
The file is rewritten from the mutated tree (``ast.unparse``; the unmutated rewrite must pass
the tests, which is checked first), the tests run with ``-x`` and one process, and the file is
restored, also when the pass is interrupted. A mutant is *killed* when the tests fail. Prints
one line per mutant and the score; ``--json FILE`` writes them. ``--survivors-of FILE`` runs
only the survivors of an earlier pass's ``--json``, for a second, slower selection of tests.
Not collected by pytest (its name does not start with ``test_``): a pass takes minutes per
file.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPARE = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
           ast.Eq: ast.NotEq, ast.NotEq: ast.Eq}
ARITHMETIC = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}


def sites(tree: ast.AST) -> list:
    """The mutable nodes of ``tree``, in ``ast.walk`` order: (node, kind)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and type(node.ops[0]) in COMPARE:
            out.append((node, "compare"))
        elif isinstance(node, ast.BinOp) and type(node.op) in ARITHMETIC:
            out.append((node, "arithmetic"))
        elif isinstance(node, ast.BoolOp):
            out.append((node, "boolean"))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            out.append((node, "not"))
        elif (isinstance(node, ast.Constant) and type(node.value) in (int, float)
              and node.value not in (0, 1)):
            out.append((node, "constant"))
    return out


def mutate(node: ast.AST, kind: str) -> None:
    """Change ``node`` in place."""
    if kind == "compare":
        node.ops[0] = COMPARE[type(node.ops[0])]()
    elif kind == "arithmetic":
        node.op = ARITHMETIC[type(node.op)]()
    elif kind == "boolean":
        node.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
    elif kind == "not":
        node.op = ast.UAdd()  # `+x` for `not x`: the truth value of x itself
    else:
        node.value = node.value * 10 if isinstance(node.value, float) else node.value + 1


def run_tests(tests: list) -> bool:
    """True when the tests pass."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:randomly", "-n", "0", *tests]
    return subprocess.run(cmd, capture_output=True, cwd=ROOT).returncode == 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source")
    parser.add_argument("tests", nargs="+")
    parser.add_argument("--json", metavar="FILE")
    parser.add_argument("--survivors-of", metavar="FILE",
                        help="run only the mutants that survived in this earlier --json (of the "
                             "same source): a second, slower selection of tests for them")
    args = parser.parse_args(argv)
    path = (ROOT / args.source).resolve()
    original = path.read_text(encoding="utf-8")
    lines = original.splitlines()
    tree = ast.parse(original)
    results = []
    try:
        path.write_text(ast.unparse(tree), encoding="utf-8")
        if not run_tests(args.tests):
            print(f"{args.source}: the tests fail on the unmutated rewrite; nothing to learn",
                  file=sys.stderr)
            return 2
        count = len(sites(tree))
        chosen = range(count)
        if args.survivors_of:
            earlier = json.loads(Path(args.survivors_of).read_text(encoding="utf-8"))
            if len(earlier) != count:
                print(f"{args.survivors_of}: {len(earlier)} mutants, {args.source} makes "
                      f"{count}: not the same source", file=sys.stderr)
                return 2
            chosen = [k for k in range(count) if not earlier[k]["killed"]]
        for k in chosen:
            mutant = copy.deepcopy(tree)
            node, kind = sites(mutant)[k]
            mutate(node, kind)
            path.write_text(ast.unparse(mutant), encoding="utf-8")
            start = time.monotonic()
            killed = not run_tests(args.tests)
            code = lines[node.lineno - 1].strip()
            results.append({"site": k + 1, "line": node.lineno, "kind": kind, "killed": killed,
                            "code": code})
            print(f"{k + 1}/{count} line {node.lineno} {kind}: "
                  f"{'killed' if killed else 'SURVIVED'} ({time.monotonic() - start:.0f} s) "
                  f"{code[:80]}", flush=True)
    finally:
        path.write_text(original, encoding="utf-8")
    killed = sum(r["killed"] for r in results)
    print(f"{args.source}: {killed} of {len(results)} mutants killed")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
