"""The parts of ``virco build`` that judge and record, each on its own and quickly: the verdict,
the closed-loop checks' thresholds (just inside and just past each), the identification box,
the manifest's rounding and hashes, the git state of the toolchain. tests/test_build.py makes
whole builds; these tests are what catches a threshold moved or a record miswritten without one.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from virco import build as vbuild
from virco.check import Check
from virco.design.loop import PLANT_PARAMETERS
from virco.harness.experiments.envelope import Grid
from virco.harness.experiments.scenarios import load_unload
from virco.harness.reference import ReferenceController
from virco.harness.world.camera import Camera

ROOT = Path(__file__).resolve().parent.parent
FACTORY = (ROOT / "docs" / "factory.md").read_text(encoding="utf-8")


def _stated(pattern: str) -> float:
    """A tolerance as docs/factory.md states it ("The checks of a build")."""
    found = re.search(pattern, FACTORY)
    assert found, pattern
    return float(found[1]) * (1e-6 if found[0].endswith("µm") else 1.0)


REL_TOL = _stated(r"every output within relative (\S+) of the reference")
RMS_BOUND = _stated(r"RMS of `x - x_ref` at most (\S+) µm")
CURRENT_FRACTION = _stated(r"the coil current within (\S+) `i_max`")
POSITION_BOUND = _stated(r"the position estimate within (\S+) µm")
#: The envelope's matrix cut to one cell: a 50 ms freeze on the loading ramp, elastic
#: 0.02 N/m, 20 nm of noise (the checks' judging, not the envelope, is under test here).
ONE_CELL = Grid(kinds=("freeze",), durations=(0.05,), phases=("loading",), models=("elastic",),
                stiffnesses=(0.02,), noises=(20e-9,))
#: The paper's range of oocytes (Section II).
PAPER_STIFFNESSES = ("0.006", "0.02", "0.05")


def test_the_page_states_the_tolerances_the_build_applies():
    assert (REL_TOL, RMS_BOUND, CURRENT_FRACTION, POSITION_BOUND) == (
        vbuild.REL_TOL, vbuild.RMS_BOUND, vbuild.FLOAT_CURRENT_FRACTION,
        vbuild.FLOAT_POSITION_BOUND)
    assert tuple(f"{k:g}" for k in vbuild.STIFFNESSES) == PAPER_STIFFNESSES
    assert "noise seed 3" in FACTORY and "one frame of latency" in FACTORY


def test_verdict_and_its_message():
    """passed only when every check passed; a skipped check fails unless allowed, and then the
    result is incomplete; a failed check fails whatever is allowed. The message names every
    bad check, and hints at --allow-skip only where a skipped one failed the build."""
    ok, skip, bad = (Check(n, s, "r", reason=f"why {n}") for n, s in
                     (("a", "passed"), ("b", "skipped"), ("c", "failed")))
    assert vbuild.verdict([ok]) == vbuild.verdict([ok], allow_skip=True) == "passed"
    assert vbuild.verdict([ok, skip], allow_skip=True) == "incomplete"
    messages = {}
    for checks, allow in (([ok, skip], False), ([ok, bad], True), ([ok, bad], False),
                          ([skip, bad], True), ([skip, bad], False)):
        with pytest.raises(vbuild.BuildFailed) as err:
            vbuild.verdict(checks, allow_skip=allow)
        messages[tuple(c.name for c in checks), allow] = str(err.value)
        assert err.value.checks == checks
    assert messages[("a", "b"), False] == (
        "build failed, nothing written; check b skipped: why b (a check that could not run "
        "fails the build; --allow-skip writes it as incomplete, not for flashing)")
    assert messages[("a", "c"), True] == messages[("a", "c"), False] == \
        "build failed, nothing written; check c failed: why c"
    assert messages[("b", "c"), True] == "build failed, nothing written; check c failed: why c"
    assert messages[("b", "c"), False].startswith(
        "build failed, nothing written; check b skipped: why b; check c failed: why c (a check")


def test_relative_deviation():
    """max |got - want| over max |want - offset|; the absolute deviation where want is all at
    the offset."""
    want, got = np.array([1.0, -4.0, 2.0]), np.array([1.5, -4.0, 1.0])
    assert vbuild._rel_dev(got, want) == pytest.approx(1.0 / 4.0, rel=1e-15)
    assert vbuild._rel_dev(got, want, offset=-4.0) == pytest.approx(1.0 / 6.0, rel=1e-15)
    assert vbuild._rel_dev(np.array([0.25, 2.0]), np.full(2, 2.0), offset=2.0) == 1.75


@pytest.mark.parametrize("devs, same, problem", [
    ({"i": 0.3 * REL_TOL, "x_true": REL_TOL}, True, None),
    ({"i": 0.3 * REL_TOL, "x_true": 1.02 * REL_TOL}, True, "x_true deviates by 1.02e-09 (> 1e-09)"),
    ({"i": 1e-13, "x_true": 2e-13}, False, "x_true deviates by 2e-13, status words differ"),
    ({"i": math.nan, "x_true": 0.0}, True, "i deviates by nan"),
])
def test_double_vs_reference_at_its_tolerance(devs, same, problem):
    row, got = vbuild._compare_row(devs, same)
    assert got == problem
    if not math.isnan(devs["i"]):
        worst = max(devs, key=devs.__getitem__)
        assert row == {"max_relative_deviation": devs[worst], "worst_output": worst,
                       "status_identical": same}


def _figures(rms, lost=False):
    return {"rms_error": rms, "max_error": 1.5e-6, "peak_current": 1.25, "lost": lost}


@pytest.mark.parametrize("figures, problem", [
    (_figures(RMS_BOUND), None),
    (_figures(1.0002 * RMS_BOUND), "RMS 0.5001 µm"),
    (_figures(0.1e-6, lost=True), "RMS 0.1 µm, lost"),
    (_figures(math.nan), "RMS nan µm"),
])
def test_tracking_at_its_bound(figures, problem):
    row, got = vbuild._tracking_row(figures)
    assert got == problem
    assert row["max_error_m"] == figures["max_error"] and row["peak_current_A"] == 1.25


@pytest.mark.parametrize("di, dx, rms, lost, problem", [
    (CURRENT_FRACTION * 2.0, POSITION_BOUND, RMS_BOUND, False, None),
    (1.001 * CURRENT_FRACTION * 2.0, 0.0, 0.0, False, "|di| 0.002 A, |dx_hat| 0 m, RMS 0 µm"),
    (0.0, 1.001 * POSITION_BOUND, 0.0, False, "|di| 0 A, |dx_hat| 1e-08 m, RMS 0 µm"),
    (0.0, 0.0, 1.0002 * RMS_BOUND, False, "|di| 0 A, |dx_hat| 0 m, RMS 0.5001 µm"),
    (0.0, 0.0, 0.0, True, "|di| 0 A, |dx_hat| 0 m, RMS 0 µm, lost"),
])
def test_float_vs_reference_at_its_bounds(di, dx, rms, lost, problem):
    """At i_max = 2 A: 2 mA of current, 0.01 µm of position estimate, 0.5 µm RMS."""
    row, got = vbuild._float_row(di, dx, _figures(rms, lost), i_max=2.0)
    assert got == problem
    assert row == {"max_current_error_A": di, "max_position_estimate_error_m": dx,
                   "rms_error_m": rms, "lost": lost}


@pytest.mark.slow
def test_closed_loop_checks_of_the_shipped_design(make_firmware):
    """The three checks on the default device's firmware pass, at the paper's stiffnesses, by
    the figures an independent run gives: the reference's own tracking on the checks' camera
    (seed 3, one frame late) is what the double firmware's row records, to 1e-9; the double C
    sits within 1e-12 of the reference (measured 1.5e-13), the float within 5 µA and 0.05 nm."""
    device, double_fw = make_firmware("double")
    _, float_fw = make_firmware("float")
    checks, runs = vbuild._closed_loop_checks(device, double_fw, float_fw)
    assert [(c.name, c.status) for c in checks] == [
        ("double_vs_reference", "passed"), ("tracking", "passed"), ("float_vs_reference", "passed")]
    cmp_rows, track_rows, float_rows = (c.measured for c in checks)
    assert "every output within relative 1e-09 and identical status words" in \
        checks[0].requirement
    assert "tracks the reference with RMS error <= 0.5 µm" in checks[1].requirement
    assert ("current within 0.001 i_max = 0.002 A, position estimate within 0.01 µm, RMS "
            "tracking <= 0.5 µm") in checks[2].requirement
    assert "0.006, 0.02, 0.05 N/m, camera 0.05 µm RMS noise, latency 1 frame, seed 3" in \
        checks[1].requirement
    assert tuple(cmp_rows) == tuple(track_rows) == tuple(float_rows) == PAPER_STIFFNESSES
    assert sorted(runs) == [float(k) for k in PAPER_STIFFNESSES]
    for key in PAPER_STIFFNESSES:
        ref = load_unload(ReferenceController(device), device, float(key),
                          camera=Camera(seed=3, latency=1)).figures
        assert track_rows[key]["rms_error_m"] == pytest.approx(ref["rms_error"], rel=1e-9)
        assert track_rows[key]["peak_current_A"] == pytest.approx(ref["peak_current"], rel=1e-9)
        assert 0.05e-6 < ref["rms_error"] < 0.1e-6 and not track_rows[key]["lost"]
        assert cmp_rows[key]["max_relative_deviation"] < 1e-12
        assert cmp_rows[key]["status_identical"]
        assert float_rows[key]["max_current_error_A"] < 5e-6
        assert float_rows[key]["max_position_estimate_error_m"] < 5e-11


@pytest.mark.slow
def test_closed_loop_checks_fail_on_another_design(make_firmware, monkeypatch):
    """The firmware of another w0 against the reference of this device: the comparisons fail,
    naming the stiffness and the output; the other design still tracks."""
    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))
    device, _ = make_firmware("double")
    _, other = make_firmware("double", w0=150.0)
    checks, _ = vbuild._closed_loop_checks(device, other, other)
    status = {c.name: c for c in checks}
    assert status["tracking"].status == "passed"
    assert status["double_vs_reference"].status == "failed"
    assert status["double_vs_reference"].reason.startswith("K_Oo = 0.02 N/m: ")
    assert "deviates by" in status["double_vs_reference"].reason
    assert status["float_vs_reference"].status == "failed"
    assert status["float_vs_reference"].reason.startswith("K_Oo = 0.02 N/m: |di| ")
    monkeypatch.setattr(vbuild, "RMS_BOUND", 1e-9)
    checks, _ = vbuild._closed_loop_checks(device, other, other)
    rms = checks[1].measured["0.02"]["rms_error_m"]
    assert (checks[1].status, checks[1].reason) == (
        "failed", f"K_Oo = 0.02 N/m: RMS {rms * 1e6:.4g} µm")


def _identification(relative: dict[str, float]):
    return SimpleNamespace(**{p: SimpleNamespace(relative=r, std=0.0 if r is None else 1.0)
                              for p, r in relative.items()})


def test_identification_box(default_device):
    """Each parameter's 95 % half-width within the box passes, just past it fails naming it; a
    parameter known exactly (std 0) counts as 0."""
    box = default_device.uncertainty
    inside = {p: box for p in PLANT_PARAMETERS}
    check = vbuild._box_check(_identification(inside), default_device)
    assert check.status == "passed" and check.measured["relative_half_width"] == inside
    past = dict(inside, **{PLANT_PARAMETERS[1]: 1.001 * box, PLANT_PARAMETERS[0]: None})
    check = vbuild._box_check(_identification(past), default_device)
    assert check.status == "failed"
    assert check.reason == f"{PLANT_PARAMETERS[1]} known less precisely than the box"
    assert check.measured["relative_half_width"][PLANT_PARAMETERS[0]] == 0.0
    assert f"±{box * 100:g} %" in check.requirement


def test_manifest_hashes_every_file_but_itself_and_rounds_to_seven_digits(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.bin").write_bytes(b"\x00\x01")
    (tmp_path / "a.txt").write_text("alpha", encoding="utf-8")
    (tmp_path / vbuild.MANIFEST).write_text("{}", encoding="utf-8")
    design = {"certificate": {"rho": 0.123456789}, "margins": {}, "noise": {}}
    checks = [Check("x", "passed", "r", {"v": np.float64(2.0 / 3.0), "n": np.int64(3),
                                         "ok": np.bool_(True), "t": (1.0, math.inf)}),
              Check("y", "skipped", "r", reason="tool")]
    doc = vbuild.manifest(tmp_path, {"serial": "SN1"}, {}, {"float": SimpleNamespace(
        design_json=design)}, checks, None, {"virco": "1"}, result="incomplete")
    assert doc["files"] == {"a.txt": hashlib.sha256(b"alpha").hexdigest(),
                            "sub/b.bin": hashlib.sha256(b"\x00\x01").hexdigest()}
    assert doc["result"] == "incomplete" and doc["skipped"] == ["y"]
    assert doc["certificate"] == {"rho": 0.1234568}
    measured = doc["checks"]["x"]["measured"]
    assert measured == {"v": 0.6666667, "n": 3, "ok": True, "t": [1.0, math.inf]}
    assert type(measured["n"]) is int and type(measured["ok"]) is bool
    assert vbuild._rounded({1: 0.0, "k": -1.23456749e-300}) == {"1": 0.0, "k": -1.234567e-300}


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_toolchain_git_state(tmp_path, monkeypatch):
    """The commit of the checkout, and dirty exactly when a source of the toolchain is
    modified or untracked: not for a file elsewhere in the checkout."""
    _git(tmp_path, "init", "-q")
    for rel in ("design/model.py", "README.md"):
        (tmp_path / rel).parent.mkdir(exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n", encoding="utf-8")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    monkeypatch.setattr(vbuild, "_root", lambda: tmp_path)
    git = vbuild.toolchain_info()["git"]
    assert git["commit"] == _git(tmp_path, "rev-parse", "HEAD") and git["dirty"] is False
    (tmp_path / "README.md").write_text("changed\n", encoding="utf-8")
    (tmp_path / "notes.txt").write_text("new\n", encoding="utf-8")
    assert vbuild.toolchain_info()["git"]["dirty"] is False
    (tmp_path / "harness").mkdir()
    (tmp_path / "harness" / "new.py").write_text("y = 2\n", encoding="utf-8")
    assert vbuild.toolchain_info()["git"]["dirty"] is True
    (tmp_path / "harness" / "new.py").unlink()
    (tmp_path / "design" / "model.py").write_text("x = 2\n", encoding="utf-8")
    assert vbuild.toolchain_info()["git"]["dirty"] is True
    monkeypatch.setattr(vbuild, "_root", lambda: tmp_path / "design")  # no .git there
    assert vbuild.toolchain_info()["git"]["commit"] is None


def test_the_source_fingerprint_follows_every_byte_and_name(tmp_path, monkeypatch):
    files = {"virco/a.py": tmp_path / "a.py", "virco/b.j2": tmp_path / "b.j2"}
    for q in files.values():
        q.write_text("same\n", encoding="utf-8")
    monkeypatch.setattr(vbuild, "_source_files", lambda: files)
    first = vbuild.toolchain_info()["git"]["source_sha256"]
    files["virco/a.py"].write_text("samE\n", encoding="utf-8")
    second = vbuild.toolchain_info()["git"]["source_sha256"]
    files["virco/a.py"].write_text("same\n", encoding="utf-8")
    files["virco/c.py"] = files.pop("virco/a.py")
    third = vbuild.toolchain_info()["git"]["source_sha256"]
    assert len({first, second, third}) == 3
    files["virco/a.py"] = files.pop("virco/c.py")
    assert vbuild.toolchain_info()["git"]["source_sha256"] == first


def test_timed_gives_each_check_its_time_and_logs_it():
    lines = []
    lock = vbuild.threading.Lock()
    one, two = Check("a", "passed", "r"), Check("b", "failed", "r", reason="no")
    assert vbuild._timed(lambda: ([one, two], {"runs": 1}), lines.append, lock)[1] == {"runs": 1}
    start = time.perf_counter()
    assert vbuild._timed(lambda: time.sleep(0.05) or one, lines.append, lock) is one
    assert 0.05 <= one.seconds <= time.perf_counter() - start and two.seconds is not None
    assert [line.split(" (")[0] for line in lines] == ["PASSED  a", "FAILED  b", "PASSED  a"]
    assert lines[1].endswith("s): no")


# -- the analyses' checks: how a result is judged and recorded ------------------------------
# The analyses themselves run in tests/test_proof.py, test_mcdc.py and test_static_analysis.py;
# here each check is handed a result, as the tool would report it, and judged.

def _proof(real, **changes):
    from virco.proof import Proof
    fields = dict(real=real, alarms=0, assertions=30, valid=30, unknown=0, invalid=0,
                  coverage=100.0, frama_c="25.0", seconds=1.0)
    return Proof(**{**fields, **changes})


def test_the_proof_check_records_each_folder_and_names_what_is_not_proven(monkeypatch):
    from virco import proof
    results = {"double": _proof("double"), "float": _proof("float")}
    monkeypatch.setattr(proof, "prove", lambda folder: results[Path(folder).name])
    folders = {real: Path(real) for real in results}
    check = vbuild._proof_check(folders)
    assert (check.status, check.reason) == ("passed", None)
    assert check.measured["frama_c"] == "25.0"
    assert check.measured["float"] == {"alarms": 0, "assertions": 30, "assertions_valid": 30,
                                       "assertions_unknown": 0, "assertions_invalid": 0,
                                       "statements_reached_percent": 100.0, "proven": True}
    results["float"] = _proof("float", alarms=2, valid=29, unknown=1, coverage=99.5)
    check = vbuild._proof_check(folders)
    assert check.status == "failed"
    assert check.reason == "float: 2 alarm(s), 29 of 30 assertions valid, 99.5 % reached"


def test_the_mcdc_check_records_the_coverage_and_names_each_problem(monkeypatch):
    from virco import firmware_c
    from virco.harness.experiments import mcdc
    from virco.harness.runners.mcdc import Coverage

    justified = mcdc.justifications(firmware_c.path("coverage", "justifications.md"))
    n = len(justified)
    functions = {"virco_step": {"decisions": 10, "decisions_covered": 10, "conditions": 8,
                                "conditions_covered": 8 - n, "outcomes": 20,
                                "outcomes_covered": 20}}
    rows = {"a set": {"steps": 100, "worst": 2e-11, "status_differs": 0},
            "white box": {"steps": 5, "worst": None, "status_differs": None}}
    state = {"gaps": tuple(justified), "rows": rows}
    monkeypatch.setattr(mcdc, "measure", lambda folder: (Coverage(
        functions, tuple(SimpleNamespace(key=k) for k in state["gaps"]), "19.1"),
        state["rows"]))
    folders = {"double": Path("double"), "float": Path("float")}
    check = vbuild._mcdc_check(folders)
    assert (check.status, check.reason) == ("passed", None)
    assert check.measured["clang"] == "19.1"
    assert check.measured["float"] == {
        "decisions_covered": [10, 10], "conditions_covered": [8 - n, 8],
        "outcomes_covered": [20, 20], "justified": n, "sets": 2, "steps": 105,
        "worst_relative_deviation": 2e-11}
    # Only the double firmware is held to the reference.
    state["rows"] = {**rows, "a set": {"steps": 100, "worst": 2e-9, "status_differs": 3}}
    check = vbuild._mcdc_check(folders)
    assert (check.status, check.reason) == (
        "failed", "double: a set: 2e-09 from the reference, 3 status words differ")
    # Every justified gap now covered, in both folders: the first three problems are named.
    state["rows"], state["gaps"] = rows, ()
    check = vbuild._mcdc_check(folders)
    assert check.status == "failed"
    named = check.reason.split("; ")
    assert len(named) == min(3, 2 * n) and all("justified, but covered now: " in p for p in named)


def test_the_misra_check_counts_findings_by_rule_and_names_the_first_three(monkeypatch):
    from virco.harness.runners import misra
    from virco.harness.runners.misra import Finding, MisraResult

    found = [Finding("double", f"misra-c2012-{r}", "core", f"line {k}", "m")
             for k, r in enumerate(("10.4", "10.4", "12.1", "15.5", "17.7"))]
    state = {"uncovered": [], "unused": set()}
    monkeypatch.setattr(misra, "analyse", lambda folders: MisraResult(
        found, state["uncovered"], [], state["unused"], []))
    monkeypatch.setattr(misra, "cppcheck_version", lambda: "2.13")
    check = vbuild._misra_check({"double": Path("double")})
    assert (check.status, check.reason) == ("passed", None)
    assert check.measured == {
        "cppcheck": "2.13", "findings": 5, "uncovered": 0, "unused_functions_outside_abi": [],
        "deviated_findings_by_rule": {"misra-c2012-10.4 (core)": 2, "misra-c2012-12.1 (core)": 1,
                                      "misra-c2012-15.5 (core)": 1, "misra-c2012-17.7 (core)": 1}}
    state["uncovered"], state["unused"] = found[1:], {"helper_b", "helper_a"}
    check = vbuild._misra_check({"double": Path("double")})
    assert check.status == "failed"
    assert check.reason == ("4 finding(s) not recorded as deviations: "
                            + "; ".join(f.describe() for f in found[1:4])
                            + "; unused function helper_a outside the ABI; unused function "
                              "helper_b outside the ABI")


@pytest.mark.slow
def test_the_pil_check_names_the_samples_where_the_target_differs(make_firmware, monkeypatch,
                                                                   tmp_path):
    """The emulator's part handed back as the target would report it: the host's own outputs
    pass; one sample of the current off by one bit fails, naming the stiffness and the count.
    Without the cross compiler the check is skipped, naming it."""
    from virco.harness.runners import pil

    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))
    device, fw = make_firmware("float")
    state = {"flip": False, "host": None}

    def run_image(elf, x_meas, x_ref, real, workdir=None):
        outputs = {k: np.array(v) for k, v in state["host"].trace.items()}  # the host's run
        if state["flip"]:
            outputs["i"][100] = np.nextafter(np.float32(outputs["i"][100]), np.float32(9))
        return SimpleNamespace(outputs=outputs, steps=x_meas.size, state_bytes=104,
                               step_stack_bytes=96)

    real_load_unload = load_unload

    def recording(*args, **kwargs):
        state["host"] = real_load_unload(*args, **kwargs)
        return state["host"]

    import virco.harness.experiments.scenarios as scenarios
    monkeypatch.setattr(scenarios, "load_unload", recording)
    monkeypatch.setattr(pil, "build_image", lambda folder, work: tmp_path / "image.elf")
    monkeypatch.setattr(pil, "run_image", run_image)
    monkeypatch.setenv("CROSS_CC", sys.executable)
    monkeypatch.setenv("QEMU", sys.executable)
    check = vbuild._pil_check(device, fw.folder, tmp_path)
    assert (check.status, check.reason) == ("passed", None)
    steps = check.measured["0.02"]["steps"]
    assert check.measured["0.02"] == {"steps": steps, "differing_samples": dict.fromkeys(
        pil.OUTPUTS + ("status",), 0), "state_bytes": 104, "step_stack_bytes_used": 96}
    state["flip"] = True
    check = vbuild._pil_check(device, fw.folder, tmp_path)
    assert check.status == "failed"
    assert check.reason == "K_Oo = 0.02 N/m: differing samples " + str(
        {**dict.fromkeys(pil.OUTPUTS, 0), "i": 1, "status": 0})
    monkeypatch.setenv("CROSS_CC", "no-such-arm-gcc")
    check = vbuild._pil_check(device, fw.folder, tmp_path)
    assert check.status == "skipped" and check.reason.startswith("no-such-arm-gcc not found")


def test_the_cross_check_names_what_is_over_budget(monkeypatch, tmp_path):
    from virco.harness.runners import target

    def report(**within):
        return {"within_budget": {"flash": True, "state": True, "step_stack": True, **within},
                "flash": {"bytes": 3956}, "ram": {"state_bytes": 104, "static_bytes": 0},
                "stack": {"virco_step": {"bytes": 128, "complete": True}}, "compiler": "gcc"}

    state = {"report": report()}
    monkeypatch.setattr(target, "cross_build", lambda folder: state["report"])
    monkeypatch.setenv("CROSS_CC", sys.executable)
    check, got = vbuild._cross_check(tmp_path)
    assert (check.status, check.reason, got["folder"]) == ("passed", None, "float")
    assert check.measured["flash_bytes"] == 3956 and check.measured["step_stack_complete"]
    state["report"] = report(flash=False, step_stack=False)
    check, _ = vbuild._cross_check(tmp_path)
    assert (check.status, check.reason) == ("failed", "over budget: flash, step_stack")


@pytest.mark.slow
def test_the_envelope_check_fails_on_each_safety_line(make_firmware, monkeypatch):
    """A small matrix of the real runs, judged by the real judge: it passes; a cell made 3 µm
    past the reference, or a force past F_max, fails it naming the line."""
    from virco.harness.experiments import envelope

    device, fw = make_firmware("float")
    real_matrix = envelope.envelope_matrix
    state = {"spoil": None}

    def small(folder, dev):
        res = real_matrix(folder, dev, ONE_CELL, false_alarms=False)
        if state["spoil"]:
            res.rows[0][state["spoil"][0]] = state["spoil"][1]
        return res

    monkeypatch.setattr(envelope, "envelope_matrix", small)
    check, _ = vbuild._envelope_check(device, fw.folder)
    assert (check.status, check.reason) == ("passed", None)
    assert check.measured["cells"] == 1 and check.measured["past_reference_max"] < 1e-6
    assert check.measured["latched_below_max_dropout"] == check.measured["late_alarm_cells"] == 0
    # Counted, not failed on: a late alarm of a cell that did not latch; a latch below
    # max_dropout.
    for key, value, counted in (("false_alarms", envelope.ALARM_BITS, "late_alarm_cells"),
                                ("latched", True, "latched_below_max_dropout")):
        state["spoil"] = (key, value)
        check, _ = vbuild._envelope_check(device, fw.folder)
        assert check.measured[counted] == 1, key
    for key, value, line in (("past_reference", 3e-6, "past the reference"),
                             ("force_ratio", 1.2, "peak force")):
        state["spoil"] = (key, value)
        check, _ = vbuild._envelope_check(device, fw.folder)
        assert check.status == "failed" and check.reason.startswith(f"FAIL {line}: "), key


@pytest.mark.slow
def test_the_host_check_loads_both_folders_and_names_a_compile_error(make_firmware, tmp_path):
    import shutil
    _, double = make_firmware("double")
    _, single = make_firmware("float")
    check, fws = vbuild._host_check(double.folder, single.folder)
    assert check.status == "passed" and len(fws) == 2
    assert check.measured["state_bytes"] == {"double": fws[0].size(), "float": fws[1].size()}
    assert "-Werror" in check.requirement
    broken = tmp_path / "broken"
    shutil.copytree(single.folder, broken)
    (broken / "virco.c").write_text((broken / "virco.c").read_text() + "\nint x = ;\n")
    check, fws = vbuild._host_check(double.folder, broken)
    assert check.status == "failed" and fws is None and check.reason


def test_first_line_of_a_tool(tmp_path):
    say = [sys.executable, "-c"]
    assert vbuild._first_line(say + ["print('one  '); print('two')"]) == "one"
    assert vbuild._first_line(say + ["import sys; sys.stderr.write('err\\nmore')"]) == "err"
    assert vbuild._first_line(say + ["pass"]) is None
    assert vbuild._first_line(["no-such-tool-here", "--version"]) is None


def test_the_source_files_are_the_checkouts_sources_as_installed():
    """Every tracked or new file of the toolchain's sources, by the name the wheel installs it
    under: the checkout's golden folders, caches and other suffixes left out."""
    listed = _git(ROOT, "ls-files", "--cached", "--others", "--exclude-standard", "--",
                  *vbuild._SOURCES).splitlines()
    installed = {"virco": "virco", "design": "virco/design", "codegen": "virco/codegen",
                 "harness": "virco/harness", "firmware_c": "virco/firmware_c"}
    want = set()
    for rel in listed:
        top, rest = rel.split("/", 1) if "/" in rel else (rel, "")
        if top not in installed or Path(rel).suffix not in vbuild._SOURCE_SUFFIXES \
                or not (ROOT / rel).is_file():
            continue
        want.add(f"{installed[top]}/{rest}")
    assert want and set(vbuild._source_files()) == want
    assert not [n for n in want if n.startswith("virco/firmware_c/eggsense_table1")]


def test_the_command_that_regenerates_each_folder():
    assert vbuild._generate_command("SN 7.toml", "double") == \
        "virco generate --device 'SN 7.toml' --out DIR"
    assert vbuild._generate_command("SN7.toml", "float") == \
        "virco generate --device SN7.toml --real float --out DIR"


def test_the_certificate_check_states_the_box_it_proved(default_device):
    device = default_device.with_overrides(uncertainty=0.07)
    cert = SimpleNamespace(worst_case=lambda: {"spectral_radius": 0.9991, "K_Oo": 0.05,
                                               "latency": 2},
                           bound=0.99929, rho=np.zeros((3, 4, 5)))
    check = vbuild._certificate_check(device, cert)
    assert check.status == "passed"
    assert (f"over K_Oo in [{device.K_Oo_min:g}, {device.K_Oo_max:g}] N/m ({device.n_K_Oo} "
            f"points), latency 0..{device.latency_max}, ±7 % on m, K_v, K_m, K_e") \
        in check.requirement
    assert check.measured == {"worst_spectral_radius": 0.9991, "bound": 0.99929,
                              "worst_K_Oo": 0.05, "worst_latency": 2, "cases": 60}


def test_the_sanitizer_check_compares_every_run_with_the_ordinary_build(monkeypatch):
    """The sanitized child's outputs handed back: bit-identical to the ordinary build's passes
    and counts every run's samples per folder; one differing sample fails it, by key."""
    from virco import sanitizers as san

    runs = {f"{real}/{run}/i": np.arange(n, dtype=float) for real in ("double", "float")
            for run, n in (("closed", 7), ("fuzz", 5), ("fuzzstep", 3))}
    state = {"out": runs}
    monkeypatch.setattr(san, "sanitized_run", lambda folders, device_file, fuzz: state["out"])
    monkeypatch.setattr(san, "reference_run", lambda folders, device, fuzz: runs)
    folders = {"double": Path("double"), "float": Path("float")}
    check = vbuild._sanitizer_check(None, Path("d.toml"), folders)
    assert (check.status, check.reason) == ("passed", None)
    assert check.requirement.startswith(
        "both folders built with -fsanitize=address,undefined -fsanitize=float-cast-overflow "
        "(every report fatal)")
    assert check.measured == {real: {"closed_loop_steps": 7, "fuzz_samples": 5, "single_steps": 3,
                                     "differing_samples": 0} for real in folders}
    spoiled = dict(runs, **{"float/fuzz/i": np.r_[runs["float/fuzz/i"][:4], np.nan]})
    state["out"] = spoiled
    check = vbuild._sanitizer_check(None, Path("d.toml"), folders)
    assert check.status == "failed"
    assert check.reason == "outputs differ from the ordinary build: {'float/fuzz/i': 1}"
    assert check.measured["float"]["differing_samples"] == 1
    assert check.measured["double"]["differing_samples"] == 0


@pytest.mark.slow
def test_the_build_writes_its_folder_from_its_checks(tmp_path, monkeypatch, default_device):
    """The build's own steps, with the analyses' checks handed in as passed (each has a test of
    its own above, and tests/test_build.py makes whole builds): both folders, the device file's
    copy, the report and the manifest written, every file hashed; each check's line logged as
    it finishes, within the build's time; the manifest signed and the identification's records
    named. One stiffness and a one-cell envelope: this is about the folder, not the numbers."""
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    from virco import signing
    from virco.harness.experiments import envelope
    from virco.harness.experiments.simulated_records import (free_response_record,
                                                             pixel_camera, steps_record)
    from virco.design.identification import identify_files
    from virco.design.records import write_record

    from virco import firmware_c, proof
    from virco.harness.experiments import mcdc
    from virco.harness.runners.mcdc import Coverage

    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))
    passed = {name: Check(name, "passed", f"{name} stands in") for name in vbuild.CHECKS}
    for name in ("sanitizer", "misra", "pil"):
        check = passed["sanitizers" if name == "sanitizer" else name]
        monkeypatch.setattr(vbuild, f"_{name}_check", lambda *a, c=check: c)
    # The proof's and MC/DC's results as the tools would report them, judged by their checks.
    monkeypatch.setattr(proof, "prove", lambda folder: _proof(Path(folder).name))
    justified = mcdc.justifications(firmware_c.path("coverage", "justifications.md"))
    whole = {"decisions": 1, "decisions_covered": 1, "conditions": 1 + len(justified),
             "conditions_covered": 1, "outcomes": 2, "outcomes_covered": 2}
    monkeypatch.setattr(mcdc, "measure", lambda folder: (Coverage(
        {"virco_step": whole}, tuple(SimpleNamespace(key=k) for k in justified), "clang 19"),
        {"a set": {"steps": 10, "worst": 1e-12, "status_differs": 0}}))
    monkeypatch.setattr(vbuild, "_cross_check",
                        lambda d: (passed["cross_build"], {"flash": {"bytes": 3956}}))
    monkeypatch.setattr(vbuild, "_envelope_check", lambda device, d: (
        passed["camera_envelope"], envelope.envelope_matrix(d, device, ONE_CELL,
                                                            false_alarms=False)))
    truth = default_device.with_overrides(x_u=120e-6)
    free = write_record(tmp_path / "free.csv", *free_response_record(truth, pixel_camera(0))[:2])
    steps = write_record(tmp_path / "steps.csv", *steps_record(truth, pixel_camera(1000)))
    base = tmp_path / "base.toml"
    base.write_text(default_device.with_overrides(serial="SN0003").to_toml())
    ident, device, text, records = identify_files(free, truth.m, steps, base=base,
                                                  name="SN0003")
    private, _, _ = signing.generate_key_pair()
    key = load_pem_private_key(private, password=None)
    lines = []
    start = time.perf_counter()
    res = vbuild.build(device, text, "SN0003.toml", tmp_path / "out" / "SN0003",
                       identification=ident, records=records, log=lines.append, sign_key=key)
    took = time.perf_counter() - start
    out = res.out
    assert {p.name for p in out.iterdir()} >= {"double", "float", "report", "SN0003.toml",
                                               vbuild.MANIFEST, signing.SIGNATURE}
    assert (out / "SN0003.toml").read_text() == text
    text_m = (out / vbuild.MANIFEST).read_text()
    assert text_m.endswith("}\n") and json.loads(text_m) == res.manifest
    files = res.manifest["files"]
    assert files and all(hashlib.sha256((out / rel).read_bytes()).hexdigest() == digest
                         for rel, digest in files.items())
    assert "double/virco.c" in files and "float/virco.c" in files and "report/report.md" in files
    assert res.manifest["inputs"] == {
        role: {"file": name, "sha256": hashlib.sha256((tmp_path / name).read_bytes()).hexdigest(),
               "frames": records[role].n}
        for role, name in (("free response", "free.csv"), ("steps", "steps.csv"))}
    assert res.manifest["result"] == "passed"
    assert "--real float" in (out / "float" / "virco.c").read_text()
    assert "--real" not in (out / "double" / "virco.c").read_text().split("*/")[0]
    logged = {m[1]: m[2] for m in (re.match(r"PASSED  (\w+)(?: \((\d+\.\d) s\))?$", line)
                                    for line in lines) if m}
    assert len(lines) == len(logged) and sorted(logged) == sorted(vbuild.CHECKS)
    assert logged.pop("identification_within_box") is None  # judged at once, from the records
    assert all(0 <= float(t) <= took for t in logged.values())
    verified = signing.read_signature(out / signing.SIGNATURE)
    assert verified is not None
