"""The device file virco identify writes: every key below its whole meaning, and the
identification recorded so that a build of the file checks it against the certificate's box."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from virco.cli import main
from virco.design.device import SCHEMA, load_device
from virco.design.device_file import IDENTIFIED, device_toml, recorded_identification
from virco.design.identification import identify_files

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def identified():
    ident, device, text, records = identify_files(
        EXAMPLES / "SN0042_free.csv", 8.1e-6, EXAMPLES / "SN0042_steps.csv", name="SN0042")
    return ident, text


def _comment_above(lines: list[str], key: str) -> str:
    i = next(n for n, line in enumerate(lines) if line.startswith(f"{key} = "))
    words = []
    while i > 0 and lines[i - 1].startswith("# "):
        i -= 1
        words.insert(0, lines[i][2:])
    return " ".join(words)


def test_every_key_is_below_its_whole_meaning_and_unit(identified, default_device):
    lines = device_toml(default_device.with_overrides(serial="SN1")).splitlines()
    for f in SCHEMA:
        assert _comment_above(lines, f.key) == f"{f.meaning} [{f.unit}]", f.name
        assert all(len(line) <= 100 for line in lines)


def test_the_frozen_camera_keys_each_say_what_they_set():
    meanings = [f.meaning for f in SCHEMA if f.key.startswith("freeze_")]
    assert len(meanings) >= 6 and len(set(meanings)) == len(meanings)
    # Each says its own thing before any colon (where a short comment would be cut).
    assert len({m.split(":")[0] for m in meanings}) == len(meanings)


def test_the_file_loads_back_to_the_same_values(identified, tmp_path):
    ident, text = identified
    path = tmp_path / "SN0042.toml"
    path.write_text(text)
    device = load_device(path)
    for e in ident.estimates:
        assert device.values[f"plant.{e.name}"] == e.value
    assert tomllib.loads(text)["plant"]["K_e"] == ident.K_e.value


def test_the_identification_is_read_back_exactly(identified, tmp_path):
    ident, text = identified
    path = tmp_path / "SN0042.toml"
    path.write_text(text)
    got = recorded_identification(text, load_device(path))
    assert got is not None
    for want, e in zip(ident.estimates, got.estimates, strict=True):
        assert (e.name, e.value, e.std, e.half_width, e.unit, e.source) == \
            (want.name, want.value, want.std, want.half_width, want.unit, want.source)
        assert e.relative == want.relative
    # A file that records none: a device file of the user's own.
    assert recorded_identification(path.read_text().replace(IDENTIFIED, "# was "),
                                   load_device(path)) is None


def test_a_plant_value_changed_after_identification_is_refused(identified, tmp_path, capsys):
    ident, text = identified
    value = repr(ident.K_e.value)
    path = tmp_path / "SN0042.toml"
    path.write_text(text.replace(f"K_e = {value}\n", "K_e = 3.7e-07\n")
                    + '\n[device]\nserial = "SN0042"\n')
    with pytest.raises(ValueError, match="plant.K_e = 3.7e-07"):
        recorded_identification(path.read_text(), load_device(path))
    out = tmp_path / "build"
    assert main(["build", "--device", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plant.K_e = 3.7e-07" in err and str(path) in err
    assert not out.exists()


def test_the_header_says_where_the_values_came_from(identified):
    ident, text = identified
    head = text.split("\n\n", 1)[0]
    assert "SN0042_free.csv (sha256 " in head and "SN0042_steps.csv (sha256 " in head
    assert sum(line.startswith(IDENTIFIED) for line in head.splitlines()) == 5
