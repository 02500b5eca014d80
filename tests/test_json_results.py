"""`--json FILE` of tune and sweep (simulate's: tests/test_simulate_firmware.py; identify's:
tests/test_examples.py): SI units, documented keys, numbers that agree with another path."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "results.md"


def virco(*args):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True)


def _documented(command: str) -> set[str]:
    """Top-level keys listed in docs/results.md under '## virco COMMAND'."""
    text = DOC.read_text(encoding="utf-8")
    section = text.split(f"## `virco {command}", 1)[1].split("\n## ", 1)[0]
    return set(re.findall(r"^\| `([a-z_0-9]+)` \|", section, re.M))


@pytest.mark.slow
def test_tune_json_rows_agree_with_generate(tmp_path):
    out = tmp_path / "tune.json"
    r = virco("tune", "--w0", "80,140", "--no-tracking", "--json", out)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["command"] == "tune" and doc["units"] == "SI"
    assert set(doc) - {"virco", "command", "units"} == _documented("tune")
    slow, table1 = doc["rows"]
    assert (slow["w0"], table1["w0"]) == (80.0, 140.0)
    # The refusal flag says what virco generate does with that w0.
    assert slow["refused"] and slow["worst_spectral_radius"] > slow["bound"]
    assert not table1["refused"] and table1["worst_spectral_radius"] <= table1["bound"]
    gen = virco("generate", "--w0", "80", "--out", tmp_path / "w80")
    assert gen.returncode == 2 and "spectral radius" in gen.stderr
    # SI: current noise per metre of camera noise, the printed table's mA per µm x 1e3.
    printed = next(line.split() for line in r.stdout.splitlines() if line.split()[:1] == ["140"])
    assert table1["current_noise_A_per_m"] == pytest.approx(float(printed[-5]) * 1e3, rel=1e-3)
    assert len(table1["observer_poles"]) == 4 and table1["tracking_rms"] is None


@pytest.mark.slow
def test_sweep_json_worst_trial_replays(tmp_path):
    out, one = tmp_path / "sweep.json", tmp_path / "one.json"
    r = virco("sweep", "--runs", "8", "--jobs", "1", "--seed", "3", "--json", out)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert set(doc) - {"virco", "command", "units"} == _documented("sweep")
    assert doc["runs"] == 8 and len(doc["results"]["max_error"]) == 8 and doc["lost"] == 0
    worst = doc["worst"]
    assert worst["max_error"] == max(doc["results"]["max_error"])
    assert doc["distribution"]["all"]["max_error"]["p100"] == worst["max_error"]
    assert worst["max_error"] < 1e-6  # metres: well under a micrometre
    # Replayed alone, through the single-trial path, the worst trial gives the same figures.
    r = virco("sweep", "--seed", "3", "--trial", worst["trial"], "--json", one)
    assert r.returncode == 0, r.stderr
    replay = json.loads(one.read_text())
    assert replay["first_trial"] == worst["trial"]
    assert replay["results"]["max_error"] == [worst["max_error"]]


@pytest.mark.slow
def test_simulate_and_identify_keys_are_documented(tmp_path):
    out = tmp_path / "s.json"
    r = virco("simulate", "--scenario", "free-response", "--noise", "0", "--json", out)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert set(doc) - {"virco", "command", "units"} == _documented("simulate")
    assert doc["setup"]["firmware_folder"] is None
    assert doc["runs"][0]["figures"]["divergence_rate"] > 0
    examples = Path(__file__).resolve().parents[1] / "examples"
    out = tmp_path / "i.json"
    r = virco("identify", "--free-response", examples / "SN0042_free.csv", "--mass", "8.1e-6",
              "--out", tmp_path / "SN.toml", "--json", out)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert set(doc) - {"virco", "command", "units"} == _documented("identify")
    assert "steps" not in doc["records"] and doc["identification"]["K_e"]["std"] == 0.0


@pytest.mark.slow
def test_json_path_is_checked_before_the_work(tmp_path):
    r = virco("sweep", "--runs", "100000", "--json", tmp_path / "missing" / "x.json")
    assert r.returncode == 2 and "--json" in r.stderr and "does not exist" in r.stderr
    r = virco("tune", "--w0", "140", "--json", tmp_path)
    assert r.returncode == 2 and "is a folder" in r.stderr
