"""examples/README.md's walk-through, line by line as it stands, in a folder outside the
checkout holding only the two records, with virco installed from its wheel alone (no extras)
into a fresh virtual environment.

The environment sees the interpreter's installed packages (``--system-site-packages``: the
dependencies, not downloaded again) and gets the wheel with ``--no-deps``; that the wheel needs
no extra is read from its own metadata. The checkout is neither the working folder nor on the
path: the test asserts that the virco which runs is the wheel's.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import build_wheel, require_tool

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
RECORDS = ("SN0042_free.csv", "SN0042_steps.csv")


def commands(readme: Path) -> list[str]:
    """The command lines of the page's sh blocks: continuations joined, comments dropped."""
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", readme.read_text(encoding="utf-8"), re.S):
        text = block.replace("\\\n", " ")
        lines += [line.strip() for line in text.splitlines()
                  if line.strip() and not line.strip().startswith("#")]
    return lines


def test_the_walkthrough_commands_are_read_as_written():
    lines = commands(EXAMPLES / "README.md")
    assert lines[0] == "mkdir -p devices"
    assert any(line.startswith("virco identify ") and "--serial SN0042" in line
               for line in lines)
    assert "virco build --device devices/SN0042.toml --out builds/SN0042" in lines
    assert not any("design/" in line or "examples/" in line for line in lines)


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    base = tmp_path_factory.mktemp("walkthrough")
    wheel = build_wheel(base)
    env_dir = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(env_dir)],
                   check=True, timeout=300)
    python = env_dir / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps",
                    "--disable-pip-version-check", str(wheel)], check=True, timeout=300)
    return wheel, env_dir


@pytest.mark.slow
def test_the_wheel_needs_no_extra_to_draw_the_report(venv):
    wheel, _ = venv
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        requires = [line for line in z.read(meta).decode().splitlines()
                    if line.startswith("Requires-Dist:")]
    core = [r for r in requires if "extra ==" not in r]
    assert any(r.split()[1].startswith("matplotlib") for r in core), requires


@pytest.mark.slow
def test_the_walkthrough_runs_verbatim_from_the_wheel(venv, tmp_path):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "cppcheck"):
        require_tool(tool)
    _, env_dir = venv
    work = tmp_path / "factory"
    work.mkdir()
    for name in RECORDS:
        shutil.copy(EXAMPLES / name, work / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env['PATH']}"
    where = subprocess.run([str(env_dir / "bin" / "python"), "-c",
                            "import virco; print(virco.__file__)"], capture_output=True,
                           text=True, cwd=work, env=env, check=True).stdout.strip()
    assert Path(where).is_relative_to(env_dir), where  # the wheel's, not the checkout's
    out = {}
    for line in commands(EXAMPLES / "README.md"):
        proc = subprocess.run(["bash", "-c", line], capture_output=True, text=True, cwd=work,
                              env=env, timeout=900)
        assert proc.returncode == 0, (line, proc.stdout[-2000:], proc.stderr[-2000:])
        out[line] = proc.stdout
    identify = next(text for line, text in out.items() if line.startswith("virco identify"))
    # The interval the page quotes is the one identify prints.
    quoted = re.search(r"`K_e = ([^`]+ ± [^`]+)`",
                       (EXAMPLES / "README.md").read_text(encoding="utf-8"))
    assert quoted and f"K_e  = {quoted.group(1)}" in identify, identify
    build_line = "virco build --device devices/SN0042.toml --out builds/SN0042"
    assert "identification_within_box" in out[build_line]
    assert re.search(r"PASSED  host_build \(\d+\.\d s\)", out[build_line])
    manifest = json.loads((work / "builds/SN0042/manifest.json").read_text())
    assert manifest["result"] == "passed"
    assert manifest["device"]["name"] == "SN0042" and manifest["device"]["serial"] == "SN0042"
    assert manifest["checks"]["identification_within_box"]["status"] == "passed"
    report = (work / "builds/SN0042/report/report.md").read_text()
    # Every check of a build ran: the identification's, the proof and camera_envelope included.
    from virco.build import CHECKS

    assert manifest["checks"]["proof"]["status"] == "passed"
    assert f"All {len(CHECKS)} checks ran and passed." in report and len(CHECKS) == 14
    assert (work / "builds/SN0042/report/load_unload.png").is_file()  # drawn: no extra needed
    # The one-shot build of the page's prose: the same device name, the same checks.
    one_shot = tmp_path / "one_shot"
    proc = subprocess.run(["virco", "build", "--free-response", "SN0042_free.csv", "--mass",
                           "8.1e-6", "--steps", "SN0042_steps.csv", "--serial", "SN0042",
                           "--out", str(one_shot)], capture_output=True, text=True, cwd=work,
                          env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    again = json.loads((one_shot / "manifest.json").read_text())
    assert again["device"]["name"] == "SN0042"
    assert set(again["checks"]) == set(manifest["checks"])
    assert (one_shot / "SN0042.toml").is_file()
