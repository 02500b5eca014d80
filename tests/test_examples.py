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


def test_the_page_states_the_records_and_the_truth():
    """examples/README.md's figures of the indenter and its records are make_records.py's and
    the records' own."""
    import inspect
    import re

    import numpy as np

    from virco.harness.experiments.simulated_records import free_response_record, steps_record
    from virco.harness.world.camera import Camera

    text = " ".join((EXAMPLES / "README.md").read_text(encoding="utf-8").split())
    truth = _maker().TRUTH
    sentence = text.split("Its true plant is", 1)[1].split(";", 1)[0]
    stated = dict(re.findall(r"`(m|K_v|K_m|K_e|x_u) = ([-+0-9.e]+) ", sentence))
    assert {k: float(v) * (1e-6 if k == "x_u" else 1.0) for k, v in stated.items()} == \
        pytest.approx(truth, rel=1e-12)
    free = np.loadtxt(EXAMPLES / "SN0042_free.csv", delimiter=",", skiprows=1)
    steps = np.loadtxt(EXAMPLES / "SN0042_steps.csv", delimiter=",", skiprows=1)
    # make_records.py takes the records' defaults but for the currents.
    defaults = {name: p.default for name, p in inspect.signature(free_response_record)
                .parameters.items()} | {f"steps_{name}": p.default for name, p in
                                        inspect.signature(steps_record).parameters.items()}
    assert f"recorded until {defaults['edge'] * 1e3:g} mm away ({free[-1, 0]:.2f} s)" in text
    assert f"the controller recatching in between ({steps[-1, 0]:.1f} s)" in text
    assert f"held {defaults['offset'] * 1e6:g} µm from `x_u`" in text
    values, frames = np.unique(steps[:, 2], return_counts=True)
    held = values[frames >= defaults["steps_held"] / 1e-3]  # a step's current, frame after frame
    assert sorted(held) == [-max(held), max(held)]
    assert f"±{max(held):g} A held for {defaults['steps_held']:g} s each" in text
    camera = Camera(Ts=1e-3, quantum="pixel", seed=0)
    assert f"{camera.pixel * 1e6:g} µm pixels, {camera.noise_rms * 1e6:g} µm RMS noise" in text
