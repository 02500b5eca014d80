"""Text a user controls reaches generated C only escaped, and reads back exactly.

Hostile strings (a comment terminator followed by code, newlines and preprocessor lines, a
backslash at the end of a line, trigraphs, control characters, non-ASCII text, undecodable file
name bytes, 4 KB names) go in as the device file's folder and name, through the command line
printed in the banner, and as the serial number. The generated folder must compile clean with
the project's warning flags, its object must define exactly the ABI functions (``nm``), the
comment text must unescape to the original, and the compiler itself must read ``VIRCO_SERIAL``
back as the original bytes.
"""

from __future__ import annotations

import ctypes
import json
import os
import shlex
import re
import subprocess
import sys

import jinja2
import pytest
from hypothesis import given, settings, strategies as st

from virco import cli
from virco.codegen import c_text
from virco.codegen.c_text import (UnescapedUserText, UserText, comment, comment_lines,
                                  string_literal, uncomment, unstring)
from virco.codegen.generate import render
from virco.design.device import Device, load_device
from virco.harness.runners.firmware import HOST_FLAGS, WARNING_FLAGS
from virco.harness.runners.target import ABI

INJECTION = "p*/ int virco_injected; /*"
HOSTILE = [
    INJECTION,
    "a */ int virco_x = 1; /* b",
    "line one\n#define virco_step(c, x, r) 0\nline three",
    "ends with a backslash \\",
    "backslash\\\nnewline",
    "trigraph ??/\nspliced ??= ??( ??) ??' ??< ??! ??> ??-",
    "tab\tcr\rnul-free bell\x07 escape\x1b del\x7f",
    "Eizelle äöü – 卵子 🥚 ℃",
    "\\x41 is not an escape here, \\u0041 neither",
    "  leading and trailing blanks  ",
    "/*/ //",
    "\"quoted\" 'single'",
    "bad bytes \udcff\udcfe from a file name",
    "",
]


def _comment_is_inert(text: str) -> None:
    assert all(0x20 <= ord(ch) < 0x7F for ch in text), text
    assert "*" not in text and "?" not in text
    assert not re.search(r"\\(?!x[0-9a-f]{2}|u[0-9a-f]{4}|U[0-9a-f]{8})", text), text
    assert text == text.strip()


@pytest.mark.parametrize("text", HOSTILE)
def test_comment_text_is_inert_and_reads_back(text):
    escaped = comment(text)
    _comment_is_inert(escaped)
    assert uncomment(escaped) == text
    pieces = comment_lines(text + text * 40, width=40)
    for piece in pieces:
        assert len(piece) <= 40
        _comment_is_inert(piece)
    assert uncomment("".join(pieces)) == text + text * 40


@pytest.mark.parametrize("text", HOSTILE)
def test_string_literal_is_inert_and_reads_back(text):
    lit = string_literal(text)
    body = lit[1:-1]
    assert all(0x20 <= ord(ch) < 0x7F for ch in lit)
    assert "??" not in lit
    # Every quote and backslash of the body is part of an escape: the literal does not end early.
    assert not re.search(r'(?<!\\)"', re.sub(r"\\(?:[0-7]{3}|[\"\\?])", "", body))
    assert unstring(lit) == text


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.characters(codec=None, exclude_categories=()), max_size=200))
def test_any_text_round_trips(text):
    _comment_is_inert(comment(text))
    assert uncomment(comment(text)) == text
    assert uncomment("".join(comment_lines(text, width=12))) == text
    assert unstring(string_literal(text)) == text


def test_a_template_cannot_print_user_text_unfiltered():
    env = jinja2.Environment(undefined=jinja2.StrictUndefined)
    c_text.install_filters(env)
    value = UserText(INJECTION)
    assert env.from_string("/* {{ v|c_comment }} */").render(v=value) == \
        "/* p\\x2a/ int virco_injected; /\\x2a */"
    for template in ("/* {{ v }} */", "/* {{ v ~ 'x' }} */", "/* {{ '%s'|format(v) }} */",
                     "/* {{ v|upper }} */"):
        with pytest.raises((UnescapedUserText, TypeError)):
            env.from_string(template).render(v=value)
    with pytest.raises(UnescapedUserText):
        str(value)
    # Its repr (what the pprint filter prints) is escaped too.
    assert INJECTION not in env.from_string("/* {{ v|pprint }} */").render(v=value)
    assert "*" not in repr(value)


# -- through the generator, into compiled C ---------------------------------------------------


def _banner_lines(header: str) -> tuple[str, str]:
    """(command, device name) as printed in a generated header's banner, unescaped."""
    lines = header.splitlines()
    k = next(i for i, t in enumerate(lines) if t.endswith("regenerate with")) + 1
    command = []
    while lines[k].startswith(" *   "):
        command.append(lines[k][len(" *   "):])
        k += 1
    k = next(i for i, t in enumerate(lines) if t.startswith(" * Device: "))
    name = [lines[k][len(" * Device: "):]]
    k += 1
    while lines[k].startswith(" *         "):
        name.append(lines[k][len(" *         "):])
        k += 1
    return uncomment("".join(command)), uncomment("".join(name))


def _compile_and_list_symbols(folder, tmp_path, probe: str | None = None):
    """Compile virco.c (and a probe source) with the project's warning flags: the defined
    external symbols of virco.c's object, and the probe's shared library if any."""
    obj = tmp_path / f"{folder.name}.o"
    flags = [f for f in HOST_FLAGS if f not in ("-shared", "-fPIC")]
    proc = subprocess.run(["cc", *flags, *WARNING_FLAGS, "-Wtrigraphs", "-Wcomment", "-c",
                           str(folder / "virco.c"), "-I", str(folder), "-o", str(obj)],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    nm = subprocess.run(["nm", "--defined-only", "-g", str(obj)], capture_output=True,
                        text=True, check=True).stdout
    symbols = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    lib = None
    if probe is not None:
        src = tmp_path / f"{folder.name}_probe.c"
        src.write_text(probe)
        lib = tmp_path / f"{folder.name}_probe.so"
        proc = subprocess.run(["cc", *HOST_FLAGS, *WARNING_FLAGS, "-I", str(folder), str(src),
                               "-o", str(lib)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    return symbols, lib


def _hostile_device_file(root, folder_part: str, stem: str, default_device):
    path = root.joinpath(*[p for p in folder_part.split("/") if p]) / f"{stem}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(default_device.to_toml(), encoding="utf-8")
    return path


STEMS = {
    "injection": (INJECTION, "dev"),
    "newline": ("ok", "a\n#define virco_x 1\nb"),
    "backslash": ("ends\\", "name\\"),
    "trigraph": ("x??/", "t??=??'??!??-"),
    "unicode": ("Eizelle äöü 卵子", "🥚_℃"),
    "undecodable": ("bytes \udcff\udcfe", "n\udcff"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(STEMS))
def test_hostile_device_paths_generate_inert_firmware(case, tmp_path, monkeypatch, capsys,
                                                      default_device):
    folder_part, stem = STEMS[case]
    monkeypatch.chdir(tmp_path)
    path = _hostile_device_file(tmp_path, folder_part, stem, default_device)
    given = os.path.relpath(path, tmp_path)
    out = tmp_path / "out"
    argv = ["generate", "--device", given, "--out", str(out)]
    if re.search("[\udc80-\udcff]", given):
        # Undecodable bytes: as a shell passes them (pytest's captured stdout cannot print them).
        proc = subprocess.run([sys.executable, "-m", "virco", *map(os.fsencode, argv)],
                              capture_output=True)
        assert proc.returncode == 0, proc.stderr
    else:
        assert cli.main(argv) == 0, capsys.readouterr().err
    header = (out / "virco.h").read_text(encoding="utf-8")
    command, name = _banner_lines(header)
    assert command == f"virco generate --device {shlex.quote(given)} --out DIR"
    assert name == stem
    assert "virco_injected" not in _preprocessed(out)
    symbols, _ = _compile_and_list_symbols(out, tmp_path)
    assert symbols == set(ABI)


def _preprocessed(folder) -> str:
    return subprocess.run(["cc", "-E", "-P", "-std=c99", "-I", str(folder),
                           str(folder / "virco.c")], capture_output=True, text=True,
                          check=True).stdout


@pytest.mark.slow
def test_4kb_names_and_a_hostile_serial_reach_c_escaped(tmp_path, default_device):
    """render() directly, past the device file's rules: a 4 KB name, a 4 KB command line and a
    serial no device file would accept. The header stays within C99's 4095-character lines,
    the object exports the ABI only, and the compiler reads VIRCO_SERIAL back byte for byte."""
    name = ("p*/ int virco_injected; /* ??/\n\\ äöü 卵 " * 200)[:4096]
    serial = "SN */ \"\\??/\n\t卵\udcff" + "x" * 4000
    command = f"virco generate --device {'d*/ ' * 1024}.toml --out DIR"
    device = Device(name=name, values={**default_device.values, "device.serial": serial})
    folder = render(device, command=command)
    out = tmp_path / "fw"
    out.mkdir()
    for fname, text in folder.files.items():
        (out / fname).write_text(text, encoding="utf-8")
    header = folder.files["virco.h"]
    assert max(len(line) for line in header.splitlines()) < 4095
    got_command, got_name = _banner_lines(header)
    assert (got_command, got_name) == (command, name)
    m = re.search(r"^#define VIRCO_SERIAL (\".*\")$", header, re.M)
    assert unstring(m.group(1)) == serial
    probe = ('#include "virco.h"\nconst char virco_serial_probe[] = VIRCO_SERIAL;\n'
             'const unsigned long virco_serial_bytes = sizeof(VIRCO_SERIAL) - 1u;\n')
    symbols, lib = _compile_and_list_symbols(out, tmp_path, probe)
    assert symbols == set(ABI)
    so = ctypes.CDLL(str(lib))
    n = ctypes.c_ulong.in_dll(so, "virco_serial_bytes").value
    data = ctypes.string_at(ctypes.addressof(ctypes.c_char.in_dll(so, "virco_serial_probe")), n)
    assert data == serial.encode("utf-8", "surrogatepass")


@pytest.mark.slow
def test_serial_rule_and_header_constant(tmp_path, default_device, capsys):
    """The device file's serial: refused with one line unless it follows the rule; when given,
    the header has it as VIRCO_SERIAL (and the banner names it); without it, neither."""
    for bad in ("SN 0042", "SN*/", "", "-SN", "x" * 33, "SN\n1", "卵"):
        path = tmp_path / "bad.toml"  # a JSON string is a TOML basic string
        path.write_text(f"[device]\nserial = {json.dumps(bad)}\n\n" + default_device.to_toml(),
                        encoding="utf-8")
        assert cli.main(["generate", "--device", str(path), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "device.serial" in err, err
        assert "1 to 32 characters" in err
        assert not (tmp_path / "o").exists()
    good = default_device.with_overrides(serial="SN-0042.b_7")
    assert load_device_roundtrip(good, tmp_path).serial == "SN-0042.b_7"
    header = render(good).files["virco.h"]
    assert '#define VIRCO_SERIAL "SN-0042.b_7"' in header
    assert " * Serial: SN-0042.b_7\n" in header
    plain = render(default_device).files["virco.h"]
    assert "VIRCO_SERIAL" not in plain and "Serial:" not in plain


def load_device_roundtrip(device, tmp_path):
    path = tmp_path / "SN.toml"
    path.write_text(device.to_toml(), encoding="utf-8")
    return load_device(path)


@pytest.mark.parametrize("ch, escaped", [("\x7f", "\\x7f"), ("\x80", "\\u0080"),
                                         ("\uffff", "\\uffff"), ("\U00010000", "\\U00010000")])
def test_each_escape_is_used_up_to_its_limit_and_no_further(ch, escaped):
    """The module's escapes: \\xHH below 0x80 only, \\uHHHH up to U+FFFF, \\UHHHHHHHH above; at
    each boundary the escape its rule names (a \\x80 would not be one byte below 0x80)."""
    assert comment(ch) == escaped and uncomment(escaped) == ch


def test_comment_lines_fill_to_the_width_less_the_blanks_room_and_refuse_a_narrow_one():
    """Pieces are cut when the next token would pass width - 6 (room for a blank escaped at
    each end): plain text fills them to exactly that, at the default width of 96 too; a width
    of 10 (the longest escape) is accepted, 9 refused."""
    text = "a" * 1000
    assert {len(p) for p in comment_lines(text)[:-1]} == {96 - 6}
    assert {len(p) for p in comment_lines(text, width=40)[:-1]} == {40 - 6}
    assert "".join(comment_lines(text, width=10)) == text
    with pytest.raises(ValueError, match="at least 10"):
        comment_lines(text, width=9)


def test_plain_ascii_stays_plain_in_a_string_literal_and_a_malformed_one_is_refused():
    assert string_literal("SN-0042 ok") == '"SN-0042 ok"'
    for bad in ('', '"', 'x"', '"x', "x"):
        with pytest.raises(ValueError, match="not a C string literal"):
            unstring(bad)


def test_user_text_equals_only_user_text_of_the_same_text():
    assert UserText("a") == UserText("a")
    assert UserText("a") != UserText("b") and UserText("a") != "a"
