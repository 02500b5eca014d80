"""docs/results.md names every key a command's --json writes, at every depth (a key the code adds
without documenting it fails here, naming it)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from virco.design.device import SCHEMA

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "results.md"
EXAMPLES = ROOT / "examples"
COMMON = {"virco", "command", "units"}
#: Subtrees documented elsewhere: a device (every key of the device file, checked against
#: SCHEMA below) and a folder's design.json (docs/firmware.md).
DEVICE_KEYS = {"name"} | {f.section for f in SCHEMA} | {f.key for f in SCHEMA}


def virco(*args, cwd=None):
    r = subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                       text=True, cwd=cwd)
    assert r.returncode == 0, r.stderr
    return r


def documented(command: str) -> set[str]:
    text = DOC.read_text(encoding="utf-8")
    parts = text.split(f"## `virco {command}`")
    assert len(parts) == 2, f"docs/results.md has no section for virco {command}"
    return set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", parts[1].split("\n## ", 1)[0]))


#: Tables keyed by data, not names: cross's flash per function, section and constant table.
DATA = {"functions", "sections", "constants"}


def keys(obj, out: set, devices: list) -> None:
    """Every name-like key of ``obj`` (run labels and stiffnesses are data, not names); the
    ``device`` subtrees go to ``devices``, ``design`` is design.json."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
                keys(v, out, devices)
                continue
            out.add(k)
            if k in ("device", "firmware_device_values") and isinstance(v, dict):
                devices.append(v)
            elif k == "stack" and isinstance(v, dict):  # per function: virco_step's keys
                keys(v.get("virco_step", {}), out, devices)
            elif k not in DATA and k != "design":
                keys(v, out, devices)
    elif isinstance(obj, list):
        for v in obj:
            keys(v, out, devices)


def undocumented(path: Path, command: str) -> set[str]:
    doc = json.loads(path.read_text())
    found, devices = set(), []
    keys(doc, found, devices)
    for dev in devices:
        if "plant" in dev:  # a device as docs/results.md describes it: the device file's keys
            inner: set = set()
            keys(dev, inner, [])
            assert inner <= DEVICE_KEYS, inner - DEVICE_KEYS
    return found - COMMON - documented(command)


@pytest.mark.slow
def test_every_key_of_every_json_document_is_documented(tmp_path):
    runs = {
        "identify": ["identify", "--free-response", EXAMPLES / "SN0042_free.csv", "--mass",
                     "8.1e-6", "--steps", EXAMPLES / "SN0042_steps.csv", "--out",
                     tmp_path / "SN.toml"],
        "sweep": ["sweep", "--runs", "4"],
        "tune": ["tune", "--w0", "100,140", "--no-tracking"],
        "simulate": ["simulate", "--stiffness", "0.02"],
        "generate": ["generate", "--out", tmp_path / "fw"],
    }
    # Every scenario's figures (the elastic oocyte's force-indentation has its true stiffness).
    for scenario in ("free-response", "force-indentation", "contact-loss", "camera-faults"):
        runs[f"simulate {scenario}"] = ["simulate", "--scenario", scenario, "--model", "elastic"]
    runs["simulate stiffness-sweep"] = ["simulate", "--scenario", "stiffness-sweep",
                                        "--stiffness", "0.02", "--start-depth", "1e-6"]
    runs["simulate camera-envelope"] = ["simulate", "--scenario", "camera-envelope"]
    missing = {}
    for label, words in runs.items():
        out = tmp_path / f"{label.replace(' ', '_')}.json"
        virco(*words, "--json", out)
        missing[label] = undocumented(out, label.split()[0])
    # The envelope's own keys have a section of their own beside simulate's.
    missing["simulate camera-envelope"] -= documented("simulate --scenario camera-envelope")
    if shutil.which("arm-none-eabi-gcc"):
        out = tmp_path / "cross.json"
        virco("cross", "--firmware", tmp_path / "fw", "--json", out)
        missing["cross"] = undocumented(out, "cross")
    assert {c: sorted(m) for c, m in missing.items() if m} == {}


def undocumented_build(path: Path) -> set[str]:
    """``undocumented`` for a ``virco build`` document: its ``checks`` are keyed by the checks'
    names (data: ``virco.build.CHECKS``), and each check's ``measured`` holds the numbers the
    manifest records of it, as ``manifest.json`` has them."""
    from virco.build import CHECKS

    doc = json.loads(path.read_text())
    checks = doc.pop("checks")
    assert set(checks) <= set(CHECKS), set(checks) - set(CHECKS)
    doc["checks"] = [{k: v for k, v in c.items() if k != "measured"} for c in checks.values()]
    plain_path = path.with_name(path.name + ".keys.json")
    plain_path.write_text(json.dumps(doc))
    return undocumented(plain_path, "build")


def test_a_missing_key_is_found(tmp_path):
    """The check itself: a key the doc does not name is reported."""
    doc = {"virco": "0", "command": "sweep", "units": "SI", "trials": {"no_such_column": [1],
                                                                         "v0": [0.0]}}
    path = tmp_path / "probe.json"
    path.write_text(json.dumps(doc))
    assert undocumented(path, "sweep") == {"no_such_column"}


def test_a_missing_key_of_a_build_is_found(tmp_path):
    """The build's check: a check's own key the doc does not name is reported; the check names
    and the manifest's numbers are not keys to document."""
    doc = {"virco": "0", "command": "build", "units": "SI", "folder": "b", "result": "passed",
           "checks": {"certificate": {"status": "passed", "seconds": 1.0, "reason": None,
                                      "measured": {"worst_radius": 0.99}, "no_such_key": 1}}}
    path = tmp_path / "build.json"
    path.write_text(json.dumps(doc))
    assert undocumented_build(path) == {"no_such_key"}
    doc["checks"]["no_such_check"] = {}
    path.write_text(json.dumps(doc))
    with pytest.raises(AssertionError, match="no_such_check"):
        undocumented_build(path)
