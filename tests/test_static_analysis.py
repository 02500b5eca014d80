"""cppcheck --enable=all --addon=misra over the generated firmware: every finding is a recorded
deviation (misra/deviations.md of virco.firmware_c), and every recorded deviation is still
needed.

The analysis itself is :mod:`virco.harness.runners.misra` (``virco build`` runs it as its ``misra``
check); here it runs on the checked-in folders. A deviation row covers one finding id in one
region of the code (the CasADi core, the template wrapper, the header) and only on source
lines matching its pattern, so a new violation of an already deviated rule elsewhere is still
caught.
"""

from __future__ import annotations

import collections

import pytest

from conftest import require_tool
from virco.codegen.golden import GOLDEN
from virco.harness.runners import misra
from virco.harness.runners.target import ABI

#: A whole build (or whole-folder analysis) per module: the quick loop (-m 'not slow') skips it.
pytestmark = pytest.mark.slow

FOLDERS = {g.path.name: g.path for g in GOLDEN if g.config.controller == "virco"}


@pytest.fixture(scope="module")
def result():
    require_tool("cppcheck")
    return misra.analyse(FOLDERS)


def test_the_deviations_are_the_shipped_ones():
    """The table the build reads is the package's, and it parses into rows."""
    assert misra.MISRA_DIR.name == "misra" and (misra.MISRA_DIR / "suppressions.txt").is_file()
    rows = misra.deviations()
    assert rows, "deviations.md has no table rows"
    assert {r["region"] for r in rows} <= {"core", "wrapper", "header"}


def test_every_finding_is_a_recorded_deviation(result):
    counts = collections.Counter((f.id, f.region) for f in result.findings)
    print("findings per (id, region), both folders:", dict(sorted(counts.items())))
    assert {f.folder for f in result.findings} == set(FOLDERS)  # both analysed, both flagged
    assert not result.uncovered, "findings not in firmware_c/misra/deviations.md:\n" + \
        "\n".join("  " + f.describe() for f in result.uncovered[:40])
    assert result.clean


def test_every_recorded_deviation_is_still_needed(result):
    assert not result.stale, "deviations that match no finding any more (remove them): " + \
        ", ".join(f"{r['id']} ({r['region']})" for r in result.stale)


def test_unused_functions_are_exactly_the_abi(result):
    """The one non-MISRA deviation: cppcheck's unusedFunction may name the ABI and nothing else
    (an unused helper in the wrapper would be dead code)."""
    names = {f.message for f in result.findings if f.id == "unusedFunction"}
    assert names and not result.unused_outside_abi, result.unused_outside_abi
    assert all(any(f"'{a}'" in n for a in ABI) for n in names)


def test_no_error_warning_or_portability_finding(result):
    """Whatever the deviations say, cppcheck's own checks of severity error, warning or
    portability find nothing (MISRA and style findings are the ones deviated)."""
    assert not result.not_misra, result.not_misra


def test_an_undeviated_finding_makes_the_folder_unclean(tmp_path):
    """Negative control: a wrapper with a rule the table does not deviate (an unused static
    function, a goto) is reported as uncovered."""
    require_tool("cppcheck")
    folder = tmp_path / "bad"
    folder.mkdir()
    src = FOLDERS["eggsense_table1_float"]
    (folder / "virco.h").write_text((src / "virco.h").read_text())
    (folder / "virco.c").write_text((src / "virco.c").read_text() + (
        "\nstatic int virco_unused_helper(int a)\n{\n    if (a > 0) {\n        goto out;\n"
        "    }\n    a = 1;\nout:\n    return a;\n}\n"))
    res = misra.analyse({"bad": folder})
    assert not res.clean
    ids = {f.id for f in res.uncovered}
    assert "misra-c2012-15.1" in ids  # goto
    assert "virco_unused_helper" in {n for n in res.unused_outside_abi} or \
        any("virco_unused_helper" in f.message for f in res.uncovered)
