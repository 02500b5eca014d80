"""Check a build folder against its manifest: the factory's last step before flashing.

`virco verify BUILD_DIR` re-hashes every file of a folder written by `virco build` and
cross-checks it: each file against manifest.json; the folders' .virco-owned.json records against
the manifest; each header's design.json hash, real type and serial against its folder; the
result against the recorded checks; flash/ is float/; no entry setuid, setgid or writable by
others. Any difference is named, one line each (names escaped: a newline in a name reads \\n),
and exits 1. A build written with --allow-skip (result "incomplete": some check could not run)
also exits 1: it is not for flashing (--allow-incomplete only verifies its files).

That proves integrity, not authenticity: anyone able to run virco can write a consistent
folder. With --trust KEY.pub the manifest must also carry a valid Ed25519 signature by that key
(virco build --sign KEY): an unsigned build, or another key's signature, exits 1.

Exit 0 prints the serial, the result and the SHA-256 of manifest.json, and one line saying what
was proven, for the factory's log; --json FILE writes the same for scripts. A folder without a
readable manifest, or a key that cannot be read, exits 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from .output_options import add_force_argument, claim_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", metavar="BUILD_DIR", help="a folder written by virco build")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="verify the files of an incomplete build (written with "
                             "--allow-skip) without refusing it; it is still not for flashing")
    parser.add_argument("--trust", metavar="KEY.pub",
                        help="require manifest.json to be signed by this Ed25519 public key "
                             "(virco keygen writes it; virco build --sign signs)")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the verification as JSON (docs/results.md)")
    add_force_argument(parser)


def _document(args, res, ok: bool) -> dict:
    from ..results import document

    doc = res.manifest
    return document("verify", folder=args.folder, ok=ok, problems=res.problems,
                    manifest_sha256=res.manifest_sha256, serial=res.serial,
                    result=res.result, flash=doc.get("flash"), files=len(doc["files"]),
                    signed_by=res.signed_by, trusted=res.trusted,
                    integrity=not res.problems, authenticity=res.authenticated,
                    proven=res.proven())


def run(args: argparse.Namespace) -> int:
    from ..build import PASSED
    from ..signing import load_public_key
    from ..verification import escape, verify

    with contextlib.ExitStack() as stack:
        claims = claim_outputs(stack, args, {"--json": "json"})
        trusted = load_public_key(args.trust) if args.trust is not None else None
        res = verify(args.folder, trust=trusted)
        folder = escape(args.folder)
        status = 0
        for line in res.problems:
            print(f"virco verify: {folder}: {line}", file=sys.stderr)
        if res.problems:
            print(f"virco verify: FAILED: {folder} does not verify ({len(res.problems)} "
                  f"problem(s) above); do not flash it", file=sys.stderr)
            status = 1
        elif res.result != PASSED:
            skipped = ", ".join(map(escape, res.manifest["skipped"])) or "?"
            print(f"virco verify: {folder}: result {escape(repr(res.result))} (checks that "
                  f"could not run: {skipped})" + ("; files verified, still not for flashing"
                                                  if args.allow_incomplete else
                                                  "; not for flashing (--allow-incomplete "
                                                  "verifies its files)"), file=sys.stderr)
            status = 0 if args.allow_incomplete else 1
        if not res.problems:
            print(f"OK {folder}: {len(res.manifest['files'])} files match manifest.json "
                  f"(SHA-256 {res.manifest_sha256}); serial {escape(res.serial)}; result "
                  f"{escape(str(res.result))}; flash {escape(res.manifest['flash'])}/"
                  if status == 0 else f"checked {folder}: {len(res.manifest['files'])} files "
                  f"match manifest.json (SHA-256 {res.manifest_sha256})")
        print(res.proven())
        if "--json" in claims:
            from ..results import json_text
            claims["--json"].write(json_text(_document(args, res, status == 0)))
    return status
