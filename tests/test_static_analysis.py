"""cppcheck --enable=all --addon=misra over the generated firmware: every finding is a recorded
deviation (firmware_c/misra/deviations.md), and every recorded deviation is still needed.

A deviation row covers one finding id in one region of the code (the CasADi core, the template
wrapper, the header) and only on source lines matching its pattern, so a new violation of an
already deviated rule elsewhere is still caught.
"""

from __future__ import annotations

import collections
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import require_tool
from virco.codegen.golden import FIRMWARE_DIR, GOLDEN

MISRA_DIR = FIRMWARE_DIR / "misra"
FOLDERS = [g.path for g in GOLDEN if g.config.controller == "virco"]
CORE_BEGIN = "---- Numeric core"
CORE_END = "---- End of the numeric core"


def cppcheck_command(folder: Path) -> list[str]:
    """The command of deviations.md, on a copy of a generated folder."""
    return ["cppcheck", "--enable=all", "--addon=misra", "--std=c99",
            "--platform=arm32-wchar_t4", f"--suppressions-list={MISRA_DIR / 'suppressions.txt'}",
            "--xml", "--quiet", "-I", str(folder), str(folder / "virco.c")]


def deviations() -> list[dict]:
    """Rows of the deviations table: finding id, region, line pattern."""
    rows = []
    for line in (MISRA_DIR / "deviations.md").read_text().splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        if len(cells) == 5 and re.match(r"^(misra-c2012-[\d.]+|[a-zA-Z]+)$", cells[0]) \
                and cells[0] != "Finding":
            pattern = cells[3].strip("`").replace("\\|", "|")
            rows.append({"id": cells[0], "region": cells[2], "pattern": re.compile(pattern)})
    return rows


def _region_and_text(folder: Path, file: str, line: int) -> tuple[str, str]:
    path = Path(file)
    lines = (folder / path.name).read_text().splitlines()
    text = lines[line - 1].strip() if 0 < line <= len(lines) else ""
    if path.name == "virco.h":
        return "header", text
    begin = next(i for i, t in enumerate(lines, 1) if CORE_BEGIN in t)
    end = next(i for i, t in enumerate(lines, 1) if CORE_END in t)
    return ("core" if begin < line < end else "wrapper"), text


@pytest.fixture(scope="module")
def findings(tmp_path_factory):
    """(folder name, id, region, source line, message) of every finding, both folders."""
    require_tool("cppcheck")
    procs = []
    for folder in FOLDERS:
        # A copy: the addon writes virco.c.dump next to the source, which must not appear in
        # the checked-in folder (the golden test compares its file list).
        copy = tmp_path_factory.mktemp("cppcheck") / folder.name
        shutil.copytree(folder, copy)
        procs.append((copy, subprocess.Popen(cppcheck_command(copy), stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True)))
    out = []
    for copy, proc in procs:
        _, xml = proc.communicate(timeout=300)
        assert proc.returncode == 0, xml
        for error in ET.fromstring(xml).iter("error"):
            loc = error.find("location")
            if loc is None:
                out.append((copy.name, error.get("id"), "none", "", error.get("msg")))
                continue
            region, text = _region_and_text(copy, loc.get("file"), int(loc.get("line")))
            out.append((copy.name, error.get("id"), region, text, error.get("msg")))
    return out


def test_every_finding_is_a_recorded_deviation(findings):
    rows = deviations()
    assert rows, "deviations.md has no table rows"
    uncovered = [f for f in findings
                 if not any(r["id"] == f[1] and r["region"] == f[2] and r["pattern"].search(f[3])
                            for r in rows)]
    counts = collections.Counter((f[1], f[2]) for f in findings)
    print("findings per (id, region), both folders:", dict(sorted(counts.items())))
    assert not uncovered, "findings not in firmware_c/misra/deviations.md:\n" + "\n".join(
        f"  {folder}: {id_} in {region}: {text!r} ({msg})"
        for folder, id_, region, text, msg in uncovered[:40])


def test_every_recorded_deviation_is_still_needed(findings):
    stale = [r for r in deviations()
             if not any(r["id"] == f[1] and r["region"] == f[2] and r["pattern"].search(f[3])
                        for f in findings)]
    assert not stale, "deviations that match no finding any more (remove them): " + ", ".join(
        f"{r['id']} ({r['region']})" for r in stale)


def test_unused_functions_are_exactly_the_abi(findings):
    """The one non-MISRA deviation: cppcheck's unusedFunction may name the ABI and nothing else
    (an unused helper in the wrapper would be dead code)."""
    from virco.harness.runners.target import ABI
    names = {re.search(r"'(\w+)'", f[4]).group(1) for f in findings if f[1] == "unusedFunction"}
    assert names <= set(ABI), names - set(ABI)


def test_no_error_warning_or_portability_finding(findings):
    """Whatever the deviations say, cppcheck's own checks of severity error, warning or
    portability find nothing (MISRA and style findings are the ones deviated)."""
    bad = [f for f in findings if not (f[1].startswith("misra-") or f[1] == "unusedFunction")]
    assert not bad, bad
