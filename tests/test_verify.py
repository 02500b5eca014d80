"""``virco verify``, ``virco keygen``, ``build --sign``: what a build folder proves, and what not.

Two real builds of one device (one signed, one not) are made once for the module. Each test
copies one and changes it the way a careless or a hostile hand would: a file's bytes, its
hash in the manifest, every hash everywhere (as a forger who knows the format does), the
verdict, the folder to flash, the mode bits, a name made to forge a log line. verify must name
what it can prove wrong, say in one line what it proved, and refuse an unsigned or foreign-signed
build when told to trust a key.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from virco import build as vbuild
from virco import cli
from virco.design.device import load_device
from virco.outputs import RECORD
from virco.signing import SIGNATURE, generate_key_pair, load_private_key, load_public_key
from virco.verification import escape, verify

from test_results_doc import undocumented

pytestmark = pytest.mark.slow


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    folder = tmp_path_factory.mktemp("keys")
    assert cli.main(["keygen", "--out", str(folder / "signer")]) == 0
    other = folder / "other"
    assert cli.main(["keygen", "--out", str(other)]) == 0
    return folder / "signer", folder / "signer.pub", other.with_name("other.pub")


@pytest.fixture(scope="module")
def builds(tmp_path_factory, default_device, keys):
    """(unsigned build, signed build) of one device, one stiffness in the closed-loop checks
    (the full set runs in tests/test_build.py; this module is about what verify sees)."""
    device = default_device.with_overrides(serial="SN0007")
    folder = tmp_path_factory.mktemp("verify")
    path = folder / "SN0007.toml"
    path.write_text(device.to_toml(), encoding="utf-8")
    text = path.read_text(encoding="utf-8")
    tools = all(shutil.which(t) for t in ("arm-none-eabi-gcc", "qemu-system-arm", "cppcheck"))
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(vbuild, "STIFFNESSES", (0.02,))
        for name, key in (("plain", None), ("signed", load_private_key(keys[0]))):
            out[name] = vbuild.build(load_device(path), text, path.name, folder / name,
                                     allow_skip=not tools, sign_key=key).out
    return out["plain"], out["signed"]


@pytest.fixture
def plain(builds, tmp_path):
    copy = tmp_path / "SN0007"
    shutil.copytree(builds[0], copy, symlinks=True)
    return copy


@pytest.fixture
def signed(builds, tmp_path):
    copy = tmp_path / "SN0007s"
    shutil.copytree(builds[1], copy, symlinks=True)
    return copy


def _allow(folder):
    return [] if json.loads((folder / "manifest.json").read_text())["result"] == "passed" else [
        "--allow-incomplete"]


def problems(folder, trust=None):
    return verify(folder, trust=load_public_key(trust) if trust else None).problems


def _record_of(folder: Path, sub: str) -> Path:
    return folder / sub / RECORD if sub else folder / RECORD


def reseal(folder: Path, manifest_edit=None, records: bool = True) -> None:
    """What a forger who knows the format does after changing files: every hash recomputed,
    in the manifest and (``records``) in every folder's record, so that only a cross-check of
    the contents can see the change."""
    m = json.loads((folder / "manifest.json").read_text())
    if manifest_edit is not None:
        manifest_edit(m)
    if records:
        for sub in ("double", "float"):
            rec = json.loads(_record_of(folder, sub).read_text())
            for name in rec["files"]:
                data = (folder / sub / name).read_bytes()
                rec["files"][name] = {"bytes": len(data), "sha256": sha(data)}
            _record_of(folder, sub).write_text(json.dumps(rec))
    for rel in m["files"]:
        m["files"][rel] = sha((folder / rel).read_bytes())
    text = json.dumps(m, indent=2, sort_keys=True)
    (folder / "manifest.json").write_text(text)
    if records:
        rec = json.loads(_record_of(folder, "").read_text())
        for name in rec["files"]:
            data = (folder / name).read_bytes()
            rec["files"][name] = {"bytes": len(data), "sha256": sha(data)}
        _record_of(folder, "").write_text(json.dumps(rec))


def test_a_build_as_written_verifies_and_says_what_was_proven(plain, capsys):
    assert problems(plain) == []
    assert cli.main(["verify", str(plain), *_allow(plain)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"OK {plain}: ") and "serial SN0007" in out[0]
    assert len(out) == 2 and out[1].startswith("proven: integrity")
    assert "not proven: authenticity (the build is not signed" in out[1]


def test_every_file_of_the_manifest_is_hashed(builds, tmp_path):
    """One bit of any file the manifest lists, double/virco.c among them, is named as modified
    with its hash (not only by a cross-check that would see it too)."""
    names = json.loads((builds[0] / "manifest.json").read_text())["files"]
    assert "double/virco.c" in names
    for rel in names:
        copy = tmp_path / rel.replace("/", "_")
        shutil.copytree(builds[0], copy, symlinks=True)
        p = copy / rel
        data = bytearray(p.read_bytes())
        data[len(data) // 2] ^= 0x01
        p.write_bytes(bytes(data))
        want = f"modified: {rel} (SHA-256 {sha(bytes(data))}, the manifest records {names[rel]})"
        assert want in problems(copy), rel


def test_a_source_changed_with_its_hash_in_the_manifest_is_caught_by_the_records(plain):
    p = plain / "float" / "virco.c"
    p.write_text(p.read_text().replace("virco_step(", "virco_step( ", 1))
    reseal(plain, records=False)
    found = problems(plain)
    assert not any(line.startswith("modified:") for line in found), found
    assert any(line.startswith("record: float/.virco-owned.json records SHA-256")
               and "for float/virco.c" in line for line in found), found
    assert any(line.startswith("record: .virco-owned.json records SHA-256")
               and "for manifest.json, not the manifest's own hash" in line for line in found)


def test_a_design_changed_with_every_hash_recomputed_is_caught_by_the_header_design_hash(plain):
    p = plain / "float" / "design.json"
    doc = json.loads(p.read_text())
    doc["derived"]["forged"] = 1.0
    p.write_text(json.dumps(doc, indent=2))
    reseal(plain)
    found = problems(plain)
    want = {f"design hash: float/{name} was generated from a design.json" for name in
            ("virco.c", "virco.h")}
    assert {line.split(" with SHA-256")[0] for line in found} == want, found


def test_the_double_sources_copied_into_float_are_caught_by_their_real_type(plain):
    for name in ("virco.c", "virco.h", "design.json"):
        shutil.copyfile(plain / "double" / name, plain / "float" / name)
    reseal(plain)
    found = problems(plain)
    assert found and all(line.startswith("real type: float/") for line in found), found
    assert "real type: float/virco.h has virco_real_t double, in the folder float/" in found
    assert "real type: float/design.json says real 'double', in the folder float/" in found


def _flip_to_passed(m):
    m["checks"]["pil"]["status"] = "skipped"
    m["checks"]["pil"]["reason"] = "qemu-system-arm not found on PATH"
    m["skipped"] = ["pil"]
    m["result"] = "passed"  # was "incomplete"


def _failed_but_passed(m):
    m["checks"]["misra"]["status"] = "failed"


def _flash_double(m):
    m["flash"] = "double"


def _dropped_check(m):
    del m["checks"]["sanitizers"]


def _skipped_not_recorded(m):
    m["checks"]["pil"]["status"] = "skipped"
    m["skipped"] = []
    m["result"] = "incomplete"


@pytest.mark.parametrize("edit, expected", [
    (_flip_to_passed, "result: 'passed', but checks were skipped: pil"),
    (_failed_but_passed, "checks: misra is recorded as failed"),
    (_flash_double, "flash: the manifest's flash is 'double', not 'float'"),
    (_dropped_check, "checks: the manifest records no check sanitizers"),
    (_skipped_not_recorded, "skipped: the manifest's skipped [] are not the checks recorded as "
                            "skipped ['pil']"),
])
def test_a_verdict_that_contradicts_the_checks_is_refused(plain, capsys, edit, expected):
    if json.loads((plain / "manifest.json").read_text())["result"] != "passed":
        pytest.skip("the build is incomplete here (a tool is missing)")
    reseal(plain, edit)
    found = problems(plain)
    assert any(line.startswith(expected) for line in found), found
    assert cli.main(["verify", str(plain), "--allow-incomplete"]) == 1
    err = capsys.readouterr().err
    assert expected in err and "do not flash" in err


def test_the_serial_is_checked_everywhere_a_build_writes_it(plain):
    for rel in ("float/design.json", "double/virco.c", "SN0007.toml", "report/report.md"):
        p = plain / rel
        p.write_text(p.read_text().replace("SN0007", "SN0008"))
    reseal(plain)
    found = problems(plain)
    for where in ("float/design.json device.serial", "double/virco.c (its Serial line)",
                  "SN0007.toml [device] serial", "report/report.md"):
        assert f"serial: {where} has 'SN0008', the manifest's device.serial is 'SN0007'" in \
            found, (where, found)


@pytest.mark.parametrize("bits, words", [(stat.S_IWOTH, "writable by others"),
                                         (stat.S_ISUID | stat.S_IXUSR, "setuid")])
def test_mode_bits_are_checked(plain, bits, words):
    p = plain / "float" / "virco.c"
    os.chmod(p, stat.S_IMODE(p.stat().st_mode) | bits)
    assert problems(plain) == [f"mode: float/virco.c is {words} "
                               f"({stat.S_IMODE(p.stat().st_mode):04o})"]
    os.chmod(plain / "report", 0o777)
    assert "mode: report is writable by others (0777)" in problems(plain)


@pytest.mark.parametrize("device", ["SN0007", 7, None, ["SN0007"]])
def test_a_manifest_whose_device_is_not_a_table_is_one_line_exit_2(plain, capsys, device):
    m = json.loads((plain / "manifest.json").read_text())
    m["device"] = device
    (plain / "manifest.json").write_text(json.dumps(m))
    assert cli.main(["verify", str(plain)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "manifest.json: not a virco build manifest: device must be a table" in err, err


def test_a_name_cannot_forge_a_line_of_the_log(plain):
    """A file whose name holds a newline and a forged verdict is named escaped, on one line."""
    forged = "x\nOK forged: 13 files match manifest.json"
    (plain / "float" / forged).write_text("int x;\n")
    r = subprocess.run([sys.executable, "-m", "virco", "verify", str(plain),
                        "--allow-incomplete"], capture_output=True, text=True)
    assert r.returncode == 1
    lines = (r.stdout + r.stderr).splitlines()
    assert not any(line.startswith("OK") for line in lines), lines
    assert f"virco verify: {plain}: extra: float/x\\nOK forged: 13 files match manifest.json " \
           f"(not in manifest.json)" in lines, lines
    assert escape("a\\b\x1b[2J\udce9") == "a\\\\b\\x1b[2J\\udce9"


def test_verify_writes_json(plain, tmp_path, capsys):
    out = tmp_path / "v.json"
    assert cli.main(["verify", str(plain), *_allow(plain), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    m = json.loads((plain / "manifest.json").read_text())
    assert doc["command"] == "verify" and doc["ok"] is True and doc["problems"] == []
    assert doc["manifest_sha256"] == sha((plain / "manifest.json").read_bytes())
    assert (doc["serial"], doc["files"], doc["flash"]) == ("SN0007", len(m["files"]), "float")
    assert doc["integrity"] is True and doc["authenticity"] is False
    assert doc["signed_by"] is None and doc["proven"] == capsys.readouterr().out.splitlines()[-1]
    assert undocumented(out, "verify") == set()  # docs/results.md names every key
    (plain / "float" / "virco.h").write_text("/* */\n")
    assert cli.main(["verify", str(plain), *_allow(plain), "--json", str(out)]) == 1
    doc = json.loads(out.read_text())
    assert doc["ok"] is False and doc["integrity"] is False
    assert any(p.startswith("modified: float/virco.h") for p in doc["problems"])


# -- signatures -------------------------------------------------------------------------------


def test_a_signed_build_is_the_unsigned_one_plus_its_signature(builds):
    plain, signed = builds
    a = {p.relative_to(plain).as_posix(): p.read_bytes() for p in plain.rglob("*")
         if p.is_file()}
    b = {p.relative_to(signed).as_posix(): p.read_bytes() for p in signed.rglob("*")
         if p.is_file()}
    assert set(b) - set(a) == {SIGNATURE}
    assert [k for k in a if a[k] != b[k]] == [RECORD]  # the record lists the signature too


def test_trust_accepts_the_signers_build_and_says_authenticity(signed, keys, capsys):
    assert cli.main(["verify", str(signed), *_allow(signed), "--trust", str(keys[1])]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert line.startswith("proven: integrity") and "and authenticity" in line
    fp = load_public_key(keys[1])
    from virco.signing import fingerprint
    assert fingerprint(fp) in line


def test_without_trust_a_signature_is_not_called_authenticity(signed, capsys):
    assert cli.main(["verify", str(signed), *_allow(signed)]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert "not proven: authenticity (signed by key SHA256:" in line and "--trust" in line


def test_trust_refuses_an_unsigned_build_and_another_signer(plain, signed, keys, capsys):
    assert cli.main(["verify", str(plain), *_allow(plain), "--trust", str(keys[1])]) == 1
    assert "signature: the build is not signed" in capsys.readouterr().err
    assert cli.main(["verify", str(signed), *_allow(signed), "--trust", str(keys[2])]) == 1
    err = capsys.readouterr().err
    assert "not by the trusted key" in err and "do not flash" in err


def test_a_signature_removed_from_a_signed_build_is_seen_without_trust(signed):
    (signed / SIGNATURE).unlink()
    assert problems(signed) == [f"record: .virco-owned.json lists {SIGNATURE}, which "
                                f"manifest.json does not"]


def test_trust_refuses_a_manifest_changed_after_signing(signed, keys):
    """A forger who recomputes every hash still cannot sign: the manifest's signature fails."""
    p = signed / "float" / "virco.c"
    p.write_text(p.read_text() + "/* patched */\n")
    reseal(signed)
    assert problems(signed) == []  # consistent, so integrity alone cannot tell
    assert problems(signed, trust=keys[1]) == [
        f"signature: the signature does not match manifest.json (key "
        f"{verify(signed).signed_by}); the build is not the trusted signer's"]


def test_keygen_writes_a_private_key_only_its_owner_reads_and_never_replaces_one(tmp_path,
                                                                               capsys):
    key = tmp_path / "k"
    old = os.umask(0)
    try:
        assert cli.main(["keygen", "--out", str(key)]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert key.read_bytes().startswith(b"-----BEGIN PRIVATE KEY-----")
    assert (tmp_path / "k.pub").read_bytes().startswith(b"-----BEGIN PUBLIC KEY-----")
    load_private_key(key)
    before = key.read_bytes()
    capsys.readouterr()
    assert cli.main(["keygen", "--out", str(key)]) == 2  # virco's own key: still never replaced
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "never replaces a key" in err
    assert key.read_bytes() == before
    (tmp_path / "mine.pub").write_text("the user's")
    assert cli.main(["keygen", "--out", str(tmp_path / "mine")]) == 2
    assert not (tmp_path / "mine").exists() and (tmp_path / "mine.pub").read_text() == "the user's"


@pytest.mark.parametrize("make, needle", [
    (lambda p: (p.write_bytes(generate_key_pair()[0]), os.chmod(p, 0o644)),
     "the private key may be read by others (mode 0644); chmod 600"),
    (lambda p: (p.write_bytes(generate_key_pair()[1]), os.chmod(p, 0o600)),
     "not a key virco can sign with"),
    (lambda p: None, "cannot read the key: No such file or directory"),
])
def test_build_sign_refuses_a_bad_key_before_any_work(tmp_path, default_device, capsys, make,
                                                      needle):
    key = tmp_path / "key"
    make(key)
    dev = tmp_path / "SN1.toml"
    dev.write_text(default_device.with_overrides(serial="SN1").to_toml())
    assert cli.main(["build", "--device", str(dev), "--out", str(tmp_path / "b"), "--sign",
                     str(key)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--sign {key}: {needle}" in err, err
    assert not (tmp_path / "b").exists()
