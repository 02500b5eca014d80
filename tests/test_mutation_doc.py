"""docs/design.md's mutation passes ("Mutation passes") describe the sources they ran on: each
row's count of mutants is what tests/mutation_pass.py makes of the file at the commit the row
names, the killed and surviving mutants add up to it, and every surviving mutant listed is a
site of that file, at the line given, holding the code quoted.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
from mutation_pass import sites  # noqa: E402

PAGE = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
SECTION = PAGE[PAGE.index("## Mutation passes"):]
ROWS = re.findall(r"^\| `([\w/]+\.py)` \| `([0-9a-f]{7,40})` \| (\d+) \| (\d+) \| (\d+) \|",
                  SECTION, flags=re.M)
SURVIVORS = re.findall(r"^- `([\w/]+\.py)` line (\d+), `([^`]+)`", SECTION, flags=re.M)


def _at(commit: str, source: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{source}"],
                          capture_output=True, text=True, check=True).stdout


def test_the_page_has_a_row_per_source():
    assert {row[0] for row in ROWS} == {"design/control_law.py", "design/hold.py",
                                        "virco/build.py", "codegen/c_text.py"}


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_each_row_counts_the_mutants_of_its_commit(row):
    source, commit, mutants, killed, survive = row
    tree = ast.parse(_at(commit, source))
    assert len(sites(tree)) == int(mutants)
    assert int(killed) + int(survive) == int(mutants)
    listed = [s for s in SURVIVORS if s[0] == source]
    assert len(listed) == int(survive), source


@pytest.mark.parametrize("survivor", SURVIVORS, ids=[f"{s[0]}:{s[1]}" for s in SURVIVORS])
def test_each_survivor_is_a_site_of_its_file(survivor):
    source, line, code = survivor
    commit = next(r[1] for r in ROWS if r[0] == source)
    text = _at(commit, source)
    assert code in text.splitlines()[int(line) - 1], (source, line)
    assert int(line) in {node.lineno for node, _ in sites(ast.parse(text))}
