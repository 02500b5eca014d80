"""``virco build``: a full, checked, traceable build per device, reproducible byte for byte.

The builds are made once per module (fixtures) and inspected by several tests: one through the
command line (a subprocess, as the factory runs it), one in-process from the same device file
(which must give the same bytes), one identified from simulated records. The failure paths
(a refused design, a failed check, a missing tool under --require-all) must write nothing.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import in_ci
from virco import build as vbuild
from virco import cli
from virco.design.device import load_device
from virco.design.identification import identify_files
from virco.design.records import write_record
from virco.harness.experiments.simulated_records import free_response_record, pixel_camera, steps_record
from virco.outputs import RECORD, OutputError

ROOT = Path(__file__).resolve().parent.parent


def virco(*args):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True)


def files_of(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def device_file(tmp_path_factory, default_device):
    """The default device written as a factory device file, devices/SN0001.toml."""
    path = tmp_path_factory.mktemp("devices") / "SN0001.toml"
    path.write_text(default_device.to_toml(), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def cli_build(tmp_path_factory, device_file):
    out = tmp_path_factory.mktemp("cli") / "SN0001"
    r = virco("build", "--device", device_file, "--out", out)
    return r, out


@pytest.fixture(scope="module")
def second_build(tmp_path_factory, device_file):
    """The same device built again, in-process, into another folder."""
    out = tmp_path_factory.mktemp("again") / "build"
    return vbuild.build(load_device(device_file), device_file.read_text(encoding="utf-8"),
                        device_file.name, out)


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
        "report/load_unload.png"}
    assert manifest["result"] == "passed" and manifest["flash"] == "float"
    for name in vbuild.CHECKS:
        if name != "identification_within_box":
            assert f" {name}" in r.stdout  # each check printed with its status
    assert f"wrote {out}" in r.stdout
    # Nothing left behind next to the output (the temporary build folder was renamed).
    assert [p.name for p in out.parent.iterdir()] == ["SN0001"]


def test_two_builds_are_byte_identical(cli_build, second_build):
    """Same inputs, same bytes: every file, manifest and report figures included, though the two
    builds ran in different folders (no absolute path leaks) and processes."""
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
                   "sha256": sha(device_file.read_bytes())}
    assert files["SN0001.toml"] == device_file.read_bytes()
    # The generated headers carry the SHA-256 of their design.json: consistent with the files.
    for real in ("double", "float"):
        assert manifest["files"][f"{real}/design.json"] in files[f"{real}/virco.h"].decode()


def test_manifest_records_the_toolchain(manifest):
    tools = manifest["toolchain"]
    assert tools["python"] == platform.python_version()
    for dist in ("casadi", "numpy", "scipy", "jinja2"):
        assert tools[dist] == importlib.metadata.version(dist)
    assert tools["virco"] == importlib.metadata.version("virco")
    cc = subprocess.run([os.environ.get("CC", "cc"), "--version"], capture_output=True,
                        text=True).stdout
    assert tools["cc"] == cc.splitlines()[0].strip()
    if shutil.which("arm-none-eabi-gcc"):
        assert tools["arm-none-eabi-gcc"].startswith("arm-none-eabi-gcc")
    git = tools["git"]
    assert len(git["source_sha256"]) == 64
    if shutil.which("git") and (ROOT / ".git").exists():
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"],
                              capture_output=True, text=True).stdout.strip()
        assert git["commit"] == head and isinstance(git["dirty"], bool)


def _tool_checks_must_run(name: str) -> bool:
    """The cross build and PIL checks may be skipped only where their tools are missing, and
    never in CI (as tests/conftest.py's require_tool)."""
    tools = {"cross_build": ["arm-none-eabi-gcc"], "pil": ["arm-none-eabi-gcc",
                                                           "qemu-system-arm"]}[name]
    return in_ci() or all(shutil.which(t) for t in tools)


def test_checks_are_recorded_with_their_numbers(manifest, default_device):
    checks = manifest["checks"]
    assert set(checks) == set(vbuild.CHECKS) - {"identification_within_box"}
    for name, c in checks.items():
        if name in ("cross_build", "pil") and not _tool_checks_must_run(name):
            assert c["status"] == "skipped" and "not found on PATH" in c["reason"]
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
        assert m["flash_bytes"] < 2048 and m["state_bytes"] < 64 and m["step_stack_bytes"] < 100
        assert manifest["target_build"]["folder"] == "float"
    if checks["pil"]["status"] == "passed":
        for k in K:
            run = checks["pil"]["measured"][k]
            assert run["steps"] == 5701 and not any(run["differing_samples"].values())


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
                    "## Load-unload response", "## Checks"):
        assert heading in text
    rho = manifest["certificate"]["worst_case"]["spectral_radius"]
    assert f"{rho:.6f}" in text
    assert "hold: 10 µm into K_Oo = 0.05 N/m needs 1.31 A of i_max 2 A" in text  # (K_m+K_Oo)d/K_e
    for png in ("poles.png", "certificate.png", "load_unload.png"):
        data = (out / "report" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and f"({png})" in text
        assert b"matplotlib" not in data  # no Software metadata: reproducible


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


def test_refused_design_fails_and_writes_nothing(tmp_path, default_device, capsys):
    """K_i = 3e5 is unstable at stiff oocytes (docs/design.md): the certificate refuses it."""
    path = tmp_path / "SN_bad.toml"
    path.write_text(default_device.with_overrides(K_i=3e5).to_toml())
    out = tmp_path / "out" / "SN_bad"
    assert cli.main(["build", "--device", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "virco build: error: robust-stability certificate refused the design" in err
    assert "K_Oo = " in err and "spectral radius" in err
    assert not (tmp_path / "out").exists()


def test_failed_check_fails_the_build_naming_it(tmp_path, monkeypatch, default_device):
    """A tracking bound no controller meets (1 nm), and both target tools missing under
    --require-all: the build fails naming the failed and the skipped checks, writes nothing."""
    monkeypatch.setattr(vbuild, "RMS_BOUND", 1e-9)
    monkeypatch.setenv("CROSS_CC", "no-such-arm-gcc")
    out = tmp_path / "SN"
    with pytest.raises(vbuild.BuildFailed) as exc:
        vbuild.build(default_device, default_device.to_toml(), "SN.toml", out,
                     require_all=True)
    msg = str(exc.value)
    assert "nothing written" in msg
    assert "check tracking failed: K_Oo = 0.006 N/m: RMS" in msg
    assert "check cross_build skipped: no-such-arm-gcc not found on PATH" in msg
    assert "check pil skipped" in msg
    status = {c.name: c.status for c in exc.value.checks}
    assert status["double_vs_reference"] == "passed" and status["tracking"] == "failed"
    assert list(tmp_path.iterdir()) == []


def test_missing_tools_are_recorded_as_skipped(tmp_path, monkeypatch, default_device):
    """Without --require-all a missing tool is a skipped check, with its reason, not a
    failure; the other checks still run and pass."""
    monkeypatch.setenv("CROSS_CC", "no-such-arm-gcc")
    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))  # one stiffness: this is about skipping
    res = vbuild.build(default_device, default_device.to_toml(), "SN.toml", tmp_path / "SN")
    checks = res.manifest["checks"]
    for name in ("cross_build", "pil"):
        assert checks[name]["status"] == "skipped"
        assert "no-such-arm-gcc not found on PATH" in checks[name]["reason"]
    assert res.manifest["target_build"] is None
    assert all(c["status"] == "passed" for n, c in checks.items() if n not in ("cross_build",
                                                                                "pil"))
    assert "2 skipped" in (tmp_path / "SN" / "report" / "report.md").read_text()


def test_an_existing_folder_that_is_no_build_is_not_replaced(tmp_path, default_device):
    out = tmp_path / "precious"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match="notes.txt was not written by virco"):
        vbuild.build(default_device, default_device.to_toml(), "SN.toml", out)
    assert files_of(out) == {"notes.txt": b"keep me"}


# -- identify, then build ---------------------------------------------------------------------


def test_identify_then_build(tmp_path, monkeypatch, default_device):
    """The factory flow in one go: records -> identified device -> checked build. The manifest
    names the records by hash; the identification's intervals sit inside the certificate's box.
    (One stiffness for the closed-loop checks: the full set runs in the builds above.)"""
    monkeypatch.setattr(vbuild, "STIFFNESSES", (0.02,))
    truth = default_device.with_overrides(x_u=120e-6)
    free = write_record(tmp_path / "free.csv", *free_response_record(truth, pixel_camera(0))[:2])
    steps = write_record(tmp_path / "steps.csv", *steps_record(truth, pixel_camera(1000)))
    ident, device, text, records = identify_files(free, truth.m, steps, name="SN0002")
    res = vbuild.build(device, text, "SN0002.toml", tmp_path / "SN0002",
                       identification=ident, records=records)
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
