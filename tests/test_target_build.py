"""Cortex-M4F cross build of the generated firmware: clean, single precision, sized and budgeted.

The figures of :func:`virco.harness.runners.target.cross_build` are checked against other
measurements of
the same thing: the target's ``sizeof(virco_t)`` against the host's, flash against the symbol
table, and (in ``test_pil.py``) the static stack figure against the stack the emulated target
really used.
"""

from __future__ import annotations

import json
import re
import subprocess

import pytest

from conftest import require_tool
from virco.codegen.golden import GOLDEN
from virco.harness.runners.firmware import Firmware
from virco.harness.runners.target import ABI, BUDGET, cross_build, format_report

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}

@pytest.fixture(scope="module")
def reports():
    require_tool("arm-none-eabi-gcc")
    return {real: cross_build(path) for real, path in FOLDERS.items()}


@pytest.mark.slow
def test_float_build_is_warning_free_and_purely_single_precision(reports):
    """The float build compiled under -Wall -Wextra -Werror -pedantic -Wdouble-promotion
    -Wfloat-conversion (cross_build raises on any warning) and references no symbol at all:
    no libm (fmin/fmax/sqrt), no software floating point (__aeabi_d*), no memcpy."""
    r = reports["float"]
    assert {"-Werror", "-Wdouble-promotion", "-Wfloat-conversion", "-mfpu=fpv4-sp-d16",
            "-mfloat-abi=hard", "-O2"} <= set(r["flags"])
    assert r["undefined"] == [], r["undefined"]
    assert not any(n.startswith("__aeabi_") for n in r["flash"]["functions"])


@pytest.mark.slow
def test_the_single_precision_check_detects_software_double(reports):
    """The same measurement on the double build finds the software double helpers, so an empty
    list for float means something, and the unknown libgcc frames make its stack incomplete."""
    r = reports["double"]
    assert {"__aeabi_dadd", "__aeabi_dmul"} <= set(r["undefined"])
    assert any("__aeabi_dadd" in n for n in r["flash"]["functions"])
    assert not r["stack"]["virco_step"]["complete"]
    assert not r["within_budget"]["step_stack"]


def test_state_size_on_target_equals_host_and_budget(reports):
    """sizeof(virco_t) read from the target object equals the host's virco_size(): the struct is
    float/uint32 members only, laid out alike on both (4-byte alignment), and under 64 B."""
    r = reports["float"]
    host = Firmware(FOLDERS["float"]).size()
    assert r["ram"]["state_bytes"] == host
    assert r["ram"]["static_bytes"] == 0, "no mutable globals (docs/firmware.md)"
    assert r["ram"]["state_bytes"] <= BUDGET["state"] and r["within_budget"]["state"]


def test_step_stack_within_budget_and_complete(reports):
    """The call graph below virco_step is fully known (every frame static) and within budget."""
    s = reports["float"]["stack"]
    assert set(s) == set(ABI)
    step = s["virco_step"]
    assert step["complete"] and step["unknown_callees"] == []
    assert 0 < step["bytes"] <= BUDGET["step_stack"]
    assert all(v["complete"] for v in s.values())


def test_flash_is_the_sum_of_the_controller_symbols(reports):
    """Flash from the section sizes agrees with the symbol table: only the ABI functions and what
    they reach are in the image (no CasADi metadata function, no libm), and the gap is alignment
    padding (< 4 B per symbol)."""
    r = reports["float"]
    symbols = {**r["flash"]["functions"], **r["flash"]["constants"]}
    assert set(ABI) <= set(symbols)
    assert all(n.startswith("virco_") for n in symbols), symbols
    total = sum(symbols.values())
    assert total <= r["flash"]["bytes"] <= total + 4 * len(symbols)
    print(format_report(r))


def test_flash_within_budget(reports):
    """Code + constants under 2 KiB. (CasADi's own printer, which holds truth values in reals
    and prints every if_else as two selects and an addition, measured 2.5 KiB with the fault
    handling; the typed printer is what brings the step under budget.)"""
    r = reports["float"]
    assert r["flash"]["bytes"] <= BUDGET["flash"] and r["within_budget"]["flash"]


@pytest.mark.slow
def test_cross_command_prints_budget_and_writes_report(reports, tmp_path):
    out = tmp_path / "build.json"
    proc = subprocess.run(["virco", "cross", "--folder", str(FOLDERS["float"]), "--report",
                           str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    assert report["flash"] == reports["float"]["flash"]
    assert report["design_sha256"] == reports["float"]["design_sha256"]
    for word in ("flash", "RAM", "stack", "budget"):
        assert word in proc.stdout
    assert re.search(rf"stack\s+{report['stack']['virco_step']['bytes']} B", proc.stdout)
    # --strict turns an exceeded budget into a failing exit status (the double build is over).
    strict = subprocess.run(["virco", "cross", "--folder", str(FOLDERS["double"]), "--strict"],
                            capture_output=True, text=True)
    assert strict.returncode == 1 and "OVER BUDGET" in strict.stdout


def test_cross_command_rejects_a_folder_that_is_not_generated(tmp_path):
    proc = subprocess.run(["virco", "cross", "--folder", str(tmp_path)], capture_output=True,
                          text=True)
    assert proc.returncode == 2 and "not a folder written by virco generate" in proc.stderr


def test_the_readmes_cortex_figures_are_the_builds(reports):
    """README's figures of the default float firmware on the Cortex-M4F (flash, state, stack)
    are what this build measures, so that they cannot go stale."""
    from pathlib import Path

    text = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(
        encoding="utf-8").split())
    m = re.search(r"force brake: (\d+) B, (\d+) B, (\d+) B;", text)
    assert m, "README no longer states the float firmware's flash, state and stack"
    r = reports["float"]
    assert (int(m[1]), int(m[2]), int(m[3])) == (
        r["flash"]["bytes"], r["ram"]["state_bytes"], r["stack"]["virco_step"]["bytes"])
