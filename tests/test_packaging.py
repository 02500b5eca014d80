"""The factory flow works from a wheel: everything ``virco build`` needs is package data.

A wheel is built from this checkout (``pip wheel``) and unpacked; a child interpreter imports
virco from the unpacked wheel alone (the checkout is neither on its path nor its working
folder) and finds the PIL driver, the linker script, the MISRA configuration and the
hand-written baseline there, then links a PIL image with them. The wheel holds exactly the
files the build's source fingerprint covers, so a build from the wheel and one from the
checkout record the same ``source_sha256``. (.ci/run also installs the wheel into a fresh
virtual environment and runs ``virco build`` and ``virco verify`` outside the checkout.)
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import build_wheel, require_tool
from virco import build as vbuild
from virco.harness.runners import misra

ROOT = Path(__file__).resolve().parent.parent
NEEDED = ("virco/firmware_c/pil/startup.c", "virco/firmware_c/pil/pil_main.c",
          "virco/firmware_c/pil/mps2_an386.ld", "virco/firmware_c/misra/deviations.md",
          "virco/firmware_c/misra/suppressions.txt", "virco/firmware_c/hand/virco_hand.c",
          "virco/firmware_c/coverage/justifications.md",
          "virco/codegen/templates/_banner.j2", "virco/codegen/templates/virco.h.j2",
          "virco/codegen/templates/virco.c.j2", "virco/harness/runners/c/virco_harness.c",
          "virco/design/devices/eggsense_table1.toml")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    path = build_wheel(out)
    unpacked = out / "site"
    with zipfile.ZipFile(path) as z:
        z.extractall(unpacked)
        names = {n for n in z.namelist() if ".dist-info/" not in n}
    return path, unpacked, names


@pytest.mark.slow
def test_the_wheel_holds_what_the_build_needs_and_only_the_package(wheel):
    _, _, names = wheel
    missing = [n for n in NEEDED if n not in names]
    assert not missing, missing
    assert all(n.startswith("virco/") for n in names), sorted(n for n in names
                                                             if not n.startswith("virco/"))
    # The checkout's golden folders, tests and benchmarks are not installed.
    assert not [n for n in names if "eggsense_table1/" in n or "eggsense_table1_float/" in n]
    # The build's source fingerprint covers exactly the installed files.
    assert set(vbuild._source_files()) == names


_CHILD = r"""
import json, sys
from pathlib import Path
import virco
from virco.harness.runners import pil, hand, misra
from virco.codegen.config import CoreConfig, FirmwareConfig
from virco.codegen.generate import generate
from virco.design.device import default_device_path, load_device
from virco.build import toolchain_info
out = {"virco": virco.__file__, "pil": str(pil.PIL_DIR), "hand": str(hand.HAND_C),
       "misra": str(misra.MISRA_DIR), "deviations": len(misra.deviations()),
       "source_sha256": toolchain_info()["git"]["source_sha256"]}
if sys.argv[1] == "link":
    fw = generate(load_device(default_device_path()), Path("fw"),
                  FirmwareConfig(CoreConfig("float")))
    out["elf"] = str(pil.build_image(Path("fw"), Path("pil")))
print(json.dumps(out))
"""


def _child(unpacked: Path, cwd: Path, mode: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(unpacked))
    proc = subprocess.run([sys.executable, "-c", _CHILD, mode], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.slow
def test_the_unpacked_wheel_finds_its_files_in_itself(wheel, tmp_path):
    _, unpacked, _ = wheel
    got = _child(unpacked, tmp_path, "find")
    for key in ("virco", "pil", "hand", "misra"):
        assert Path(got[key]).resolve().is_relative_to(unpacked.resolve()), (key, got[key])
        assert not Path(got[key]).resolve().is_relative_to(ROOT), (key, got[key])
    assert got["deviations"] == len(misra.deviations()) > 0
    # Same files, same fingerprint: a wheel build is traceable to the checkout's sources.
    assert got["source_sha256"] == vbuild.toolchain_info()["git"]["source_sha256"]


@pytest.mark.slow
def test_the_pil_image_links_from_the_wheel(wheel, tmp_path):
    """What failed before: `pip install .`, then the PIL step outside the checkout."""
    require_tool("arm-none-eabi-gcc")
    _, unpacked, _ = wheel
    got = _child(unpacked, tmp_path, "link")
    elf = tmp_path / got["elf"]  # relative to the child's working folder
    assert elf.is_file() and elf.stat().st_size > 0


def test_ci_runs_the_factory_flow_on_the_wheel_alone():
    """.ci/run's factory flow takes nothing from the checkout: the device is the wheel's own
    bundled one, and every command is the virtual environment's virco."""
    text = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    flow = text.split('mkdir "$work/factory"\n(\n', 1)[1].split("\n)\n", 1)[0]
    lines = [line.strip() for line in flow.splitlines()
             if line.strip() and not line.strip().startswith("#")]
    assert not re.search(r"\$checkout|\$\(pwd\)|\b(design|firmware_c|examples)/", flow), flow
    assert any('bin/virco" device export eggsense_table1 ' in line for line in lines)
    for line in lines:
        if line.startswith("echo "):
            continue
        assert "virco " not in line or '"$work/venv/bin/virco" ' in line, line
