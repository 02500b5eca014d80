"""Frama-C's EVA over the generated firmware (virco/proof.py, ``virco prove``): no run-time
error and ``|i| <= i_max`` at every step of an unbounded run (docs/firmware.md, "State bounds").

The driver calls ``virco_init`` with any reading of [-1, 1] m, then ``virco_step`` any number of
times with any reading and reference of [-1, 1] m each, and asserts the current's bound and
every accessor finite after each step. EVA must report no alarm and prove every assertion valid
for the shipped double and float folders, and must not prove a bound the firmware does not
keep.
"""

from __future__ import annotations

import json
import re
import shutil

import pytest
from conftest import require_tool
from test_cli import virco
from test_results_doc import undocumented

from virco.codegen.golden import GOLDEN
from virco.proof import ASSERTIONS, prove

pytestmark = pytest.mark.slow

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}


@pytest.mark.parametrize("real", ["double", "float"])
def test_eva_finds_no_alarm_and_proves_the_current_bound(real):
    require_tool("frama-c")
    p = prove(FOLDERS[real])
    assert p.real == real
    assert (p.alarms, p.valid, p.unknown, p.invalid, p.coverage) == (0, ASSERTIONS, 0, 0, 100.0)
    assert p.proven and re.match(r"\d+\.\d+", p.frama_c)


def test_a_bound_the_firmware_does_not_keep_is_not_proven(tmp_path):
    """The same analysis with the header's VIRCO_I_MAX halved (the step still clamps to its own
    2 A): the current's assertion is no longer valid (the accessors' still are), and the proof
    says so."""
    require_tool("frama-c")
    for name in ("virco.c", "virco.h", "design.json"):
        shutil.copy(FOLDERS["float"] / name, tmp_path / name)
    header = (tmp_path / "virco.h").read_text(encoding="utf-8")
    assert "#define VIRCO_I_MAX (2.0f)" in header
    (tmp_path / "virco.h").write_text(header.replace("#define VIRCO_I_MAX (2.0f)",
                                                     "#define VIRCO_I_MAX (1.0f)"),
                                      encoding="utf-8")
    p = prove(tmp_path)
    assert not p.proven and p.valid == ASSERTIONS - 1 and p.unknown + p.invalid == 1


def test_virco_prove_prints_one_line_a_folder_and_documents_its_json(tmp_path):
    require_tool("frama-c")
    out = tmp_path / "proof.json"
    r = virco("prove", FOLDERS["double"], "--json", out)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and "proof double" in lines[0] and "proven at every step" in lines[0]
    doc = json.loads(out.read_text())
    assert doc["proven"] is True and doc["folders"][0]["alarms"] == 0
    assert undocumented(out, "prove") == set()


def test_virco_prove_refuses_a_folder_that_is_not_generated_in_one_line(tmp_path):
    r = virco("prove", tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "not a generated folder" in r.stderr and "Traceback" not in r.stderr
