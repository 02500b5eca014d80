"""`virco simulate --firmware DIR`: the firmware's own device and tuning; --device beside it is a
plant-mismatch study, and says so; --json holds the figures in SI units."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from virco.harness.world.camera import Camera
from virco.harness.runners.firmware import Firmware
from virco.harness.experiments.scenarios import load_unload_test

#: A firmware for another indenter than the default: its own plant and tuning.
OWN = {"K_m": -1.2e-3, "x_u": 2e-5, "w0": 120.0, "K_i": 1e5}


def virco(*args):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "SN7"
    words = [w for k, v in OWN.items() for w in ("--set", f"{k}={v}")]
    r = virco("generate", *words, "--out", out)
    assert r.returncode == 0, r.stderr
    return out


def _python_rms(folder, device):
    res = load_unload_test(Firmware(folder), device, "elastic", 0.02, Camera(noise_rms=0.0))
    return res.figures["rms_error"]


@pytest.mark.slow
def test_simulates_the_firmwares_own_device(folder, tmp_path, default_device):
    out = tmp_path / "r.json"
    r = virco("simulate", "--firmware", folder, "--stiffness", "0.02", "--noise", "0",
              "--json", out)
    assert r.returncode == 0, r.stderr
    assert "w0 = 120.0 rad/s" in r.stdout.splitlines()[0]  # labelled with its own tuning
    assert "MISMATCH" not in r.stdout
    doc = json.loads(out.read_text())
    assert doc["units"] == "SI" and doc["command"] == "simulate"
    assert doc["setup"]["mismatch"] is False and doc["setup"]["differences"] == {}
    for key, value in OWN.items():
        section = {"K_m": "plant", "x_u": "plant", "w0": "observer", "K_i": "controller"}[key]
        assert doc["device"][section][key] == value
    (run,) = doc["runs"]
    # The same test in Python on a device built here, independently of design.json:
    own = default_device.with_overrides(**OWN)
    assert run["figures"]["rms_error"] == _python_rms(folder, own)
    # ... and not what the old behaviour (the default plant) gives.
    assert run["figures"]["rms_error"] != _python_rms(folder, default_device)


@pytest.mark.slow
def test_device_beside_firmware_is_a_plant_mismatch_study(folder, tmp_path, default_device):
    out = tmp_path / "m.json"
    r = virco("simulate", "--firmware", folder, "--device", default_device.source,
              "--stiffness", "0.02", "--noise", "0", "--json", out)
    assert r.returncode == 0, r.stderr
    banner = r.stdout.splitlines()[0]
    assert banner.startswith("PLANT-MISMATCH STUDY: firmware ") and "w0 = 120.0" in banner
    assert "plant.K_m = -0.000979 (firmware: -0.0012)" in banner
    assert "plant.x_u = 0.0 (firmware: 2e-05)" in banner
    doc = json.loads(out.read_text())
    s = doc["setup"]
    assert s["mismatch"] is True
    assert s["differences"] == {"plant.K_m": {"firmware": -1.2e-3, "plant": -9.79e-4},
                                "plant.x_u": {"firmware": 2e-5, "plant": 0.0}}
    # The tuning stays the firmware's; the plant is the default's.
    assert doc["device"]["observer"]["w0"] == 120.0 and doc["device"]["plant"]["K_m"] == -9.79e-4
    mixed = default_device.with_overrides(w0=120.0, K_i=1e5)
    assert doc["runs"][0]["figures"]["rms_error"] == _python_rms(folder, mixed)


@pytest.mark.slow
def test_set_on_a_plant_key_is_a_mismatch_and_tuning_cannot_change(folder):
    r = virco("simulate", "--firmware", folder, "--set", "K_m=-1.0e-3", "--stiffness", "0.02",
              "--noise", "0")
    assert r.returncode == 0 and "PLANT-MISMATCH STUDY" in r.stdout
    assert "simulated on the plant of --set K_m: plant.K_m = -0.001 (firmware: -0.0012)" \
        in r.stdout
    r = virco("simulate", "--firmware", folder, "--w0", "140")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--w0 140.0: the firmware in" in r.stderr and "observer.w0 = 120.0" in r.stderr
    r = virco("simulate", "--firmware", folder, "--w0", "120", "--stiffness", "0.02",
              "--noise", "0")  # the firmware's own w0 repeated: fine, no mismatch
    assert r.returncode == 0 and "MISMATCH" not in r.stdout
