"""MC/DC coverage of the generated step (harness/experiments/mcdc.py, the build's ``mcdc``
check; docs/firmware.md, "MC/DC coverage").

clang's instrumentation of both shipped folders, driven by every vector set: each decision of
``virco_step``, its input guard and its core goes both ways, each condition is seen true and
false, and every MC/DC condition has an independence pair except those that
``firmware_c/coverage/justifications.md`` lists; a listed one that is now covered fails too.
The double firmware stays within 1e-9 of the independent reference on every set, with the same
status words.
"""

from __future__ import annotations

import pytest
from conftest import in_ci

from virco import firmware_c
from virco.codegen.golden import GOLDEN
from virco.harness.experiments import mcdc
from virco.harness.runners.mcdc import ToolsMissing, find_tools

pytestmark = pytest.mark.slow

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}


@pytest.fixture(scope="module")
def tools():
    try:
        return find_tools()
    except ToolsMissing as exc:
        if in_ci():
            pytest.fail(f"{exc} -- CI must run this test, not skip it")
        pytest.skip(str(exc))


@pytest.mark.parametrize("real", ["double", "float"])
def test_every_pair_is_shown_or_justified(tools, real):
    cov, rows = mcdc.measure(FOLDERS[real])
    justified = mcdc.justifications(firmware_c.path("coverage", "justifications.md"))
    gaps = {g.key for g in cov.gaps}
    assert gaps - set(justified) == set(), "not covered and not justified"
    assert set(justified) - gaps == set(), "justified, but covered now: remove the row"
    # Every decision both ways and every condition true and false, in every measured function
    # (virco_step and virco_init hold no decision of their own: the guard and the core do).
    for name, f in cov.functions.items():
        assert f["decisions_covered"] == f["decisions"], name
        assert f["outcomes_covered"] == f["outcomes"], name
    assert cov.total("decisions") == (126, 126) and cov.total("outcomes") == (386, 386)
    assert cov.total("conditions") == (97 - len(justified), 97) == (95, 97)
    assert mcdc.judge(cov, rows, justified, against_reference=real == "double") == []
    if real == "double":
        worst = max(r["worst"] for r in rows.values() if r["worst"] is not None)
        assert 1e-11 <= worst <= mcdc.REL_TOL  # rounding: 4.8e-11 measured (contact loss)


def test_an_unjustified_gap_and_a_stale_row_fail_the_judgement(tools):
    """The same coverage judged against a file without its rows: both gaps are named; with a row
    for a pair the vectors now show (the reference below the view once was): that row is."""
    cov, rows = mcdc.measure(FOLDERS["double"])
    problems = mcdc.judge(cov, rows, {}, against_reference=True)
    assert len(problems) == 2 and all(p.startswith("not covered, not justified") for p in problems)
    assert any("C12 t37" in p for p in problems)
    justified = mcdc.justifications(firmware_c.path("coverage", "justifications.md"))
    stale = {**justified, "virco_core_step t57 C1 (p_35 <= x_ref_0) pair": "once uncovered"}
    assert mcdc.judge(cov, rows, stale, against_reference=True) == [
        "justified, but covered now: virco_core_step t57 C1 (p_35 <= x_ref_0) pair"]
