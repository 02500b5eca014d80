"""Code generation: exact literals, determinism, headers, strict templates, no partial output."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess

import jinja2
import numpy as np
import pytest

from virco.codegen import generate as gen
from virco.codegen.config import CoreConfig, FirmwareConfig
from virco.codegen.numbers import c_literal
from virco.harness.runners.firmware import HOST_FLAGS, WARNING_FLAGS, build_shared

FLOAT = FirmwareConfig(CoreConfig("float"))


LITERAL_VALUES = [1.2e-7, -9.79e-4, 140.0, 2.0, 3.8416e8, 1 / 3, 5e-324, 1.7976931348623157e308,
                  0.0, -0.0, 1e22, 1.4e-45]


def test_literals_round_trip_through_the_c_compiler(tmp_path):
    """The compiler's own reading of each literal, printed exactly with %a, is the value."""
    lines = ["#include <stdio.h>", "int main(void) {"]
    for v in LITERAL_VALUES:
        lines.append(f'    printf("%a\\n", {c_literal(v, "double")});')
        if abs(v) < 3.4e38:  # representable in float
            lines.append(f'    printf("%a\\n", (double){c_literal(v, "float")});')
    lines += ["    return 0;", "}"]
    src = tmp_path / "lit.c"
    src.write_text("\n".join(lines) + "\n")
    exe = tmp_path / "lit"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Werror", "-Wdouble-promotion",
                    "-Wfloat-conversion", str(src), "-o", str(exe)], check=True)
    printed = iter(subprocess.run([str(exe)], capture_output=True, text=True,
                                  check=True).stdout.split())
    for v in LITERAL_VALUES:
        assert float.fromhex(next(printed)) == v and str(v)[0] == repr(v)[0]
        if abs(v) < 3.4e38:
            assert float.fromhex(next(printed)) == float(np.float32(v)), v
    assert c_literal(1.2e-7, "double") == "1.2e-07"  # %f would have printed 0.000000
    with pytest.raises(ValueError, match="outside the range of float"):
        c_literal(1e39, "float")


def test_float_literals_use_nine_significant_digits():
    text = c_literal(1 / 3, "float")
    assert text.endswith("f") and len(text.rstrip("f").replace("0.", "", 1)) == 9
    assert c_literal(2.0, "float") == "2.0f" and c_literal(2.0, "double") == "2.0"
    with pytest.raises(ValueError, match="non-finite"):
        c_literal(float("nan"), "double")


@pytest.mark.slow
def test_render_is_deterministic_and_has_no_timestamp(default_device):
    a = gen.render(default_device)
    b = gen.render(default_device)
    assert a.files == b.files
    for name, text in a.files.items():
        assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", text), name


@pytest.mark.slow
def test_headers_name_device_parameters_version_and_design_hash(default_device):
    folder = gen.render(default_device.with_overrides(w0=100.0),
                        command="virco generate --w0 100.0 --out DIR")
    sha = hashlib.sha256(folder.files["design.json"].encode()).hexdigest()
    for name in ("virco.h", "virco.c"):
        text = folder.files[name]
        assert f"design.json SHA-256: {sha}" in text
        assert "Device: eggsense_table1" in text
        assert "virco 0.1.0" in text and "CasADi 3.8.2" in text
        assert f"from the template\n * {name}.j2" in text
        assert "w0       = 100.0" in text and "K_m      = -0.000979" in text
        assert "virco generate --w0 100.0 --out DIR" in text


@pytest.mark.slow
def test_design_json_holds_device_values_under_their_keys(default_device):
    folder = gen.render(default_device)
    doc = folder.design_json
    assert doc["device"]["plant"] == {"m": 8e-6, "K_v": 7.32e-5, "K_m": -9.79e-4,
                                      "K_e": 3.73e-7, "x_u": 0.0}
    assert doc["device"]["observer"]["w0"] == 140.0
    assert doc["device"]["controller"] == {"K_i": 7e4, "i_max": 2.0}
    assert doc["real"] == "double"
    derived = doc["derived"]
    assert derived["Kff"] == 5e-3 / 3.73e-7
    np.testing.assert_array_equal(derived["Ad"], folder.design.Ad)
    np.testing.assert_array_equal(derived["L"], folder.design.L)
    assert len(derived["poles"]["observer_discrete"]) == 4
    table = {c["name"]: c["value"] for c in doc["parameter_table"]}
    assert table["i_max"] == 2.0 and table["Ts"] == 1e-3


@pytest.mark.slow
def test_parameter_table_in_c_equals_the_design_to_the_bit(default_device, tmp_path):
    """Every constant printed in virco.c reads back to the exact design value."""
    for config in (FirmwareConfig(), FLOAT):
        folder = gen.render(default_device, config)
        table = folder.files["virco.c"].split("virco_p[", 1)[1].split("};", 1)[0]
        literals = re.findall(r"^    (\S+?),? /\* \[(\d+)\] (\w+):", table, flags=re.M)
        ints = folder.files["virco.c"].split("virco_ip[", 1)[1].split("};", 1)[0]
        assert re.findall(r"^    (-?\d+),? /\* \[\d+\] (\w+):", ints, flags=re.M) == [
            (str(c.value), c.name) for c in folder.law.int_constants]
        assert len(literals) == len(folder.law.constants)
        for (lit, _index, name), const in zip(literals, folder.law.constants):
            assert name == const.name
            if config.real == "float":
                # C rounds the 9-digit decimal to binary32 once, as np.float32 does.
                assert lit.endswith("f")
                assert np.float32(lit[:-1]) == np.float32(const.value)
            else:
                assert float(lit) == const.value


@pytest.mark.slow
@pytest.mark.parametrize("config", [FirmwareConfig(), FLOAT], ids=["double", "float"])
def test_generated_code_builds_clean(default_device, tmp_path, config):
    folder = gen.generate(default_device, tmp_path / "fw", config)
    flags = HOST_FLAGS + WARNING_FLAGS
    if config.real == "float":
        flags += ("-Wdouble-promotion", "-Wfloat-conversion")
    lib = build_shared(tmp_path / "fw", extra_sources=(), flags=flags)
    nm = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True,
                        text=True, check=True).stdout
    exported = [line.split()[-1] for line in nm.splitlines() if line.split()[1] in "TDRB"]
    assert exported and all(s.startswith("virco_") for s in exported), exported
    assert "math.h" not in folder.files["virco.c"]
    assert not re.search(r"\b(fmin|fmax|fabs|sqrt)\s*\(", folder.files["virco.c"])


@pytest.mark.slow
def test_no_mutable_globals_or_dynamic_memory(default_device, tmp_path):
    gen.generate(default_device, tmp_path / "fw")
    obj = tmp_path / "virco.o"
    subprocess.run(["cc", "-std=c99", "-O2", "-c", str(tmp_path / "fw" / "virco.c"), "-o",
                    str(obj)], check=True)
    nm = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
    kinds = {line.split()[-2] for line in nm.splitlines() if len(line.split()) >= 2}
    assert not kinds & {"D", "d", "B", "b", "C"}, nm  # writable data: none
    assert " U " not in nm, "the generated object references no external symbol (no malloc, libm)"


def test_strict_templates_reject_undefined_variables():
    env = gen._environment()
    with pytest.raises(jinja2.UndefinedError):
        env.from_string("{{ not_defined }}").render()


@pytest.mark.slow
def test_generate_writes_nothing_when_it_fails(default_device, tmp_path, monkeypatch):
    out = tmp_path / "fw"

    def broken(*args, **kwargs):
        raise RuntimeError("core failed")

    monkeypatch.setattr(gen, "generate_core", broken)
    with pytest.raises(RuntimeError):
        gen.generate(default_device, out)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_write_folder_replaces_only_virco_output(default_device, tmp_path):
    from virco.outputs import RECORD, OutputError

    folder = gen.render(default_device)
    out = tmp_path / "fw"
    gen.write_folder(folder, out)
    assert sorted(p.name for p in out.iterdir()) == [RECORD, "design.json", "virco.c", "virco.h"]
    gen.write_folder(gen.render(default_device.with_overrides(w0=100.0)), out)  # virco's: replaced
    assert json.loads((out / "design.json").read_text())["device"]["observer"]["w0"] == 100.0
    (out / "stale.c").write_text("int stale;\n")  # the user's file in virco's folder: kept
    with pytest.raises(OutputError, match="stale.c was not written by virco"):
        gen.write_folder(folder, out)
    assert (out / "stale.c").read_text() == "int stale;\n"
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match="refusing to replace it: notes.txt"):
        gen.write_folder(folder, other)
    assert (other / "notes.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw", "other"]


@pytest.mark.slow
def test_retuning_changes_gains_and_table(default_device):
    a = gen.render(default_device).design_json
    b = gen.render(default_device.with_overrides(w0=100.0)).design_json
    assert b["derived"]["L"] == [400.0, 60000.0, 4000000.0, 100000000.0]
    assert a["derived"]["L"] != b["derived"]["L"]
    assert json.dumps(a["derived"]["Ad"]) != json.dumps(b["derived"]["Ad"])
