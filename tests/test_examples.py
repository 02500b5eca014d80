"""examples/: the records are what make_records.py writes, and identify -> generate works on
them, each identified value within its 95 % interval of the simulated indenter's truth."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _maker():
    spec = importlib.util.spec_from_file_location("make_records", EXAMPLES / "make_records.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def virco(*args):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True)


def test_records_are_reproducible(tmp_path):
    _maker().main(tmp_path)
    for name in ("SN0042_free.csv", "SN0042_steps.csv"):
        assert (tmp_path / name).read_bytes() == (EXAMPLES / name).read_bytes(), (
            f"examples/{name} is stale: refresh with python examples/make_records.py")
        assert (EXAMPLES / name).stat().st_size < 100_000  # small enough to ship


@pytest.mark.slow
def test_walkthrough_identify_then_generate(tmp_path):
    truth = _maker().TRUTH
    device, report = tmp_path / "SN0042.toml", tmp_path / "SN0042.json"
    r = virco("identify", "--free-response", EXAMPLES / "SN0042_free.csv", "--mass", truth["m"],
              "--steps", EXAMPLES / "SN0042_steps.csv", "--out", device, "--json", report)
    assert r.returncode == 0, r.stderr
    doc = json.loads(report.read_text())
    assert doc["command"] == "identify" and doc["units"] == "SI"
    ident = doc["identification"]
    for key in ("K_v", "K_m", "K_e", "x_u"):
        lo, hi = ident[key]["ci95"]
        assert lo <= truth[key] <= hi, (key, truth[key], lo, hi)
        assert doc["device"]["plant"][key] == ident[key]["value"]
    assert doc["records"]["free response"]["frames"] == 358
    assert ident["warnings"] == []
    out = tmp_path / "fw"
    r = virco("generate", "--device", device, "--out", out)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "design.json").read_text())["hold"]["passed"] is True
