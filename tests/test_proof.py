"""Frama-C's EVA over the generated firmware (virco/proof.py, ``virco prove``): no run-time
error, ``|i| <= i_max`` and every state within its bound at every step of an unbounded run
(docs/firmware.md, "State bounds").

The driver calls ``virco_init`` with any value of the real type (NaN and the infinities
included), then ``virco_step`` any number of times with any reading and reference each, and
asserts the current's bound, every accessor finite and every state within design.json's bound
after each step. EVA must report no alarm and prove every assertion valid for the shipped
double and float folders, and must not prove a bound the firmware does not keep.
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
from virco.proof import FIXED_ASSERTIONS, prove

pytestmark = pytest.mark.slow

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}


@pytest.mark.parametrize("real", ["double", "float"])
def test_eva_finds_no_alarm_and_proves_the_current_bound(real):
    require_tool("frama-c")
    p = prove(FOLDERS[real])
    assert p.real == real
    design = json.loads((FOLDERS[real] / "design.json").read_text())
    # The current, four accessors, then each of the 17 real and 8 integer states.
    assert len(design["state"]) + len(design["int_state"]) == len(design["state_bounds"]) == 25
    assert p.assertions == FIXED_ASSERTIONS + 25 == 30
    assert (p.alarms, p.valid, p.unknown, p.invalid, p.coverage) == (0, 30, 0, 0, 100.0)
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
    assert not p.proven and p.valid == p.assertions - 1 and p.unknown + p.invalid == 1


def test_a_state_bound_the_firmware_does_not_keep_is_not_proven(tmp_path):
    """design.json's bound of zs2 (the GeLESO's velocity) halved: the firmware still clamps to
    its own, so exactly that assertion is no longer valid."""
    require_tool("frama-c")
    for name in ("virco.c", "virco.h"):
        shutil.copy(FOLDERS["double"] / name, tmp_path / name)
    design = json.loads((FOLDERS["double"] / "design.json").read_text())
    bound = next(b for b in design["state_bounds"] if b["state"] == "zs2")
    bound["hi"] /= 2
    (tmp_path / "design.json").write_text(json.dumps(design))
    p = prove(tmp_path)
    assert not p.proven and p.alarms == 0
    assert p.valid == p.assertions - 1 and p.unknown + p.invalid == 1


def test_nan_and_the_infinities_are_inputs_of_the_proof(tmp_path):
    """The step's guard of its inputs without its NaN test (``x == x``, false for NaN alone),
    relying on the range tests alone: right in C, where NaN fails both, but an interval analysis
    does not exclude NaN on their branches, and the proof fails. With finite inputs alone it
    would not."""
    require_tool("frama-c")
    for name in ("virco.h", "design.json"):
        shutil.copy(FOLDERS["float"] / name, tmp_path / name)
    code = (FOLDERS["float"] / "virco.c").read_text(encoding="utf-8")
    assert code.count("    if (x == x) {") == 1
    (tmp_path / "virco.c").write_text(code.replace("    if (x == x) {", "    if (1) {"),
                                      encoding="utf-8")
    p = prove(tmp_path)
    assert not p.proven and p.unknown + p.invalid >= 1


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
