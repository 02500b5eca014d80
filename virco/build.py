"""``virco build``: one checked, traceable firmware build per device.

Stages, each of which must pass before the next runs:

1. the device (loaded, or identified from records by :mod:`virco.design.identification`);
2. the double and float firmware folders (:func:`virco.codegen.generate.render`, whose
   robust-stability certificate refuses an unsafe design before anything is written);
3. checks (:data:`CHECKS`): host build through ctypes, the generated C against the independent
   reference in the paper's load-unload test, the float build within its bound, both folders
   under AddressSanitizer and UndefinedBehaviorSanitizer in closed loop and on fuzz inputs
   (:mod:`virco.sanitizers`), cppcheck's MISRA C:2012 addon against the recorded
   deviations (:mod:`virco.harness.runners.misra`), the cross build for the Cortex-M4F against its
   budget, processor-in-the-loop on QEMU bit-identical to the host;
4. the design report (:mod:`virco.report`) and the manifest (:func:`manifest`).

The checks of stage 3 that do not need each other run at once (:func:`_run_checks`): cppcheck
and the sanitized child process are processes of their own, so they run in threads beside the
closed-loop checks; each check is logged as it finishes, with its time, and recorded in the
order of :data:`CHECKS` whatever order they finished in.

The verdict: a check whose tool is missing is *skipped* with the reason, and a skipped check
fails the build (:class:`BuildFailed`, nothing written) unless ``allow_skip`` is given; then the
build is written with the manifest's ``result`` ``"incomplete"``, never ``"passed"``, and
``virco verify`` refuses it for flashing. ``"passed"`` means every check ran and passed.

Everything is made in a temporary sibling of the output folder and exchanged with the old one
in one step only when every check passed, so a refused design or a failed check leaves nothing
behind; an existing folder is replaced only if virco wrote it (:mod:`virco.outputs`). The output is
deterministic: the same inputs give the same bytes, manifest included (sorted keys, numbers
rounded to :data:`DIGITS` significant digits, no time stamps, no absolute paths).

Layout of the output folder::

    NAME.toml         the device file built (a verbatim copy, or the identified one), named
                      after the device: ``virco generate --device NAME.toml`` there regenerates
                      double/ and float/ byte for byte
    double/, float/   virco.h, virco.c, design.json of each real type (float is the one to flash);
                      the headers carry the device's serial as VIRCO_SERIAL
    report/           report.md and its PNG figures
    manifest.json     what went in, what came out, with which tools, and the checks' numbers
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from . import __version__
from .check import Check
from .codegen.config import CoreConfig, FirmwareConfig
from .codegen.generate import GeneratedFolder, render
from .design.device import SERIAL_RULE, Device, DeviceError
from .outputs import FolderClaim, claim_folder, write_tree

__all__ = ["Check", "BuildFailed", "BuildResult", "build", "manifest", "toolchain_info",
           "verdict", "PASSED", "INCOMPLETE", "STIFFNESSES", "REL_TOL", "RMS_BOUND",
           "FLOAT_CURRENT_FRACTION", "FLOAT_POSITION_BOUND", "CAMERA_SEED", "MANIFEST", "DIGITS"]

#: Oocyte stiffnesses of the load-unload checks [N/m]: the paper's measured range (Section II).
STIFFNESSES = (0.006, 0.02, 0.05)
#: Generated double C vs reference, relative deviation (max |c - ref| / max |ref|) of every
#: output. Why 1e-9: tests/test_firmware_vs_reference.py (rounding alone accumulates to ~1e-13
#: over a test; a semantic difference shows at 1e-3 or more).
REL_TOL = 1e-9
#: Tracking requirement (docs/experiments.md): RMS of x - x_ref over the load-unload test [m].
RMS_BOUND = 0.5e-6
#: Float build vs the double reference closing the same loop: coil current within this fraction
#: of i_max, position estimate within :data:`FLOAT_POSITION_BOUND` [m]. Why: a sixth and a fifth
#: of what 0.05 µm of camera noise causes anyway (tests/test_float_precision.py).
FLOAT_CURRENT_FRACTION = 1e-3
FLOAT_POSITION_BOUND = 0.01e-6
#: Camera of the checks: the paper's tracker (0.05 µm RMS, no quantisation, which would turn a
#: 1e-12 m rounding difference into a 0.5 µm pixel flip), one frame of latency, seeded.
CAMERA_SEED = 3
CAMERA_LATENCY = 1
#: Significant digits of the numbers in the manifest.
DIGITS = 7
#: Name of the manifest (the folder's ownership record is :data:`virco.outputs.RECORD`).
MANIFEST = "manifest.json"
#: The checks, in the order they run.
CHECKS = ("certificate", "identification_within_box", "host_build", "double_vs_reference",
          "tracking", "float_vs_reference", "sanitizers", "misra", "proof", "mcdc", "cross_build",
          "pil", "camera_envelope", "report_figures")
#: The manifest's ``result``: every check ran and passed, or some were skipped (``allow_skip``).
PASSED = "passed"
INCOMPLETE = "incomplete"
_OUTPUTS = ("i", "x_true", "virtual_input", "position_estimate", "force_estimate")


class BuildFailed(RuntimeError):
    """A check failed, or could not run without ``allow_skip``; nothing was written."""

    def __init__(self, checks: list[Check], allow_skip: bool):
        self.checks = checks
        bad = [c for c in checks if c.status == "failed"
               or (not allow_skip and c.status == "skipped")]
        hint = "" if allow_skip or not any(c.status == "skipped" for c in bad) else (
            " (a check that could not run fails the build; --allow-skip writes it as "
            "incomplete, not for flashing)")
        super().__init__("build failed, nothing written; "
                         + "; ".join(f"check {c.name} {c.status}: {c.reason}" for c in bad)
                         + hint)


def verdict(checks: list[Check], allow_skip: bool = False) -> str:
    """The build's result from its checks: :data:`PASSED` when every check passed,
    :data:`INCOMPLETE` when some were skipped and ``allow_skip``.

    Raises
    ------
    BuildFailed
        When a check failed, or one was skipped without ``allow_skip``.
    """
    if any(c.status == "failed" for c in checks) or (
            not allow_skip and any(c.status == "skipped" for c in checks)):
        raise BuildFailed(checks, allow_skip)
    return INCOMPLETE if any(c.status == "skipped" for c in checks) else PASSED


@dataclasses.dataclass
class BuildResult:
    """A finished build: where it is, its manifest and checks."""

    out: Path
    manifest: dict
    checks: list[Check]


# -- checks -------------------------------------------------------------------------------


def _camera():
    from .harness.world.camera import Camera
    return Camera(seed=CAMERA_SEED, latency=CAMERA_LATENCY)


def _rel_dev(got, want, offset=0.0) -> float:
    scale = float(np.max(np.abs(want - offset)))
    diff = float(np.max(np.abs(got - want)))
    return diff / scale if scale > 0 else diff


def _compare_row(devs: dict[str, float], status_same: bool) -> tuple[dict, str | None]:
    """double_vs_reference at one stiffness: the row of the largest relative deviation of the
    outputs ``devs`` (name -> deviation), and the problem, if any."""
    worst = max(devs, key=devs.__getitem__)
    row = {"max_relative_deviation": devs[worst], "worst_output": worst,
           "status_identical": status_same}
    if devs[worst] <= REL_TOL and status_same:
        return row, None
    return row, (f"{worst} deviates by {devs[worst]:.3g}"
                 + (f" (> {REL_TOL:g})" if devs[worst] > REL_TOL else "")
                 + ("" if status_same else ", status words differ"))


def _tracking_row(figures: dict) -> tuple[dict, str | None]:
    """tracking at one stiffness: the row of the run's ``figures`` and the problem, if any."""
    row = {"rms_error_m": figures["rms_error"], "max_error_m": figures["max_error"],
           "peak_current_A": figures["peak_current"], "lost": figures["lost"]}
    if figures["rms_error"] <= RMS_BOUND and not figures["lost"]:
        return row, None
    return row, (f"RMS {figures['rms_error'] * 1e6:.4g} µm" + (", lost" if figures["lost"]
                                                                else ""))


def _float_row(di: float, dx: float, figures: dict, i_max: float) -> tuple[dict, str | None]:
    """float_vs_reference at one stiffness: the largest current and position estimate errors
    ``di`` [A] and ``dx`` [m] against the double reference, the float run's ``figures``; the row
    and the problem, if any."""
    row = {"max_current_error_A": di, "max_position_estimate_error_m": dx,
           "rms_error_m": figures["rms_error"], "lost": figures["lost"]}
    if (di <= FLOAT_CURRENT_FRACTION * i_max and dx <= FLOAT_POSITION_BOUND
            and figures["rms_error"] <= RMS_BOUND and not figures["lost"]):
        return row, None
    return row, (f"|di| {di:.3g} A, |dx_hat| {dx:.3g} m, RMS {figures['rms_error'] * 1e6:.4g} µm"
                 + (", lost" if figures["lost"] else ""))


def _closed_loop_checks(device: Device, double_fw, float_fw) -> tuple[list[Check], dict]:
    """double vs reference, tracking, float vs reference; and the double runs (for the report)."""
    from .harness.reference import ReferenceController
    from .harness.experiments.scenarios import load_unload

    cmp_rows: dict[str, dict] = {}
    track_rows: dict[str, dict] = {}
    float_rows: dict[str, dict] = {}
    runs = {}
    bad_cmp: list[str] = []
    bad_track: list[str] = []
    bad_float: list[str] = []
    for K_Oo in STIFFNESSES:
        key = f"{K_Oo:g}"
        ref = load_unload(ReferenceController(device), device, K_Oo, camera=_camera())
        dbl = load_unload(double_fw, device, K_Oo, camera=_camera())
        flt = load_unload(float_fw, device, K_Oo, camera=_camera())
        runs[K_Oo] = dbl
        want, got = ref.trace, dbl.trace
        devs = {k: _rel_dev(got[k], want[k], device.x_u if k in ("x_true", "position_estimate")
                            else 0.0) for k in _OUTPUTS}
        di = float(np.max(np.abs(flt.trace["i"] - want["i"])))
        dx = float(np.max(np.abs(flt.trace["position_estimate"] - want["position_estimate"])))
        for rows, bad, (row, problem) in (
                (cmp_rows, bad_cmp, _compare_row(devs, bool(np.array_equal(got["status"],
                                                                           want["status"])))),
                (track_rows, bad_track, _tracking_row(dbl.figures)),
                (float_rows, bad_float, _float_row(di, dx, flt.figures, device.i_max))):
            rows[key] = row
            if problem is not None:
                bad.append(f"K_Oo = {key} N/m: {problem}")
    cam = (f"load-unload test (2 µm approach, 10 µm indentation at 5 µm/s) at K_Oo = "
           f"{', '.join(f'{k:g}' for k in STIFFNESSES)} N/m, camera 0.05 µm RMS noise, latency "
           f"{CAMERA_LATENCY} frame, seed {CAMERA_SEED}")
    checks = [
        Check("double_vs_reference", "failed" if bad_cmp else "passed",
              f"generated double C and the independent numpy reference each close the loop on "
              f"the simulated indenter; every output within relative {REL_TOL:g} and identical "
              f"status words; {cam}", cmp_rows, "; ".join(bad_cmp) or None),
        Check("tracking", "failed" if bad_track else "passed",
              f"generated double C tracks the reference with RMS error <= "
              f"{RMS_BOUND * 1e6:g} µm and never loses the indenter; {cam}", track_rows,
              "; ".join(bad_track) or None),
        Check("float_vs_reference", "failed" if bad_float else "passed",
              f"generated float C against the double reference with the same camera: coil "
              f"current within {FLOAT_CURRENT_FRACTION:g} i_max = "
              f"{FLOAT_CURRENT_FRACTION * device.i_max:g} A, position "
              f"estimate within {FLOAT_POSITION_BOUND * 1e6:g} µm, RMS tracking <= "
              f"{RMS_BOUND * 1e6:g} µm; {cam}", float_rows, "; ".join(bad_float) or None),
    ]
    return checks, runs


def _cross_check(float_dir: Path) -> tuple[Check, dict | None]:
    from .harness.runners.firmware import BuildError
    from .harness.runners.target import BUDGET, cross_build, cross_compiler

    req = (f"the float folder builds for the Cortex-M4F with the factory flags (warnings are "
           f"errors) within the budget: flash <= {BUDGET['flash']} B, state <= "
           f"{BUDGET['state']} B, virco_step stack <= {BUDGET['step_stack']} B")
    if shutil.which(cross_compiler()) is None:
        return Check("cross_build", "skipped", req, reason=f"{cross_compiler()} not found on "
                     f"PATH (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"), None
    try:
        report = cross_build(float_dir)
    except BuildError as exc:
        return Check("cross_build", "failed", req, reason=f"the cross compiler rejected the "
                     f"code: {str(exc).splitlines()[-1] if str(exc) else exc!r}"), None
    report["folder"] = "float"  # not the temporary folder it was built in
    ok = report["within_budget"]
    measured = {"flash_bytes": report["flash"]["bytes"],
                "state_bytes": report["ram"]["state_bytes"],
                "static_ram_bytes": report["ram"]["static_bytes"],
                "step_stack_bytes": report["stack"]["virco_step"]["bytes"],
                "step_stack_complete": report["stack"]["virco_step"]["complete"],
                "within_budget": ok, "compiler": report["compiler"]}
    over = [k for k, v in ok.items() if not v]
    return Check("cross_build", "failed" if over else "passed", req, measured,
                 f"over budget: {', '.join(over)}" if over else None), report


def _pil_check(device: Device, float_dir: Path, work: Path) -> Check:
    from .harness.runners import pil
    from .harness.runners.firmware import BuildError, Firmware
    from .harness.experiments.scenarios import load_unload
    from .harness.runners.target import cross_compiler

    req = (f"the float controller on an emulated Cortex-M4F (QEMU mps2-an386) replays the "
           f"host float build's closed loop (-ffp-contract=off on both) bit for bit: every "
           f"output of every step, at K_Oo = {', '.join(f'{k:g}' for k in STIFFNESSES)} N/m")
    missing = [t for t in (cross_compiler(), _qemu()) if shutil.which(t) is None]
    if missing:
        return Check("pil", "skipped", req, reason=f"{' and '.join(missing)} not found on PATH "
                     f"(apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
                     f"qemu-system-arm)")
    try:
        elf = pil.build_image(float_dir, work)
    except BuildError as exc:
        return Check("pil", "failed", req, reason=f"the PIL image does not build: {exc}")
    host = Firmware(float_dir, library=pil.host_library(float_dir))
    measured, bad = {}, []
    for K_Oo in STIFFNESSES:
        run = load_unload(host, device, K_Oo, camera=_camera())
        try:
            target = pil.run_image(elf, run.trace["x_meas"], run.trace["x_ref"], "float",
                                   workdir=work / f"run_{K_Oo:g}")
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            bad.append(f"K_Oo = {K_Oo:g} N/m: QEMU run failed: {exc}")
            continue
        diff = pil.bit_identical(target.outputs, run.trace, "float")
        measured[f"{K_Oo:g}"] = {"steps": target.steps, "differing_samples": diff,
                                 "state_bytes": target.state_bytes,
                                 "step_stack_bytes_used": target.step_stack_bytes}
        if any(diff.values()):
            bad.append(f"K_Oo = {K_Oo:g} N/m: differing samples {diff}")
    return Check("pil", "failed" if bad else "passed", req, measured, "; ".join(bad) or None)


def _envelope_check(device: Device, float_dir: Path):
    """The camera-fault envelope (docs/firmware.md, "Measured envelope") of the firmware to
    flash on the device's own plant: the check and the matrix's result (for the heat map)."""
    from .harness.experiments import envelope

    res = envelope.envelope_matrix(float_dir, device)
    _, lines, data = envelope.judge_envelope(res)
    judged = {line.split(":", 1)[0][5:]: line.startswith("ok") for line in lines}
    failed = [name for name in envelope.SAFETY_LINES if not judged.get(name, True)]
    rows = data["cells"]
    measured = {"cells": len(rows.get("past_reference", [])),
                "runs_without_fault": len(data["false_alarms"]),
                "past_reference_max": max(rows.get("past_reference", [0.0])),
                "force_ratio_max": max(rows.get("force_ratio", [0.0])),
                "latched_below_max_dropout": sum(
                    1 for lat, d in zip(rows.get("latched", []), rows.get("duration", []))
                    if lat and d < device.max_dropout),
                "alarm_runs_without_fault": sum(
                    1 for r in data["false_alarms"] if r["false_alarms"] & envelope.ALARM_BITS),
                "late_alarm_cells": sum(
                    1 for a, lat in zip(rows.get("false_alarms", []), rows.get("latched", []))
                    if a & envelope.ALARM_BITS and not lat)}
    check = Check("camera_envelope", "failed" if failed else "passed",
                  "every freeze and dropout of 1 ms to 3 s in every phase of the load/unload "
                  "test, on elastic, Hertzian and viscoelastic oocytes of 0.006-0.05 N/m with "
                  "0-50 nm of camera noise, keeps the indenter within 2 µm past the reference "
                  "and the force within F_max, moves it only away from the oocyte after a "
                  "latch, keeps every accessor finite (the alarms of 60 s runs without a fault "
                  "and those late after a fault are counted, not failed on)",
                  measured, "; ".join(line for line in lines if line.startswith("FAIL"))
                  if failed else None)
    return check, res


def _box_check(identification, device: Device) -> Check:
    """The identification is precise enough for the certificate's box to cover the truth."""
    from .design.loop import PLANT_PARAMETERS

    rel = {p: getattr(identification, p).relative if getattr(identification, p).std > 0
           else 0.0 for p in PLANT_PARAMETERS}
    over = [p for p, r in rel.items() if r > device.uncertainty]
    return Check("identification_within_box", "failed" if over else "passed",
                 f"each identified plant parameter's 95 % confidence interval lies inside the "
                 f"certificate's box of ±{device.uncertainty * 100:g} % (so the certified "
                 f"plants include the true one, at 95 % per parameter)",
                 {"relative_half_width": rel, "box": device.uncertainty},
                 f"{', '.join(over)} known less precisely than the box" if over else None)


def _host_check(double_dir: Path, float_dir: Path):
    from .harness.runners.firmware import BuildError, Firmware, HOST_FLAGS, WARNING_FLAGS

    req = (f"both folders build with the host C compiler ({' '.join(HOST_FLAGS + WARNING_FLAGS)}"
           f", plus the ctypes harness) and load")
    try:
        fws = Firmware(double_dir), Firmware(float_dir)
    except (BuildError, OSError) as exc:
        return Check("host_build", "failed", req, reason=str(exc)), None
    return Check("host_build", "passed", req, {"state_bytes": {"double": fws[0].size(),
                                                                "float": fws[1].size()}}), fws


def _sanitizer_check(device: Device, device_file: Path, folders: dict[str, Path]) -> Check:
    from . import sanitizers as san
    from .harness.runners.firmware import BuildError

    xm, _ = fuzz = san.fuzz_inputs()
    req = (f"both folders built with {' '.join(san.SANITIZE[:2])} (every report fatal) run the "
           f"load-unload test at K_Oo = {san.K_OO:g} N/m in closed loop and {xm.size} arbitrary "
           f"inputs (NaN, infinities, huge, denormal, random bits; one run call and "
           f"{san.STEP_CALLS} single steps) without a report, bit-identical to the ordinary "
           f"build")
    try:
        out = san.sanitized_run(folders, device_file, fuzz)
    except san.SanitizerUnavailable as exc:
        return Check("sanitizers", "skipped", req, reason=str(exc))
    except (san.SanitizerReport, BuildError) as exc:
        return Check("sanitizers", "failed", req, reason=str(exc).splitlines()[0])
    diff = san.differing_samples(out, san.reference_run(folders, device, fuzz))
    bad = {k: v for k, v in diff.items() if v}
    measured = {real: {"closed_loop_steps": int(out[f"{real}/closed/i"].size),
                       "fuzz_samples": int(out[f"{real}/fuzz/i"].size),
                       "single_steps": int(out[f"{real}/fuzzstep/i"].size),
                       "differing_samples": sum(v for k, v in diff.items()
                                                if k.startswith(real + "/"))}
                for real in folders}
    return Check("sanitizers", "failed" if bad else "passed", req, measured,
                 f"outputs differ from the ordinary build: {bad}" if bad else None)


def _misra_check(folders: dict[str, Path]) -> Check:
    from .harness.runners import misra

    req = ("cppcheck --enable=all --addon=misra (C99, arm32) over virco.c and virco.h of both "
           "folders finds nothing but the deviations recorded in virco's misra/deviations.md "
           "(each one rule, one region, matching lines), unused functions only of the ABI, and "
           "no finding of cppcheck's own checks")
    try:
        res = misra.analyse(folders)
    except FileNotFoundError as exc:
        return Check("misra", "skipped", req, reason=f"{exc} (apt-get install cppcheck)")
    except RuntimeError as exc:
        return Check("misra", "failed", req, reason=str(exc).splitlines()[0])
    by_rule: dict[str, int] = {}
    for f in res.findings:
        key = f"{f.id} ({f.region})"
        by_rule[key] = by_rule.get(key, 0) + 1
    measured = {"cppcheck": misra.cppcheck_version(), "findings": len(res.findings),
                "deviated_findings_by_rule": dict(sorted(by_rule.items())),
                "uncovered": len(res.uncovered),
                "unused_functions_outside_abi": sorted(res.unused_outside_abi)}
    problems = [f.describe() for f in res.uncovered[:3]] + [
        f"unused function {n} outside the ABI" for n in sorted(res.unused_outside_abi)]
    return Check("misra", "passed" if res.clean else "failed", req, measured,
                 None if res.clean else f"{len(res.uncovered)} finding(s) not recorded as "
                 f"deviations: " + "; ".join(problems))


def _proof_check(folders: dict[str, Path]) -> Check:
    from .proof import INPUTS, PRECISION, ProofUnavailable, prove

    req = (f"Frama-C EVA (-eva-precision {PRECISION}) over virco_init and an unbounded loop of "
           f"virco_step, {INPUTS}, in both folders: no alarm (no overflow, invalid access or "
           f"undefined behaviour), |i| <= VIRCO_I_MAX, every accessor finite and every state "
           f"within its bound (design.json's state_bounds) proven after every step, every "
           f"statement reached")
    measured: dict = {}
    problems = []
    try:
        for real, folder in folders.items():
            p = prove(folder)
            measured["frama_c"] = p.frama_c
            measured[real] = {"alarms": p.alarms, "assertions": p.assertions,
                              "assertions_valid": p.valid,
                              "assertions_unknown": p.unknown, "assertions_invalid": p.invalid,
                              "statements_reached_percent": p.coverage, "proven": p.proven}
            if not p.proven:
                problems.append(f"{real}: {p.alarms} alarm(s), {p.valid} of {p.assertions} "
                                f"assertions valid, {p.coverage:g} % reached")
    except ProofUnavailable as exc:
        return Check("proof", "skipped", req, reason=str(exc))
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        return Check("proof", "failed", req, reason=str(exc).splitlines()[0])
    return Check("proof", "failed" if problems else "passed", req, measured,
                 "; ".join(problems) or None)


def _mcdc_check(folders: dict[str, Path]) -> Check:
    from . import firmware_c
    from .harness.experiments import mcdc
    from .harness.runners.mcdc import ToolsMissing

    req = ("clang's MC/DC instrumentation of virco_step, its input guard and its core, driven "
           "by the vectors of harness/experiments/mcdc.py (the double firmware back to back "
           f"with the reference, within {mcdc.REL_TOL:g}): every decision and condition outcome "
           "covered, every MC/DC pair shown but the ones firmware_c/coverage/justifications.md "
           "lists, and none of those covered")
    measured: dict = {}
    problems = []
    try:
        justified = mcdc.justifications(firmware_c.path("coverage", "justifications.md"))
        for real, folder in folders.items():
            cov, rows = mcdc.measure(folder)
            measured["clang"] = cov.clang
            worst = [r["worst"] for r in rows.values() if r["worst"] is not None]
            measured[real] = {
                **{f"{k}_covered": list(cov.total(k)) for k in ("decisions", "conditions",
                                                                  "outcomes")},
                "justified": len(justified), "sets": len(rows),
                "steps": sum(r["steps"] for r in rows.values()),
                "worst_relative_deviation": max(worst)}
            problems += [f"{real}: {p}" for p in
                         mcdc.judge(cov, rows, justified, against_reference=real == "double")]
    except (ToolsMissing, FileNotFoundError) as exc:
        return Check("mcdc", "skipped", req, reason=str(exc))
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        return Check("mcdc", "failed", req, reason=str(exc).splitlines()[0])
    return Check("mcdc", "failed" if problems else "passed", req, measured,
                 "; ".join(problems[:3]) or None)


def _timed(make, log, lock: threading.Lock):
    """``make()`` -> a check or a list of checks (or a tuple whose first item is one), each
    given the time ``make`` took and logged (under ``lock``: the checks run in threads)."""
    start = time.perf_counter()
    out = make()
    seconds = time.perf_counter() - start
    made = out[0] if isinstance(out, tuple) else out
    for check in made if isinstance(made, list) else [made]:
        check.seconds = seconds
        with lock:
            log(check.line())
    return out


class _AtOnce:
    """What :class:`ThreadPoolExecutor` does, in the calling thread: each call runs when it is
    submitted (a sequential build)."""

    def __enter__(self) -> _AtOnce:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def submit(self, fn, *args) -> Future:
        done: Future = Future()
        try:
            done.set_result(fn(*args))
        except BaseException as exc:  # noqa: BLE001 - re-raised by result(), as a pool would
            done.set_exception(exc)
        return done


def _run_checks(device: Device, tmp: Path, copy: str, folders: dict, work: Path,
                log, concurrent: bool = True) -> tuple[list[Check], dict, dict | None, Check]:
    """The checks of the written folders (host build to PIL), concurrently where they can be.

    cppcheck (two processes, one per folder) and Frama-C's proof start at once; the sanitized
    builds and their child process, then the MC/DC coverage, once the ordinary host builds are
    made (the reference runs of the sanitizer check load them); the closed-loop checks, the
    cross build and PIL run meanwhile in this thread, then the report's figures. Returns the
    checks in the order of :data:`CHECKS`, the double runs of the closed loop (for the report),
    the cross build's report and the ``report_figures`` check. Without ``concurrent`` every
    check runs in this thread, one after another, in the same order of submission: the same
    results.
    """
    from .report import draw_figures

    dirs = {real: tmp / real for real in ("double", "float")}
    lock = threading.Lock()
    with (ThreadPoolExecutor(max_workers=2, thread_name_prefix="virco-check") if concurrent
          else _AtOnce()) as pool:
        misra = pool.submit(_timed, lambda: _misra_check(dirs), log, lock)
        proof = pool.submit(_timed, lambda: _proof_check(dirs), log, lock)
        host, fws = _timed(lambda: _host_check(dirs["double"], dirs["float"]), log, lock)
        sanitizers = pool.submit(_timed, lambda: _sanitizer_check(device, tmp / copy, dirs), log,
                                 lock)
        coverage = pool.submit(_timed, lambda: _mcdc_check(dirs), log, lock)
        loop_checks, runs = [], {}
        if fws is not None:
            loop_checks, runs = _timed(lambda: _closed_loop_checks(device, *fws), log, lock)
        cross, target = _timed(lambda: _cross_check(dirs["float"]), log, lock)
        pil_check = _timed(lambda: _pil_check(device, dirs["float"], work / "pil"), log, lock)
        env_check, env = _timed(lambda: _envelope_check(device, dirs["float"]), log, lock)
        # The report's figures need no check's outcome: drawn while cppcheck finishes (logged
        # after the verdict, as the report's own check).
        start = time.perf_counter()
        figures = draw_figures(tmp / "report", device, folders, runs, env)
        figures.seconds = time.perf_counter() - start
        checks = [host, *loop_checks, sanitizers.result(), misra.result(), proof.result(),
                  coverage.result(), cross, pil_check, env_check]
    return checks, runs, target, figures


# -- provenance ------------------------------------------------------------------------------

#: What the toolchain is made of: its packages (with their data) and, of virco.firmware_c, the
#: folders a build uses. The source fingerprint covers these files as installed, so a wheel
#: and the checkout it was built from give the same fingerprint.
_PACKAGES = ("virco", "virco.commands", "virco.design", "virco.codegen", "virco.harness",
             "virco.harness.world", "virco.harness.runners", "virco.harness.experiments",
             "virco.firmware_c")
_FIRMWARE_C = ("pil", "misra", "hand", "coverage")
_SOURCE_SUFFIXES = {".py", ".j2", ".c", ".h", ".ld", ".toml", ".md", ".txt"}
#: The same files in a checkout, for git (relative to the checkout's root).
_SOURCES = ("virco", "design", "codegen", "harness", "firmware_c/__init__.py", "firmware_c/pil",
            "firmware_c/misra", "firmware_c/hand", "firmware_c/coverage", "pyproject.toml")


def _qemu() -> str:
    """The QEMU command, as :mod:`virco.harness.runners.pil` runs it (environment variable
    ``QEMU``)."""
    from .harness.runners.pil import QEMU
    return os.environ.get("QEMU", QEMU)


def _root() -> Path:
    """The checkout the package is imported from (meaningful only if it holds ``.git``)."""
    return Path(__file__).resolve().parent.parent


def _source_files() -> dict[str, Path]:
    """Installed path -> file of every source of the toolchain (see :data:`_PACKAGES`)."""
    import importlib.resources

    out = {}
    for package in _PACKAGES:
        base = Path(str(importlib.resources.files(package)))
        for q in sorted(base.rglob("*")):
            rel = q.relative_to(base)
            if not q.is_file() or q.suffix not in _SOURCE_SUFFIXES or "__pycache__" in rel.parts:
                continue
            # A subfolder that is a package of its own is listed under its own name.
            if any((base / Path(*rel.parts[:k]) / "__init__.py").is_file()
                   for k in range(1, len(rel.parts))):
                continue
            if package == "virco.firmware_c" and len(rel.parts) > 1 \
                    and rel.parts[0] not in _FIRMWARE_C:
                continue  # the golden folders of a checkout are not installed
            out[f"{package.replace('.', '/')}/{rel.as_posix()}"] = q
    return out


def _first_line(cmd: list[str]) -> str | None:
    if shutil.which(cmd[0]) is None:
        return None
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    lines = (out.stdout or out.stderr).splitlines()
    return lines[0].strip() if lines else None


def _dist_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def toolchain_info() -> dict:
    """Versions of virco, its dependencies and the C tools, and the toolchain's git state.

    ``git.dirty`` is true when a tracked file of the toolchain's sources is modified or an
    untracked one exists there: the commit then does not describe what ran, and
    ``source_sha256`` (every source file's path and bytes) is what identifies it.
    """
    from .harness.runners.misra import cppcheck_version
    from .harness.runners.target import cross_compiler

    root = _root()
    digest = hashlib.sha256()
    for name, q in sorted(_source_files().items()):
        digest.update(name.encode() + b"\0" + q.read_bytes() + b"\0")
    git: dict[str, object] = {"commit": None, "dirty": None, "source_sha256": digest.hexdigest()}
    if shutil.which("git") and (root / ".git").exists():
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True)
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                 "--untracked-files=all", "--", *_SOURCES], capture_output=True,
                                text=True)
        if head.returncode == 0:
            git["commit"] = head.stdout.strip()
            git["dirty"] = bool(status.stdout.strip()) if status.returncode == 0 else None
    return {
        "virco": __version__,
        "python": platform.python_version(),
        **{name: _dist_version(name) for name in ("casadi", "numpy", "scipy", "jinja2",
                                                   "matplotlib")},
        "cc": _first_line([os.environ.get("CC", "cc"), "--version"]),
        "arm-none-eabi-gcc": _first_line([cross_compiler(), "--version"]),
        "qemu-system-arm": _first_line([_qemu(), "--version"]),
        "cppcheck": cppcheck_version(),
        "git": git,
    }


def _rounded(obj):
    if isinstance(obj, float):
        return obj if obj == 0.0 or not math.isfinite(obj) else float(f"{obj:.{DIGITS}g}")
    if isinstance(obj, (np.floating,)):
        return _rounded(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, dict):
        return {str(k): _rounded(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v) for v in obj]
    return obj


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def manifest(folder: Path, device: dict, inputs: dict, folders: dict[str, GeneratedFolder],
             checks: list[Check], target: dict | None, tools: dict,
             result: str = PASSED) -> dict:
    """The manifest of a build folder (every file in it but the manifest, hashed).

    ``result`` is :func:`verdict` of the checks: ``"passed"`` or ``"incomplete"`` (with the
    skipped checks listed under ``skipped``)."""
    files = {p.relative_to(folder).as_posix(): _sha256(p)
             for p in sorted(folder.rglob("*")) if p.is_file() and p.name != MANIFEST}
    doc = folders["float"].design_json
    return _rounded({
        "manifest_version": 1,
        "result": result,
        "skipped": [c.name for c in checks if c.status == "skipped"],
        "device": device,
        "inputs": inputs,
        "files": files,
        "flash": "float",
        "toolchain": tools,
        "certificate": doc["certificate"],
        "margins": doc["margins"],
        "noise": doc["noise"],
        "checks": {c.name: c.to_json() for c in checks},
        "target_build": target,
    })


# -- the build -------------------------------------------------------------------------------


def build(device: Device, device_text: str, device_file: str, out: str | Path,
          allow_skip: bool = False, identification=None, records: dict | None = None,
          log=None, sign_key=None, concurrent: bool = True) -> BuildResult:
    """Build, check and document the firmware of one device into ``out``.

    Parameters
    ----------
    device : Device
        The validated device; it must have a serial (``[device] serial``).
    device_text : str
        Its device file's text (copied verbatim to ``out/NAME.toml`` and hashed).
    device_file : str
        The name the manifest gives the device file (no folder).
    out : path
        Output folder; replaced only if it holds exactly an earlier virco output (its record,
        :mod:`virco.outputs`), atomically.
    allow_skip : bool
        A check that cannot run (a tool missing) is recorded as skipped and the build written
        with the result ``"incomplete"``; without it (the default) such a check fails the
        build.
    identification : Identification, optional
        When the device was identified: goes into the manifest and the report.
    records : dict, optional
        The identification's records by role (names and hashes go into the manifest).
    log : callable, optional
        ``log(line)`` for progress.
    sign_key : Ed25519PrivateKey, optional
        Signs ``manifest.json`` (:mod:`virco.signing`): the signature goes beside it, and
        ``virco verify --trust`` checks it.
    concurrent : bool
        Run the independent checks at once (the default), or one after another in this thread:
        the same folder, byte for byte, only slower (the checks' lines come in another order).

    Raises
    ------
    CertificateError
        The certificate refuses the design (nothing written).
    BuildFailed
        A check failed, or was skipped without ``allow_skip`` (nothing written).
    DeviceError
        The device has no serial (nothing done).
    OutputError
        ``out`` is something other than an earlier virco output, or cannot be written; or
        another run is writing it.
    """
    log = log or (lambda line: None)
    if device.serial is None:
        raise DeviceError(f"{device.source}: missing key device.serial, which virco build "
                          f"requires (the indenter's serial number, {SERIAL_RULE}): add "
                          f"[device] serial = \"...\"")
    with claim_folder(out, "--out") as claim:
        return _build(claim, device, device_text, device_file, allow_skip, identification,
                      records, log, sign_key, concurrent)


def _generate_command(device_file: str, real: str) -> str:
    """The command that regenerates a build's folder of type ``real`` from its copy of the
    device file (written into the banners)."""
    return shlex.join(["virco", "generate", "--device", device_file]
                      + ([] if real == "double" else ["--real", real]) + ["--out", "DIR"])


def _certificate_check(device: Device, cert) -> Check:
    """The certificate that ``virco generate`` proved before rendering, as the build's check."""
    w = cert.worst_case()
    return Check("certificate", "passed",
                 f"worst spectral radius <= exp(-Ts/tau_max) over K_Oo in "
                 f"[{device.K_Oo_min:g}, {device.K_Oo_max:g}] N/m ({device.n_K_Oo} points), "
                 f"latency 0..{device.latency_max}, ±{device.uncertainty * 100:g} % on m, "
                 f"K_v, K_m, K_e (checked by virco generate before rendering)",
                 {"worst_spectral_radius": w["spectral_radius"], "bound": cert.bound,
                  "worst_K_Oo": w["K_Oo"], "worst_latency": w["latency"],
                  "cases": int(cert.rho.size)})


def _build(claim: FolderClaim, device: Device, device_text: str, device_file: str,
           allow_skip: bool, identification, records, log, sign_key=None,
           concurrent: bool = True) -> BuildResult:
    from .report import write_text

    copy = f"{device.name}.toml"  # the device's name is its file's stem: keep it
    start = time.perf_counter()
    folders = {real: render(device, FirmwareConfig(CoreConfig(real)),
                            command=_generate_command(copy, real))
               for real in ("double", "float")}  # the certificate runs in render()
    assurance = folders["float"].assurance
    assert assurance is not None  # VIRCO's law is certified (a baseline has no assurance)
    checks = [_certificate_check(device, assurance.certificate)]
    checks[0].seconds = time.perf_counter() - start  # both folders rendered, each certified
    log(checks[0].line())
    if identification is not None:
        checks.append(_box_check(identification, device))
        log(checks[-1].line())
    tmp = claim.temporary()
    work = Path(tempfile.mkdtemp(prefix="virco-build-work-"))
    try:
        (tmp / copy).write_text(device_text, encoding="utf-8")
        for real, folder in folders.items():
            write_tree(tmp / real, folder.files)
        made, runs, target, figures = _run_checks(device, tmp, copy, folders, work, log,
                                                    concurrent)
        checks += made
        verdict(checks, allow_skip)  # raises BuildFailed before the report is written
        # The report comes last: it shows every check, its own (the figures) included.
        write_text(tmp / "report", device, folders, checks, runs, identification, figures)
        checks.append(figures)
        log(figures.line())
        result = verdict(checks, allow_skip)
        dev_entry = {"file": device_file, "sha256": hashlib.sha256(
            device_text.encode("utf-8")).hexdigest(), "name": device.name,
                     "copy": copy, "serial": device.serial}
        inputs = {}
        if identification is not None:
            dev_entry["identified"] = identification.to_json()
            inputs = {role: {"file": r.source.replace("\\", "/").rsplit("/", 1)[-1],
                             "sha256": r.sha256, "frames": r.n}
                      for role, r in (records or {}).items()}
        doc = manifest(tmp, dev_entry, inputs, folders, checks, target, toolchain_info(),
                       result)
        text = json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n"
        (tmp / MANIFEST).write_text(text, encoding="utf-8")
        if sign_key is not None:
            from .signing import SIGNATURE, sign, signature_text
            (tmp / SIGNATURE).write_text(signature_text(sign(sign_key, text.encode("utf-8"))),
                                         encoding="utf-8")
        out = claim.commit(tmp)
        return BuildResult(out=out, manifest=doc, checks=checks)
    finally:
        shutil.rmtree(work, ignore_errors=True)
