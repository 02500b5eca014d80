"""The ``virco`` command line, run as a user runs it (a subprocess of the installed package)."""

from __future__ import annotations

import filecmp
import json
import subprocess
import sys

import pytest


def virco(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd)


def same_folder(a, b) -> bool:
    cmp = filecmp.dircmp(a, b)
    names = sorted(p.name for p in a.iterdir())
    return not cmp.left_only and not cmp.right_only and \
        filecmp.cmpfiles(a, b, names, shallow=False)[0] == names


@pytest.mark.slow
def test_generate_twice_gives_byte_identical_folders(tmp_path):
    for name in ("a", "b"):
        r = virco("generate", "--w0", "100", "--out", tmp_path / name)
        assert r.returncode == 0, r.stderr
    assert same_folder(tmp_path / "a", tmp_path / "b")
    r = virco("generate", "--out", tmp_path / "default")
    assert r.returncode == 0
    assert not same_folder(tmp_path / "a", tmp_path / "default")
    doc = json.loads((tmp_path / "a" / "design.json").read_text())
    assert doc["device"]["observer"]["w0"] == 100.0
    assert doc["derived"]["L"] == [400.0, 60000.0, 4000000.0, 100000000.0]
    assert "virco generate --w0 100.0 --out DIR" in (
        tmp_path / "a" / "virco.h").read_text()


@pytest.mark.slow
def test_generated_retune_builds_and_tracks(tmp_path):
    out = tmp_path / "w0_100"
    assert virco("generate", "--w0", "100", "--out", out).returncode == 0
    r = virco("simulate", "--firmware", out, "--w0", "100", "--noise", "0")
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.splitlines()[2:]]
    assert [float(row[0]) for row in rows] == [0.006, 0.02, 0.05]
    assert all(float(row[1]) <= 0.5 and row[-1] == "no" for row in rows), r.stdout


BAD_FILES = {
    "unknown key": ("[plant]\nmass = 1.0\n", "unknown key plant.mass"),
    "missing key": ("[plant]\nm = 8e-6\n", "missing required key plant.K_v"),
    "negative mass": (None, "plant.m = -8e-06 [kg] breaks the rule: must be finite and > 0"),
    "not toml": ("[plant\n", "not valid TOML"),
    "nan": (None, "observer.w0 = nan [rad/s] breaks the rule: must be finite and > 0"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", BAD_FILES, ids=list(BAD_FILES))
def test_bad_device_files_fail_cleanly(tmp_path, case):
    from virco.design.device import default_device_path
    text, needle = BAD_FILES[case]
    if text is None:
        text = default_device_path().read_text()
        text = text.replace("m = 8.0e-6", "m = -8.0e-6") if case == "negative mass" else \
            text.replace("w0 = 140.0", "w0 = nan")
    path = tmp_path / "dev.toml"
    path.write_text(text)
    out = tmp_path / "out"
    r = virco("generate", "--device", path, "--out", out)
    assert r.returncode == 2
    assert needle in r.stderr and str(path) in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("args,needle", [
    (["--w0", "-3"], "observer.w0 = -3.0 [rad/s] breaks the rule"),
    (["--set", "K_i=-1"], "controller.K_i = -1.0 [A/(m*s)] breaks the rule: must be finite "
                          "and >= 0"),
    (["--set", "Ts"], "expected KEY=VALUE"),
    (["--set", "w1=3"], "unknown parameter 'w1'"),
    (["--set", "method=rk4"], "sampling.method = 'rk4'"),
    (["--real", "half"], "invalid choice: 'half'"),
])
def test_bad_options_fail_cleanly(tmp_path, args, needle):
    out = tmp_path / "out"
    r = virco("generate", *args, "--out", out)
    assert r.returncode == 2 and needle in r.stderr, r.stderr
    assert not out.exists()


@pytest.mark.slow
def test_generate_keeps_a_file_the_user_put_into_its_folder(tmp_path):
    out = tmp_path / "o"
    assert virco("generate", "--out", out).returncode == 0
    assert virco("generate", "--w0", "100", "--out", out).returncode == 0  # virco's: replaced
    (out / "notes.txt").write_text("the user's")
    r = virco("generate", "--out", out)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert f"--out {out}: refusing to replace it: notes.txt was not written by virco" in r.stderr
    assert (out / "notes.txt").read_text() == "the user's"
    assert json.loads((out / "design.json").read_text())["device"]["observer"]["w0"] == 100.0


@pytest.mark.slow
def test_generate_refuses_to_replace_a_foreign_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("precious")
    r = virco("generate", "--out", tmp_path)
    assert r.returncode == 2 and "refusing to replace" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


@pytest.mark.slow
def test_simulate_reports_figures_for_each_stiffness():
    r = virco("simulate", "--stiffness", "0.01", "--stiffness", "0.04", "--seed", "2")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "camera noise 0.05 µm RMS" in lines[0]
    rows = [line.split() for line in lines[2:]]
    assert [float(row[0]) for row in rows] == [0.01, 0.04]
    for row in rows:
        rms, peak, noise = float(row[1]), float(row[3]), float(row[4])
        assert 0 < rms <= 0.5 and 0 < peak <= 2.0 and 5 < noise < 20
