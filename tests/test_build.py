"""``virco build``: a full, checked, traceable build per device, reproducible byte for byte.

The builds are made once per module (fixtures) and inspected by several tests: one through the
command line (a subprocess, as the factory runs it), one in-process from the same device file
(which must give the same bytes), one identified from simulated records. The failure paths
(a refused design, a failed check, a check that could not run without --allow-skip, a device
without a serial) must write nothing; `virco verify` names every difference from the manifest.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.metadata
import json
import os
import platform
import pty
import re
import shutil
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import in_ci, require_tool
from virco import build as vbuild
from virco import cli
from virco.design.device import load_device
from virco.design.identification import identify_files
from virco.design.records import write_record
from virco.harness.experiments.simulated_records import (free_response_record, pixel_camera,
                                                         steps_record)
from virco.outputs import RECORD, OutputError
from virco.harness.runners.target import BUDGET

#: A whole build (or whole-folder analysis) per module: the quick loop (-m 'not slow') skips it.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
#: The tools each check needs (a check may be skipped only where one is missing, never in CI);
#: the sanitizers need the C compiler's ASan runtime.
TOOLS = {"cross_build": ["arm-none-eabi-gcc"], "pil": ["arm-none-eabi-gcc", "qemu-system-arm"],
         "misra": ["cppcheck"], "sanitizers": []}


def _can_run(name: str) -> bool:
    if name == "sanitizers":
        from virco import sanitizers
        try:
            sanitizers.child_env()
        except sanitizers.SanitizerUnavailable:
            return False
    return all(shutil.which(t) for t in TOOLS[name])


#: On a machine without some tool (never in CI) the builds below are made with --allow-skip.
ALLOW_SKIP = not in_ci() and not all(_can_run(name) for name in TOOLS)


def virco(*args):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True)


def files_of(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def serial_device(default_device):
    return default_device.with_overrides(serial="SN0001")


@pytest.fixture(scope="module")
def device_file(tmp_path_factory, serial_device):
    """The default device written as a factory device file, devices/SN0001.toml."""
    path = tmp_path_factory.mktemp("devices") / "SN0001.toml"
    path.write_text(serial_device.to_toml(), encoding="utf-8")
    return path


def _json_of(out: Path) -> Path:
    """Where cli_build's --json goes: beside the folder that holds the build."""
    return out.parent.with_name(out.parent.name + ".json")


def virco_on_a_terminal(*args):
    """Run virco as a person at a terminal does: stderr a terminal (80 columns), stdout read
    line by line as it comes. ``stdout``, ``stderr`` (text), ``returncode``, and ``arrived``:
    each stdout line with the seconds since the start at which it was read."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "virco", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    err: list[bytes] = []

    def read_terminal():
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the other end closed
                return
            if not chunk:
                return
            err.append(chunk)
    reader = threading.Thread(target=read_terminal, daemon=True)
    reader.start()
    arrived = [(line.decode(), time.perf_counter() - start) for line in proc.stdout]
    proc.wait()
    reader.join(timeout=30)
    os.close(master)
    return SimpleNamespace(returncode=proc.returncode, arrived=arrived,
                           stdout="".join(line for line, _ in arrived),
                           stderr=b"".join(err).decode(errors="replace"))


@pytest.fixture(scope="module")
def cli_build(tmp_path_factory, device_file):
    out = tmp_path_factory.mktemp("cli") / "SN0001"
    # --json outside the folder and its parent, which the other tests look at.
    r = virco_on_a_terminal("build", "--device", device_file, "--out", out, "--json",
                            _json_of(out), *(["--allow-skip"] if ALLOW_SKIP else []))
    return r, out


@pytest.fixture(scope="module")
def second_build(tmp_path_factory, device_file):
    """The same device built again, in-process, into another folder, its checks one after
    another (``concurrent=False``)."""
    out = tmp_path_factory.mktemp("again") / "build"
    return vbuild.build(load_device(device_file), device_file.read_text(encoding="utf-8"),
                        device_file.name, out, allow_skip=ALLOW_SKIP, concurrent=False)


@pytest.fixture(scope="module")
def manifest(cli_build):
    r, out = cli_build
    assert r.returncode == 0, r.stderr + r.stdout
    return json.loads((out / "manifest.json").read_text())


def test_build_passes_and_writes_everything(cli_build, manifest):
    r, out = cli_build
    assert set(files_of(out)) == {
        "SN0001.toml", "manifest.json", RECORD,
        *(f"{real}/{f}" for real in ("double", "float")
          for f in ("virco.h", "virco.c", "design.json", RECORD)),
        "report/report.md", "report/poles.png", "report/certificate.png",
        "report/load_unload.png", "report/camera_envelope.png"}
    assert manifest["result"] == ("incomplete" if ALLOW_SKIP else "passed")
    assert manifest["flash"] == "float" and manifest["skipped"] == [
        n for n, c in manifest["checks"].items() if c["status"] == "skipped"]
    assert bool(manifest["skipped"]) == ALLOW_SKIP
    for name in vbuild.CHECKS:
        if name != "identification_within_box":
            assert f" {name}" in r.stdout  # each check printed with its status
    assert f"wrote {out}" in r.stdout
    # Nothing left behind next to the output (the temporary build folder was renamed).
    assert [p.name for p in out.parent.iterdir()] == ["SN0001"]


def test_two_builds_are_byte_identical(cli_build, second_build):
    """Same inputs, same bytes: every file, manifest and report figures included, though the two
    builds ran in different folders (no absolute path leaks) and processes, one with its checks
    at once and the other with them one after another."""
    _, out = cli_build
    a, b = files_of(out), files_of(second_build.out)
    assert set(a) == set(b)
    different = [name for name in a if a[name] != b[name]]
    assert not different, different


def test_manifest_hashes_match_the_files(cli_build, manifest, device_file):
    _, out = cli_build
    files = files_of(out)
    assert set(manifest["files"]) == set(files) - {"manifest.json", RECORD}
    for name, digest in manifest["files"].items():
        assert digest == sha(files[name]), name
    # virco's record of the folder (what a rebuild may replace) covers the manifest too.
    owned = json.loads(files[RECORD])["files"]
    assert set(owned) == set(files) - {RECORD}
    assert all(owned[name]["sha256"] == sha(files[name]) for name in owned)
    # The device: a verbatim copy of the file given, hashed as given.
    dev = manifest["device"]
    assert dev == {"file": "SN0001.toml", "copy": "SN0001.toml", "name": "SN0001",
                   "serial": "SN0001", "sha256": sha(device_file.read_bytes())}
    assert files["SN0001.toml"] == device_file.read_bytes()
    # The generated headers carry the SHA-256 of their design.json: consistent with the files.
    for real in ("double", "float"):
        header = files[f"{real}/virco.h"].decode()
        assert manifest["files"][f"{real}/design.json"] in header
        assert '\n#define VIRCO_SERIAL "SN0001"\n' in header


def test_manifest_records_the_toolchain(manifest):
    tools = manifest["toolchain"]
    assert tools["python"] == platform.python_version()
    for dist in ("casadi", "numpy", "scipy", "jinja2"):
        assert tools[dist] == importlib.metadata.version(dist)
    assert tools["virco"] == importlib.metadata.version("virco")
    cc = subprocess.run([os.environ.get("CC", "cc"), "--version"], capture_output=True,
                        text=True).stdout
    assert tools["cc"] == cc.splitlines()[0].strip()
    assert len(tools["git"]["source_sha256"]) == 64


def test_manifest_records_the_cross_compiler(manifest):
    gcc = require_tool("arm-none-eabi-gcc")
    version = subprocess.run([gcc, "--version"], capture_output=True, text=True).stdout
    assert manifest["toolchain"]["arm-none-eabi-gcc"] == version.splitlines()[0].strip()


def test_manifest_records_the_git_commit(manifest):
    git = require_tool("git")
    if not (ROOT / ".git").exists():
        pytest.skip("not run from a git checkout: the manifest records no commit")
    head = subprocess.run([git, "-C", str(ROOT), "rev-parse", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    recorded = manifest["toolchain"]["git"]
    assert recorded["commit"] == head and isinstance(recorded["dirty"], bool)


def _tool_checks_must_run(name: str) -> bool:
    """The cross build, PIL, MISRA and sanitizer checks may be skipped only where their tools
    are missing, and never in CI (as tests/conftest.py's require_tool)."""
    return in_ci() or _can_run(name)


def test_checks_are_recorded_with_their_numbers(manifest, default_device):
    checks = manifest["checks"]
    assert set(checks) == set(vbuild.CHECKS) - {"identification_within_box"}
    for name, c in checks.items():
        if name in TOOLS and not _tool_checks_must_run(name):
            assert c["status"] == "skipped" and c["reason"]
            continue
        assert c["status"] == "passed", (name, c)
        assert c["measured"] and c["requirement"] and c["reason"] is None
    K = [f"{k:g}" for k in vbuild.STIFFNESSES]
    assert list(checks["tracking"]["measured"]) == K
    for k in K:
        assert checks["double_vs_reference"]["measured"][k]["max_relative_deviation"] <= 1e-9
        assert checks["tracking"]["measured"][k]["rms_error_m"] <= 0.5e-6
        f = checks["float_vs_reference"]["measured"][k]
        assert f["max_current_error_A"] <= 1e-3 * default_device.i_max
        assert f["max_position_estimate_error_m"] <= 0.01e-6
    # The certificate recorded is the design.json's, and below its bound.
    cert = checks["certificate"]["measured"]
    assert cert["worst_spectral_radius"] == manifest["certificate"]["worst_case"][
        "spectral_radius"] <= cert["bound"] == manifest["certificate"]["bound"]
    if checks["cross_build"]["status"] == "passed":
        m = checks["cross_build"]["measured"]
        assert (m["flash_bytes"] <= BUDGET["flash"] and m["state_bytes"] <= BUDGET["state"]
                and m["step_stack_bytes"] <= BUDGET["step_stack"])
        assert manifest["target_build"]["folder"] == "float"
    if checks["pil"]["status"] == "passed":
        for k in K:
            run = checks["pil"]["measured"][k]
            assert run["steps"] == 5701 and not any(run["differing_samples"].values())
    san = checks["sanitizers"]
    if san["status"] == "passed" or in_ci():
        for real in ("double", "float"):
            assert san["measured"][real] == {"closed_loop_steps": 5701, "fuzz_samples": 4000,
                                             "single_steps": 500, "differing_samples": 0}
    if checks["misra"]["status"] == "passed" or in_ci():
        m = checks["misra"]["measured"]
        assert m["uncovered"] == 0 and m["unused_functions_outside_abi"] == []
        # Both folders, the deviated rules only; unusedFunction names the 8 ABI functions.
        assert set(m["deviated_findings_by_rule"]) <= {
            "misra-c2012-10.3 (core)", "misra-c2012-10.6 (core)", "misra-c2012-12.1 (core)",
            "misra-c2012-2.5 (header)", "unusedFunction (wrapper)"}
        assert m["deviated_findings_by_rule"]["unusedFunction (wrapper)"] == 16  # 8 ABI x 2


def test_the_numbers_are_those_of_the_firmware_in_the_folder(cli_build, manifest, default_device):
    """Replay one check on the built double folder, independently of the build: the paper's
    load-unload at 0.02 N/m with the same camera gives the RMS error the manifest records (to its
    7 significant digits: the simulation is deterministic)."""
    from virco.harness.world.camera import Camera
    from virco.harness.runners.firmware import Firmware
    from virco.harness.experiments.scenarios import load_unload

    _, out = cli_build
    r = load_unload(Firmware(out / "double"), default_device, 0.02,
                    camera=Camera(seed=vbuild.CAMERA_SEED, latency=vbuild.CAMERA_LATENCY))
    recorded = manifest["checks"]["tracking"]["measured"]["0.02"]["rms_error_m"]
    assert r.figures["rms_error"] == pytest.approx(recorded, rel=1e-6)


def test_report_explains_the_build(cli_build, manifest):
    _, out = cli_build
    text = (out / "report" / "report.md").read_text()
    for heading in ("## Why this firmware is safe to flash", "## Parameters", "## Poles",
                    "## Robust-stability certificate", "## Hold check", "## Stability margins",
                    "## Noise",
                    "## Load-unload response", "## Camera-fault envelope", "## Checks"):
        assert heading in text
    rho = manifest["certificate"]["worst_case"]["spectral_radius"]
    assert f"{rho:.6f}" in text
    assert "hold: 10 µm into K_Oo = 0.05 N/m needs 1.31 A of i_max 2 A" in text  # (K_m+K_Oo)d/K_e
    for png in ("poles.png", "certificate.png", "load_unload.png", "camera_envelope.png"):
        data = (out / "report" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and f"({png})" in text
        assert b"matplotlib" not in data  # no Software metadata: reproducible


def test_each_check_is_shown_as_it_finishes_with_its_time(cli_build, manifest):
    """The checks run concurrently; each prints its line when done, with its wall time, while
    the manifest records them in CHECKS order, timeless (two builds are byte-identical)."""
    r, out = cli_build
    shown = re.findall(r"^  (PASSED|SKIPPED|FAILED) +(\w+) \((\d+\.\d) s\)", r.stdout, re.M)
    applied = [c for c in vbuild.CHECKS if c != "identification_within_box"]
    assert sorted(name for _, name, _ in shown) == sorted(applied)
    assert list(manifest["checks"]) == sorted(applied)  # the manifest's keys are sorted
    doc = json.loads(_json_of(out).read_text())
    assert doc["command"] == "build" and doc["result"] == manifest["result"]
    assert list(doc["checks"]) == applied  # CHECKS order, whatever order they finished in
    for status, name, seconds in shown:
        assert doc["checks"][name]["status"] == status.lower()
        assert abs(doc["checks"][name]["seconds"] - float(seconds)) <= 0.05 + 1e-9
        # The same numbers as the manifest's, which rounds them to DIGITS.
        assert vbuild._rounded(doc["checks"][name]["measured"]) == \
            manifest["checks"][name]["measured"]
    # The longest checks overlapped: the build took less than its checks' times added up.
    loop = {"double_vs_reference", "tracking", "float_vs_reference"}  # one set of runs
    total = sum(c["seconds"] for n, c in doc["checks"].items() if n not in loop - {"tracking"})
    assert doc["seconds"] < total
    assert all(0 < c["seconds"] <= doc["seconds"] for c in doc["checks"].values())
    text = (out / "report" / "report.md").read_text()
    assert not any(f"({seconds} s)" in text for _, _, seconds in shown)  # times: not here
    assert "checks that apply ran and passed" in text or manifest["result"] != "passed"


def test_each_check_line_arrives_when_its_check_is_done(cli_build, manifest):
    """Read as they come, not all at the end: every check started after the certificate's line
    was out, so a check's line arrives at least its own time after that line (1 s allowed for
    the pipe and the reader)."""
    r, _ = cli_build
    came = {m.group(1): t for line, t in r.arrived
            if (m := re.match(r"  (?:PASSED|SKIPPED|FAILED) +(\w+) \((\d+\.\d) s\)", line))}
    took = dict(re.findall(r"^  (?:PASSED|SKIPPED|FAILED) +(\w+) \((\d+\.\d) s\)", r.stdout,
                           re.M))
    assert set(came) == set(took) and "certificate" in came
    late = {name: (round(came[name] - came["certificate"], 1), took[name]) for name in came
            if name != "certificate"
            and came[name] - came["certificate"] < float(took[name]) - 1.0}
    assert late == {}
    assert max(map(float, took.values())) > 1.0  # some check took long enough to tell


def test_a_terminal_sees_the_bar_count_the_checks_and_its_time_run(cli_build, manifest):
    """On a terminal, tqdm's bar on stderr counts the checks; it is redrawn between them (its
    elapsed time runs while a long check works) and cleared at the end."""
    r, _ = cli_build
    frames = [f for f in re.split(r"[\r\n]", r.stderr) if f.startswith("virco build:")]
    applied = len(vbuild.CHECKS) - 1  # no identification: its check does not apply
    shown = [(int(m.group(1)), m.group(2)) for f in frames
             if (m := re.search(rf"(\d+)/{applied} \[(\d+:\d\d)", f))]
    counts = [count for count, _ in shown]
    assert counts and counts == sorted(counts) and counts[0] == 0 and counts[-1] >= 1
    # A count that stood while a check worked was shown at several elapsed times (a redraw
    # after each line alone would show each count at one or two).
    times = {count: {t for c, t in shown if c == count} for count in counts}
    assert max(map(len, times.values())) >= 3, times
    assert "PASSED" not in r.stderr  # the check lines go to stdout


def test_the_json_document_names_only_documented_keys(cli_build, manifest):
    """docs/results.md names every key of build's --json document."""
    from test_results_doc import undocumented_build

    _, out = cli_build
    assert undocumented_build(_json_of(out)) == set()


def test_regenerating_in_the_folder_gives_the_same_firmware(cli_build, tmp_path, monkeypatch,
                                                           capsys):
    """The report's 'Reproduce' claim: virco generate on the folder's device file (run
    in-process: the command line's code path without a second interpreter start)."""
    _, out = cli_build
    monkeypatch.chdir(out)
    for real in ("double", "float"):
        extra = [] if real == "double" else ["--real", "float"]
        assert cli.main(["generate", "--device", "SN0001.toml", *extra,
                         "--out", str(tmp_path / real)]) == 0, capsys.readouterr().err
        assert files_of(tmp_path / real) == files_of(out / real)


# -- failures write nothing ------------------------------------------------------------------


def test_refused_design_fails_and_writes_nothing(tmp_path, serial_device, capsys):
    """K_i = 3e5 is unstable at stiff oocytes (docs/design.md): the certificate refuses it."""
    path = tmp_path / "SN_bad.toml"
    path.write_text(serial_device.with_overrides(K_i=3e5).to_toml())
    out = tmp_path / "out" / "SN_bad"
    assert cli.main(["build", "--device", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "virco build: error: robust-stability certificate refused the design" in err
    assert "K_Oo = " in err and "spectral radius" in err
    assert not (tmp_path / "out").exists()


def test_failed_check_fails_the_build_naming_it(tmp_path, monkeypatch, serial_device):
    """A tracking bound no controller meets (1 nm), a MISRA deviations table with no rows, and
    both target tools missing: the build fails naming the failed checks and those that could
    not run, writes nothing."""
    from virco.harness.runners import misra
    monkeypatch.setattr(vbuild, "RMS_BOUND", 1e-9)
    monkeypatch.setenv("CROSS_CC", "no-such-arm-gcc")
    no_rows = tmp_path.parent / f"{tmp_path.name}-misra"
    no_rows.mkdir()
    shutil.copy(misra.MISRA_DIR / "suppressions.txt", no_rows)
    (no_rows / "deviations.md").write_text("# No deviations\n")
    monkeypatch.setattr(misra, "MISRA_DIR", no_rows)
    out = tmp_path / "SN"
    with pytest.raises(vbuild.BuildFailed) as exc:
        vbuild.build(serial_device, serial_device.to_toml(), "SN.toml", out)
    msg = str(exc.value)
    assert "nothing written" in msg
    assert "check tracking failed: K_Oo = 0.006 N/m: RMS" in msg
    assert "check cross_build skipped: no-such-arm-gcc not found on PATH" in msg
    assert "check pil skipped" in msg and "--allow-skip" in msg
    status = {c.name: c.status for c in exc.value.checks}
    assert status["double_vs_reference"] == "passed" and status["tracking"] == "failed"
    if shutil.which("cppcheck") or in_ci():
        assert status["misra"] == "failed"
        # Every finding of the generated code, none deviated (the MISRA suite itself counts).
        assert re.search(r"check misra failed: [1-9]\d* finding\(s\) not recorded as "
                         r"deviations: (double|float): misra-c2012-", msg), msg
    else:  # stated, not silent: this machine cannot run the MISRA part of the test
        assert status["misra"] == "skipped" and "cppcheck" in msg
    assert list(tmp_path.iterdir()) == []


def test_a_check_that_cannot_run_fails_the_build(tmp_path, monkeypatch, device_file, capsys):
    """Without --allow-skip, a missing cross compiler (cross_build and pil cannot run) is exit
    1 naming both checks, with nothing written."""
    monkeypatch.setenv("CROSS_CC", "no-such-arm-gcc")
    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))  # one stiffness: this is about skipping
    out = tmp_path / "SN0001"
    assert cli.main(["build", "--device", str(device_file), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "check cross_build skipped: no-such-arm-gcc not found on PATH" in err
    assert "check pil skipped" in err and "--allow-skip" in err
    assert list(tmp_path.iterdir()) == []


def test_allow_skip_writes_an_incomplete_build_that_verify_refuses(tmp_path, monkeypatch,
                                                                  device_file, capsys):
    """With --allow-skip a missing tool is a skipped check with its reason; the other checks
    still run and pass; the result is 'incomplete' in the manifest and the report, never
    'passed', and virco verify refuses the folder for flashing."""
    monkeypatch.setenv("CROSS_CC", "no-such-arm-gcc")
    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))
    out = tmp_path / "SN0001"
    assert cli.main(["build", "--device", str(device_file), "--out", str(out),
                     "--allow-skip"]) == 0
    captured = capsys.readouterr()
    assert "result incomplete" in captured.out and "INCOMPLETE" in captured.err
    m = json.loads((out / "manifest.json").read_text())
    assert m["result"] == "incomplete"
    assert m["skipped"] == ["cross_build", "pil"] or ALLOW_SKIP and {"cross_build", "pil"} <= set(
        m["skipped"])
    checks = m["checks"]
    for name in ("cross_build", "pil"):
        assert checks[name]["status"] == "skipped"
        assert "no-such-arm-gcc not found on PATH" in checks[name]["reason"]
    assert m["target_build"] is None
    assert all(c["status"] == "passed" for n, c in checks.items()
               if n not in ("cross_build", "pil") and not (ALLOW_SKIP and n in TOOLS))
    report = (out / "report" / "report.md").read_text()
    assert "**Result: incomplete.**" in report and "not for flashing" in report
    assert f"{len(m['skipped'])} skipped" in report
    assert cli.main(["verify", str(out)]) == 1
    err = capsys.readouterr().err
    assert "result 'incomplete'" in err and "not for flashing" in err
    assert ", ".join(m["skipped"]) in err
    assert cli.main(["verify", str(out), "--allow-incomplete"]) == 0
    assert "result incomplete" in capsys.readouterr().out


def test_an_existing_folder_that_is_no_build_is_not_replaced(tmp_path, serial_device):
    out = tmp_path / "precious"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match="notes.txt was not written by virco"):
        vbuild.build(serial_device, serial_device.to_toml(), "SN.toml", out)
    assert files_of(out) == {"notes.txt": b"keep me"}


# -- the serial number --------------------------------------------------------------------------


def test_build_requires_a_serial(tmp_path, default_device, capsys):
    """A device file without [device] serial: one line naming the file and the key, exit 2,
    before any work, nothing written. Also through the API."""
    path = tmp_path / "SN9.toml"
    path.write_text(default_device.to_toml())
    out = tmp_path / "out" / "SN9"
    assert cli.main(["build", "--device", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "device.serial" in err, err
    assert not (tmp_path / "out").exists()
    with pytest.raises(vbuild.DeviceError, match="device.serial"):
        vbuild.build(default_device, default_device.to_toml(), "SN9.toml", out)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, message", [
    (["--free-response", "free.csv", "--mass", "8e-6"], "--free-response needs --serial SN"),
    (["--free-response", "free.csv", "--mass", "8e-6", "--serial", "SN 1"],
     "--serial 'SN 1': must be 1 to 32 characters"),
    (["--device", "d.toml", "--serial", "SN1"], "--serial: only with --free-response"),
])
def test_serial_options(tmp_path, capsys, argv, message):
    assert cli.main(["build", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "o").exists()


def test_identify_writes_the_new_serial_never_the_base_files(tmp_path, default_device, capsys):
    """`virco identify --serial` writes [device] serial; without it the file has none, even
    when --base has one (that is another indenter's)."""
    truth = default_device.with_overrides(x_u=120e-6)
    free = write_record(tmp_path / "free.csv", *free_response_record(truth, pixel_camera(0))[:2])
    base = tmp_path / "SN0001.toml"
    base.write_text(default_device.with_overrides(serial="SN0001").to_toml())
    common = ["identify", "--free-response", str(free), "--mass", repr(truth.m),
              "--base", str(base)]
    assert cli.main([*common, "--serial", "SN0042", "--out", str(tmp_path / "a.toml")]) == 0
    assert load_device(tmp_path / "a.toml").serial == "SN0042"
    assert cli.main([*common, "--out", str(tmp_path / "b.toml")]) == 0
    assert load_device(tmp_path / "b.toml").serial is None
    assert "[device]" not in (tmp_path / "b.toml").read_text()
    assert cli.main([*common, "--serial", "SN/42", "--out", str(tmp_path / "c.toml")]) == 2
    assert "--serial 'SN/42': must be 1 to 32 characters" in capsys.readouterr().err
    assert not (tmp_path / "c.toml").exists()


# -- virco verify -----------------------------------------------------------------------------


@pytest.fixture
def built_copy(cli_build, manifest, tmp_path):
    _, out = cli_build
    copy = tmp_path / "SN0001"
    shutil.copytree(out, copy, symlinks=True)
    return copy


def test_verify_accepts_the_build_as_written(built_copy, manifest, capsys):
    argv = ["verify", str(built_copy)] + (["--allow-incomplete"] if ALLOW_SKIP else [])
    assert cli.main(argv) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert f"{len(manifest['files'])} files match manifest.json" in out
    assert "serial SN0001" in out and sha((built_copy / "manifest.json").read_bytes()) in out


def _tamper_modified(folder):
    p = folder / "float" / "virco.c"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit
    p.write_bytes(bytes(data))
    return "modified: float/virco.c"


def _tamper_missing(folder):
    (folder / "double" / "design.json").unlink()
    return "missing: double/design.json"


def _tamper_extra(folder):
    (folder / "float" / "virco_patch.c").write_text("int virco_patch;\n")
    return "extra: float/virco_patch.c"


def _tamper_extra_folder(folder):
    (folder / "float" / "old").mkdir()
    return "extra: float/old/"


def _tamper_symlink(folder):
    p = folder / "float" / "virco.h"
    target = folder.parent / "elsewhere.h"
    target.write_bytes(p.read_bytes())  # same bytes, but not the folder's own file
    p.unlink()
    p.symlink_to(target)
    return "not a regular file: float/virco.h"


def _tamper_serial(folder):
    """Another serial in the header, with every hash forged to match (the manifest's, the
    folder's records'): only the serial cross-check can see it."""
    p = folder / "float" / "virco.h"
    text = p.read_text().replace('VIRCO_SERIAL "SN0001"', 'VIRCO_SERIAL "SN0002"')
    p.write_text(text)
    record = json.loads((folder / "float" / RECORD).read_text())
    record["files"]["virco.h"] = {"bytes": len(text.encode()), "sha256": sha(text.encode())}
    (folder / "float" / RECORD).write_text(json.dumps(record))
    m = json.loads((folder / "manifest.json").read_text())
    m["files"]["float/virco.h"] = sha(text.encode())
    m["files"][f"float/{RECORD}"] = sha((folder / "float" / RECORD).read_bytes())
    (folder / "manifest.json").write_text(json.dumps(m))
    top = json.loads((folder / RECORD).read_text())
    for name in top["files"]:
        data = (folder / name).read_bytes()
        top["files"][name] = {"bytes": len(data), "sha256": sha(data)}
    (folder / RECORD).write_text(json.dumps(top))
    return "serial: float/virco.h has VIRCO_SERIAL 'SN0002'"


@pytest.mark.parametrize("tamper", [_tamper_modified, _tamper_missing, _tamper_extra,
                                    _tamper_extra_folder, _tamper_symlink, _tamper_serial])
def test_verify_names_every_difference(built_copy, capsys, tamper):
    expected = tamper(built_copy)
    assert cli.main(["verify", str(built_copy), "--allow-incomplete"]) == 1
    err = capsys.readouterr().err
    assert expected in err, err
    assert "FAILED" in err and "do not flash" in err
    assert len([line for line in err.splitlines() if "FAILED" not in line]) == 1, err


def test_verify_refuses_what_is_no_build(tmp_path, capsys):
    (tmp_path / "manifest.json").write_text("{not json")
    for folder in (tmp_path / "missing", tmp_path, tmp_path / "manifest.json"):
        assert cli.main(["verify", str(folder)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("virco verify: error: "), err


# -- identify, then build ---------------------------------------------------------------------


def test_identify_then_build(tmp_path, monkeypatch, default_device):
    """The factory flow in one go: records -> identified device -> checked build. The manifest
    names the records by hash; the identification's intervals sit inside the certificate's box.
    (One stiffness for the closed-loop checks: the full set runs in the builds above.)"""
    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))
    truth = default_device.with_overrides(x_u=120e-6)
    free = write_record(tmp_path / "free.csv", *free_response_record(truth, pixel_camera(0))[:2])
    steps = write_record(tmp_path / "steps.csv", *steps_record(truth, pixel_camera(1000)))
    base = tmp_path / "base.toml"  # the non-plant sections, with this indenter's serial
    base.write_text(default_device.with_overrides(serial="SN0002").to_toml())
    ident, device, text, records = identify_files(free, truth.m, steps, base=base,
                                                  name="SN0002")
    res = vbuild.build(device, text, "SN0002.toml", tmp_path / "SN0002",
                       identification=ident, records=records, allow_skip=ALLOW_SKIP)
    m = res.manifest
    assert m["inputs"] == {"free response": {"file": "free.csv", "sha256": sha(
        free.read_bytes()), "frames": records["free response"].n},
        "steps": {"file": "steps.csv", "sha256": sha(steps.read_bytes()),
                  "frames": records["steps"].n}}
    box = m["checks"]["identification_within_box"]
    assert box["status"] == "passed"
    assert all(0.0 <= r < 0.03 for r in box["measured"]["relative_half_width"].values())
    ided = m["device"]["identified"]
    for k in ("K_v", "K_m", "K_e"):
        lo, hi = ided[k]["ci95"]
        assert lo <= getattr(truth, k) <= hi
    assert (tmp_path / "SN0002" / "SN0002.toml").read_text() == text
    assert np.isclose(load_device(tmp_path / "SN0002" / "SN0002.toml").x_u, truth.x_u,
                      atol=1e-6)
