"""Check a build folder against its manifest: the factory's last step before flashing.

`virco verify BUILD_DIR` re-hashes every file of a folder written by `virco build` and compares
it with BUILD_DIR/manifest.json. Any difference (a modified, missing or extra file, a symbolic
link, a header whose VIRCO_SERIAL is not the manifest's serial) is named, one line each, and
exits 1. A build written with --allow-skip (result "incomplete": some check could not run) also
exits 1: it is not for flashing (--allow-incomplete only verifies its files). Exit 0 prints the
serial, the result and the SHA-256 of manifest.json, for the factory's log. A folder without a
readable manifest exits 2.
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", metavar="BUILD_DIR", help="a folder written by virco build")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="verify the files of an incomplete build (written with "
                             "--allow-skip) without refusing it; it is still not for flashing")


def run(args: argparse.Namespace) -> int:
    from ..build import PASSED, verify

    res = verify(args.folder)
    doc = res.manifest
    serial = (doc.get("device") or {}).get("serial")
    n = len(doc["files"])
    for line in res.problems:
        print(f"virco verify: {args.folder}: {line}", file=sys.stderr)
    if res.problems:
        print(f"virco verify: FAILED: {args.folder} differs from its manifest.json in "
              f"{len(res.problems)} place(s); do not flash it", file=sys.stderr)
        return 1
    if res.result != PASSED:
        skipped = ", ".join(doc.get("skipped") or []) or "?"
        print(f"virco verify: {args.folder}: result {res.result!r} (checks that could not run: "
              f"{skipped})" + ("; files verified, still not for flashing"
                               if args.allow_incomplete else
                               "; not for flashing (--allow-incomplete verifies its files)"),
              file=sys.stderr)
        if not args.allow_incomplete:
            return 1
    print(f"OK {args.folder}: {n} files match manifest.json (SHA-256 {res.manifest_sha256}); "
          f"serial {serial}; result {res.result}; flash {doc.get('flash')}/")
    return 0
