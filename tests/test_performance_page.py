"""docs/performance.md is what ``python -m benchmarks --markdown`` writes, not a page edited by
hand: its method is the benchmarks' current text, its table one run's rows, and the figures it
shares with the README agree with it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from benchmarks import page

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "performance.md"


def _rows(text: str) -> list[list[str]]:
    cells = [[c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
             for line in text.splitlines()
             if line.startswith("| ") and not line.startswith("| ---")]
    return cells[1:]  # the header row off


def test_the_page_is_the_benchmarks_output():
    text = PAGE.read_text(encoding="utf-8")
    assert text.startswith(page.HEADER + "\n")
    assert page.METHOD in text  # the method as the benchmarks state it now
    run = re.search(r"^`(python -m benchmarks[^`]*)` at \S+, on ", text, re.M)
    assert run and "--markdown docs/performance.md" in run.group(1)
    rows = _rows(text)
    assert rows and all(len(r) == len(page.Row._fields) for r in rows)
    assert {r[0].split()[0] for r in rows} <= {"1", "2", "3", "4", "5"}
    assert {"1", "3", "4"} <= {r[0].split()[0] for r in rows}  # figures no option leaves out


def test_the_page_and_the_readme_give_one_flash_figure():
    """The generated float firmware's flash (figure 2's note) is the README's, which
    tests/test_target_build.py checks against the cross build."""
    row = next(r for r in _rows(PAGE.read_text(encoding="utf-8"))
               if r[0] == "2 target instr/step, generated float")
    flash = re.search(r"flash (\d+)/\d+ B", row[5])
    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    assert flash and f"force brake: {flash.group(1)} B," in readme


def test_render_writes_rows_notes_and_the_run():
    table = [page.Row("1 a|b", "2 ns", "hand 1 ns", "2.00x", "<= 1.2x", "instr 3/2"),
             "  (figure 1: a note)", "    1.00 s  tests/test_x.py::test_y"]
    text = page.render(table, machine="CPU, 2 cores", command="python -m benchmarks --quick",
                       commit="abc1234-dirty", load=(1.25, 2.0), minutes=3.4)
    assert text.startswith(page.HEADER) and text.endswith("\n")
    assert "`python -m benchmarks --quick` at abc1234-dirty, on CPU, 2 cores; load average 1.2 " \
           "at the start and 2.0 at the end; 3 min." in text
    assert "| 1 a\\|b | 2 ns | hand 1 ns | 2.00x | <= 1.2x | instr 3/2 |" in text
    assert _rows(text)[0][0] == "1 a\\|b"
    assert "* figure 1: a note" in text and "* `1.00 s  tests/test_x.py::test_y`" in text


@pytest.mark.slow  # a subprocess
def test_a_page_whose_folder_is_missing_is_refused_before_the_run(tmp_path):
    import subprocess
    import sys

    target = tmp_path / "no_such_folder" / "performance.md"
    r = subprocess.run([sys.executable, "-m", "benchmarks", "--markdown", str(target)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == f"python -m benchmarks: --markdown {target}: its folder does not exist\n"
