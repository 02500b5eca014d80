"""``virco verify``: what can be proven of a build folder before it is flashed, and what cannot.

:func:`verify` checks a folder written by ``virco build`` against its ``manifest.json``:

* **the files**: every file the manifest lists is there, a regular file, with its SHA-256; no
  other file, folder or link is there; no entry is setuid, setgid or writable by others;
* **the records**: the folder's own ``.virco-owned.json`` and those of ``double/`` and
  ``float/`` list exactly the manifest's files with the manifest's hashes (the top record also
  the manifest itself and, when signed, its signature);
* **the firmware**: the ``design.json SHA-256`` line of each ``virco.c`` and ``virco.h`` is the
  hash of the ``design.json`` beside it; each folder's real type (``typedef ... virco_real_t``,
  the ``Real type`` line, ``design.json``'s ``real``) is the folder's name; ``flash`` is
  ``float``;
* **the serial**: the manifest's ``device.serial`` is the one in both headers (``VIRCO_SERIAL``
  and the ``Serial:`` lines of both sources), in both ``design.json``, in the device file built
  and in the report;
* **the verdict**: ``result`` is ``passed`` only when every check of a build is recorded as
  passed and ``skipped`` is empty; ``incomplete`` only when ``skipped`` names exactly the checks
  recorded as skipped; a failed check is never in a written build.

All of this proves **integrity**: the folder is, consistently, what a build wrote. It cannot prove
who wrote it: anyone who can run virco, or rewrite every hash, can make a consistent folder.
**Authenticity** needs a signature: ``virco build --sign KEY`` signs the manifest (Ed25519,
:mod:`virco.signing`), and ``virco verify --trust KEY.pub`` refuses a build that is unsigned or
whose signature is not the trusted key's over these very manifest bytes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import stat
import tomllib
from pathlib import Path

from .build import CHECKS, INCOMPLETE, MANIFEST, PASSED
from .outputs import RECORD
from .signing import SIGNATURE, check_signature, fingerprint, read_signature

__all__ = ["Verification", "verify", "escape", "REALS", "FLASH"]

#: The firmware folders of a build, by real type; :data:`FLASH` is the one to flash.
REALS = ("double", "float")
FLASH = "float"
#: Checks a build records only for an identified device.
_OPTIONAL_CHECKS = ("identification_within_box",)
_STATUSES = ("passed", "failed", "skipped")
_HEX64 = re.compile(r"[0-9a-f]{64}")


def escape(text: str) -> str:
    """``text`` with every character but printable ASCII (and the backslash) escaped, so that a
    name cannot break or forge a line of a log: a newline reads ``\\n``, a byte that is not UTF-8
    ``\\udcNN``."""
    out = []
    for ch in str(text):
        if ch == "\\":
            out.append("\\\\")
        elif " " <= ch <= "~":
            out.append(ch)
        elif ch in "\n\r\t":
            out.append({"\n": "\\n", "\r": "\\r", "\t": "\\t"}[ch])
        else:
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else
                       f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}")
    return "".join(out)


@dataclasses.dataclass
class Verification:
    """What :func:`verify` found in a build folder.

    Attributes
    ----------
    manifest : dict
        The folder's manifest.
    manifest_sha256 : str
        SHA-256 of ``manifest.json`` itself (for the factory's log).
    problems : list of str
        One line per difference (names escaped, :func:`escape`). Empty when the folder is
        consistently what a build wrote.
    signed_by : str or None
        The fingerprint of the key the folder's signature names (None: not signed).
    authenticated : bool
        The signature was checked against the trusted key and holds.
    trusted : str or None
        The fingerprint of the key given to trust.
    """

    manifest: dict
    manifest_sha256: str
    problems: list[str]
    signed_by: str | None = None
    authenticated: bool = False
    trusted: str | None = None

    @property
    def result(self) -> str | None:
        return self.manifest.get("result")

    @property
    def serial(self):
        return self.manifest["device"].get("serial")

    def proven(self) -> str:
        """One line: what this verification proved, and what it did not."""
        if self.problems:
            return ("proven: nothing (the folder is not what its manifest says; do not flash "
                    "it)")
        integrity = ("integrity (every file, the folders' records, the headers' design hashes, "
                     "real types and serials agree with manifest.json)")
        if self.authenticated:
            return (f"proven: {integrity} and authenticity (manifest.json is signed by the "
                    f"trusted Ed25519 key {self.trusted})")
        if self.signed_by is not None:
            return (f"proven: {integrity}; not proven: authenticity (signed by key "
                    f"{self.signed_by}, not checked: give --trust KEY.pub)")
        return (f"proven: {integrity}; not proven: authenticity (the build is not signed: "
                f"virco build --sign KEY, then virco verify --trust KEY.pub)")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _manifest_rule(path: Path, key: str, rule: str, value) -> ValueError:
    shown = repr(value)
    if not isinstance(value, (str, int, float, bool, type(None))) or len(shown) > 40:
        shown = f"a {type(value).__name__}"
    return ValueError(f"{escape(str(path))}: not a virco build manifest: {key} must be {rule} "
                      f"(it is {escape(shown)})")


def _read_manifest(folder: Path) -> tuple[dict, bytes]:
    path = folder / MANIFEST
    if not folder.is_dir():
        raise ValueError(f"{escape(str(folder))}: not a folder (give the build folder, which "
                         f"holds {MANIFEST})")
    if path.is_symlink() or not path.is_file():
        raise ValueError(f"{escape(str(path))}: no {MANIFEST} (a regular file) here: not a "
                         f"virco build folder")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{escape(str(path))}: cannot read: {exc.strerror}") from None
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{escape(str(path))}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ValueError(f"{escape(str(path))}: not valid JSON (nested too deeply)") from None
    if not isinstance(doc, dict):
        raise _manifest_rule(path, "the document", "a JSON object", doc)
    files = doc.get("files")
    if not isinstance(files, dict) or not files or not all(
            isinstance(k, str) and isinstance(v, str) and _HEX64.fullmatch(v)
            for k, v in files.items()):
        raise ValueError(f"{escape(str(path))}: not a virco build manifest (no 'files' table "
                         f"of SHA-256 digests)")
    device = doc.get("device")
    if not isinstance(device, dict):
        raise _manifest_rule(path, "device", "a table (name, serial, file, copy, sha256)",
                             device)
    for key in ("serial", "copy", "sha256"):
        if not isinstance(device.get(key), str):
            raise _manifest_rule(path, f"device.{key}", "a string", device.get(key))
    if not isinstance(doc.get("result"), str):
        raise _manifest_rule(path, "result", f"'{PASSED}' or '{INCOMPLETE}'", doc.get("result"))
    skipped = doc.get("skipped")
    if not isinstance(skipped, list) or not all(isinstance(s, str) for s in skipped):
        raise _manifest_rule(path, "skipped", "a list of check names", skipped)
    checks = doc.get("checks")
    if not isinstance(checks, dict) or not all(
            isinstance(c, dict) and isinstance(c.get("status"), str) for c in checks.values()):
        raise _manifest_rule(path, "checks", "a table of checks, each with a status", checks)
    if not isinstance(doc.get("flash"), str):
        raise _manifest_rule(path, "flash", f"'{FLASH}'", doc.get("flash"))
    return doc, data


def _files(folder: Path, want: dict[str, str], extra_ok: set[str]) -> list[str]:
    """The files against the manifest's hashes, and every entry's mode bits."""
    problems = []
    seen_files, seen_dirs = set(), set()
    try:
        top = os.lstat(folder)
        if top.st_mode & (stat.S_ISUID | stat.S_ISGID | stat.S_IWOTH):
            problems.append(f"mode: ./ is {_mode_words(top.st_mode)} "
                            f"({stat.S_IMODE(top.st_mode):04o})")
    except OSError:
        pass
    for dirpath, dirnames, filenames in os.walk(folder):  # does not follow symbolic links
        base = Path(dirpath)
        dirnames.sort()
        for name in dirnames + sorted(filenames):
            p = base / name
            rel = p.relative_to(folder).as_posix()
            shown = escape(rel)
            try:
                st = os.lstat(p)
            except OSError as exc:
                problems.append(f"unreadable: {shown} ({exc.strerror})")
                continue
            if stat.S_ISLNK(st.st_mode):
                problems.append(f"not a regular file: {shown} (a symbolic link)")
                seen_files.add(rel)
                continue
            if st.st_mode & (stat.S_ISUID | stat.S_ISGID | stat.S_IWOTH):
                problems.append(f"mode: {shown} is {_mode_words(st.st_mode)} "
                                f"({stat.S_IMODE(st.st_mode):04o})")
            if stat.S_ISDIR(st.st_mode):
                seen_dirs.add(rel)
            elif rel not in extra_ok:
                seen_files.add(rel)
                if not stat.S_ISREG(st.st_mode):
                    problems.append(f"not a regular file: {shown}")
                elif rel not in want:
                    problems.append(f"extra: {shown} (not in {MANIFEST})")
                else:
                    try:
                        got = _sha256(p)
                    except OSError as exc:
                        problems.append(f"unreadable: {shown} ({exc.strerror})")
                        continue
                    if got != want[rel]:
                        problems.append(f"modified: {shown} (SHA-256 {got}, the manifest "
                                        f"records {want[rel]})")
        dirnames[:] = [d for d in dirnames if not (base / d).is_symlink()]
    for rel in sorted(set(want) - seen_files):
        problems.append(f"missing: {escape(rel)}")
    parents = {"/".join(r.split("/")[:k]) for r in want for k in range(1, r.count("/") + 1)}
    problems += [f"extra: {escape(d)}/ (a folder not in {MANIFEST})"
                 for d in sorted(seen_dirs - parents)]
    return problems


def _mode_words(mode: int) -> str:
    words = [w for bit, w in ((stat.S_ISUID, "setuid"), (stat.S_ISGID, "setgid"),
                              (stat.S_IWOTH, "writable by others")) if mode & bit]
    return " and ".join(words)


def _regular(path: Path) -> bool:
    return path.is_file() and not path.is_symlink()


def _read_json(path: Path):
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None


def _records(folder: Path, want: dict[str, str], manifest_sha256: str,
             signed: bool) -> list[str]:
    """Each record of the build against the manifest (and the manifest's own hash)."""
    problems = []
    expected = {f"{RECORD}": {**want, MANIFEST: manifest_sha256}}
    for real in REALS:
        expected[f"{real}/{RECORD}"] = {rel[len(real) + 1:]: h for rel, h in want.items()
                                        if rel.startswith(f"{real}/") and rel != f"{real}/{RECORD}"}
    for rel, files in expected.items():
        path = folder / rel
        if not _regular(path):
            if rel == RECORD:
                problems.append(f"missing: {RECORD} (the folder's record of its files)")
            continue  # a folder's record: named above as missing
        doc = _read_json(path)
        got = doc.get("files") if isinstance(doc, dict) else None
        if not isinstance(got, dict) or not all(
                isinstance(v, dict) and isinstance(v.get("sha256"), str) for v in got.values()):
            problems.append(f"record: {rel} is not a record virco writes")
            continue
        got = {k: v["sha256"] for k, v in got.items()}
        if rel == RECORD and signed:
            got.pop(SIGNATURE, None)
        for name in sorted(set(got) | set(files)):
            where = f"{rel.rsplit('/', 1)[0]}/{name}" if "/" in rel else name
            if name not in files:
                problems.append(f"record: {rel} lists {escape(where)}, which {MANIFEST} does "
                                f"not")
            elif name not in got:
                problems.append(f"record: {rel} does not list {escape(where)}, which "
                                f"{MANIFEST} does")
            elif got[name] != files[name]:
                what = "the manifest's own hash" if name == MANIFEST else f"{MANIFEST}'s"
                problems.append(f"record: {rel} records SHA-256 {escape(got[name][:64])} for "
                                f"{escape(where)}, not {what} {files[name]}")
    return problems


def _text(path: Path) -> str | None:
    if not _regular(path):
        return None
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None


def _firmware(folder: Path, doc: dict) -> list[str]:
    """Design hashes, real types, ``flash``."""
    problems = []
    if doc["flash"] != FLASH:
        problems.append(f"flash: the manifest's flash is {escape(repr(doc['flash']))}, not "
                        f"'{FLASH}' (the single-precision firmware is the one to flash)")
    for real in REALS:
        design = folder / real / "design.json"
        try:  # unreadable: named by the files' check
            design_hash = _sha256(design) if _regular(design) else None
        except OSError:
            design_hash = None
        design_doc = _read_json(design) if design_hash else None
        if design_hash and (not isinstance(design_doc, dict) or design_doc.get("real") != real):
            got = design_doc.get("real") if isinstance(design_doc, dict) else None
            problems.append(f"real type: {real}/design.json says real "
                            f"{escape(repr(got))}, in the folder {real}/")
        for name in ("virco.c", "virco.h"):
            text = _text(folder / real / name)
            if text is None:
                continue  # named above as missing or not a regular file
            m = re.search(r"^ \* design\.json SHA-256: (\S*)$", text, re.M)
            if m is None:
                problems.append(f"design hash: {real}/{name} has no 'design.json SHA-256' line")
            elif design_hash and m.group(1) != design_hash:
                problems.append(f"design hash: {real}/{name} was generated from a design.json "
                                f"with SHA-256 {escape(m.group(1)[:64])}, not the "
                                f"{real}/design.json beside it ({design_hash})")
            m = re.search(r"^ \* Real type: (\S*)$", text, re.M)
            if m is None or m.group(1) != real:
                problems.append(f"real type: {real}/{name} is generated for real "
                                f"{escape(m.group(1)) if m else '?'}, in the folder {real}/")
            if name == "virco.h":
                m = re.search(r"^typedef (\w+) virco_real_t;$", text, re.M)
                if m is None or m.group(1) != real:
                    problems.append(f"real type: {real}/virco.h has virco_real_t "
                                    f"{escape(m.group(1)) if m else '?'}, in the folder "
                                    f"{real}/")
    return problems


def _serials(folder: Path, doc: dict) -> list[str]:
    """The manifest's serial in every place a build writes it."""
    from .codegen.c_text import unstring

    serial = doc["device"]["serial"]
    problems = []

    def differs(where: str, got, what: str = "") -> None:
        if got != serial:
            problems.append(f"serial: {where} has {what}{escape(repr(got))}, the manifest's "
                            f"device.serial is {escape(repr(serial))}")

    for real in REALS:
        for name in ("virco.h", "virco.c"):
            text = _text(folder / real / name)
            if text is None:
                continue
            if name == "virco.h":
                m = re.search(r'^#define VIRCO_SERIAL (".*")$', text, re.M)
                try:
                    got = unstring(m.group(1)) if m else None
                except ValueError:  # not a literal virco writes
                    got = m.group(1) if m else None
                differs(f"{real}/virco.h", got, "VIRCO_SERIAL ")
            m = re.search(r"^ \* Serial: (.*)$", text, re.M)
            differs(f"{real}/{name} (its Serial line)", m.group(1) if m else None)
        design = _read_json(folder / real / "design.json") if _regular(
            folder / real / "design.json") else None
        if design is not None:
            dev = design.get("device") if isinstance(design, dict) else None
            sub = dev.get("device") if isinstance(dev, dict) else None
            differs(f"{real}/design.json device.serial",
                    sub.get("serial") if isinstance(sub, dict) else None)
    copy = doc["device"]["copy"]
    if copy in doc["files"] and _regular(folder / copy):
        try:
            table = tomllib.loads((folder / copy).read_text(encoding="utf-8-sig"))
            got = (table.get("device") or {}).get("serial")
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, AttributeError):
            got = None
        differs(f"{escape(copy)} [device] serial", got)
    else:
        problems.append(f"device: the manifest's device.copy {escape(repr(copy))} is not a file "
                        f"of the build")
    if doc["files"].get(copy) not in (None, doc["device"]["sha256"]):
        problems.append(f"device: {escape(copy)} has SHA-256 {doc['files'][copy]} in the "
                        f"manifest's files, {doc['device']['sha256']} in its device.sha256")
    report = _text(folder / "report" / "report.md")
    if report is not None:
        m = re.search(r"^Serial number: `([^`\n]*)`", report, re.M)
        differs("report/report.md", m.group(1) if m else None)
    return problems


def _verdict(doc: dict) -> list[str]:
    """``result`` and ``skipped`` against the recorded checks."""
    problems = []
    result, skipped, checks = doc["result"], doc["skipped"], doc["checks"]
    if result not in (PASSED, INCOMPLETE):
        problems.append(f"result: {escape(repr(result))} is not a result a build writes "
                        f"('{PASSED}' or '{INCOMPLETE}')")
    required = [c for c in CHECKS if c not in _OPTIONAL_CHECKS or c in checks
                or doc["device"].get("identified") is not None]
    for name in required:
        if name not in checks:
            problems.append(f"checks: the manifest records no check {name}, which every "
                            f"build runs")
    for name in sorted(set(checks) - set(CHECKS)):
        problems.append(f"checks: {escape(repr(name))} is not a check a build runs")
    by_status = {s: [n for n in CHECKS if n in checks and checks[n]["status"] == s]
                 for s in _STATUSES}
    for name, c in sorted(checks.items()):
        if c["status"] not in _STATUSES:
            problems.append(f"checks: {escape(name)} has status {escape(repr(c['status']))}")
    for name in by_status["failed"]:
        problems.append(f"checks: {name} is recorded as failed, and a build with a failed "
                        f"check is never written (result {escape(repr(result))})")
    if skipped != by_status["skipped"]:
        problems.append(f"skipped: the manifest's skipped {escape(repr(skipped))} are not the "
                        f"checks recorded as skipped {by_status['skipped']!r}")
    if result == PASSED and (by_status["skipped"] or skipped):
        problems.append(f"result: '{PASSED}', but checks were skipped: "
                        f"{', '.join(by_status['skipped'] or map(escape, skipped))}")
    if result == INCOMPLETE and not (by_status["skipped"] or skipped):
        problems.append(f"result: '{INCOMPLETE}', but no check is recorded as skipped")
    return problems


def verify(folder: str | Path, trust=None) -> Verification:
    """Check a build folder against its manifest (see the module's documentation).

    Parameters
    ----------
    folder : path
        A folder written by ``virco build``.
    trust : Ed25519PublicKey, optional
        The key the manifest must be signed with (:func:`virco.signing.load_public_key`). An
        unsigned folder, or a signature that is not this key's over the manifest, is then a
        problem.

    Raises
    ------
    ValueError
        If ``folder`` is not a build folder (no readable, well-formed manifest): nothing can
        be verified.
    """
    folder = Path(folder)
    doc, data = _read_manifest(folder)
    digest = hashlib.sha256(data).hexdigest()
    want: dict[str, str] = doc["files"]
    sig_path = folder / SIGNATURE
    signed = os.path.lexists(sig_path)
    problems = _files(folder, want, {MANIFEST, RECORD} | ({SIGNATURE} if signed else set()))
    problems += _records(folder, want, digest, signed)
    problems += _firmware(folder, doc)
    problems += _serials(folder, doc)
    problems += _verdict(doc)
    signed_by = authenticated = None
    if signed:
        try:
            info = read_signature(sig_path)
            signed_by = info.fingerprint
        except ValueError as exc:
            problems.append(f"signature: {SIGNATURE} is not a signature virco writes ({exc})")
            info = None
        if info is not None and trust is not None:
            why = check_signature(info, trust, data)
            if why is None:
                authenticated = True
            else:
                problems.append(f"signature: {why}; the build is not the trusted signer's")
    elif trust is not None:
        problems.append(f"signature: the build is not signed ({SIGNATURE} missing), and "
                        f"--trust requires a build signed by {fingerprint(trust)}")
    problems.sort(key=lambda line: line.split(": ", 1)[1])
    return Verification(manifest=doc, manifest_sha256=digest, problems=problems,
                        signed_by=signed_by, authenticated=bool(authenticated),
                        trusted=fingerprint(trust) if trust is not None else None)
