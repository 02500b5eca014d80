"""The README stays lean and true: its commands run as written, its factory flow is the
walk-through that runs from the wheel, and every file the pages name exists."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from test_walkthrough import commands

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, ROOT / "examples" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: The checkout's top folders, as the pages name files in them.
TOPS = ("virco", "design", "codegen", "harness", "firmware_c", "tests", "docs", "benchmarks",
        "examples", ".ci")


def section(title: str) -> str:
    """The README's text under ``## title``, to the next ``## ``."""
    text = README.read_text(encoding="utf-8")
    parts = re.split(r"^## ", text, flags=re.M)
    found = [p for p in parts if p.startswith(title)]
    assert len(found) == 1, f"README has no section {title!r}"
    return found[0]


def sh_lines(text: str) -> list[str]:
    """The command lines of the sh blocks in ``text``: continuations joined, comments dropped."""
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                lines.append(line)
    return lines


def test_the_readme_is_lean():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 200


def test_the_factory_flow_is_the_walkthrough_that_runs_from_the_wheel():
    """tests/test_walkthrough.py runs examples/README.md line by line from the wheel; the
    README's flow is made of those lines, so it runs as written too."""
    flow = sh_lines(section("Factory flow").split("For that, sign")[0])
    assert [line.split()[:2] for line in flow] == [["mkdir", "-p"], ["virco", "identify"],
                                                    ["virco", "build"], ["virco", "verify"]]
    walkthrough = commands(ROOT / "examples" / "README.md")
    assert [line for line in flow if line not in walkthrough] == []


def test_every_file_the_pages_name_exists():
    pattern = re.compile(rf"(?<![\w/.-])((?:{'|'.join(map(re.escape, TOPS))})/[\w./*-]*[\w*])")
    missing = []
    for page in PAGES:
        for path in pattern.findall(page.read_text(encoding="utf-8")):
            if re.search(r"[A-Z]{3,}", path.rsplit("/", 1)[-1]):  # a placeholder: design/NAME.py
                continue
            if not (list(ROOT.glob(path)) if "*" in path else (ROOT / path).exists()):
                missing.append(f"{page.relative_to(ROOT)}: {path}")
    assert missing == []


def test_the_readme_lists_every_page_of_the_docs():
    listed = set(re.findall(r"^\| `(docs/[\w-]+\.md)` \|", section("Documentation"), re.M))
    assert listed == {f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")}


@pytest.mark.slow
def test_the_two_commands_run_as_written(tmp_path):
    """The README's generate and simulate lines, in an empty folder, in order."""
    lines = sh_lines(section("The two commands"))
    assert len(lines) >= 6 and all(line.startswith("virco ") for line in lines)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    for line in lines:
        r = subprocess.run(["bash", "-c", line], capture_output=True, text=True, cwd=tmp_path,
                           env=env, timeout=600)
        assert r.returncode == 0, (line, r.stdout[-1000:], r.stderr[-1000:])
    assert (tmp_path / "mydevice.toml").is_file()
    assert (tmp_path / "out" / "mydevice_float" / "virco.c").is_file()
