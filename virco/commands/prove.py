"""Prove a folder free of run-time errors, |i| <= i_max, states bounded (Frama-C EVA).

`virco prove DIR [DIR ...]` runs Frama-C's EVA over each folder's virco.c: virco_init with any
reading, then an unbounded loop of virco_step with any reading and any reference, every value
of the real type, NaN and the infinities included. It passes when EVA reports no alarm
(overflow, invalid access, undefined behaviour), proves |i| <= VIRCO_I_MAX, every accessor
(virtual input, position and force estimates, the ES-LKF's force) finite and every state within
its bound of design.json's state_bounds after every step, and reaches every statement. One line
per folder; exit 0 when every folder is proven, 1 when one is not, 2 when a folder is not a
generated one or Frama-C is not installed (Debian: apt-get install frama-c-base). About 30 s
per folder. What is proved, and under which assumptions: docs/firmware.md, "State bounds"."""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys

from .output_options import add_force_argument, claim_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folders", nargs="+", metavar="DIR",
                        help="a folder written by virco generate (or a build's double/ or "
                             "float/)")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the proofs as JSON (docs/results.md)")
    add_force_argument(parser)


def _one_line(exc: BaseException) -> str:
    return " | ".join(line.strip() for line in str(exc).splitlines() if line.strip())[-400:]


def run(args: argparse.Namespace) -> int:
    from ..cli import UsageError
    from ..proof import ProofUnavailable, prove
    from ..results import document, json_text
    from ..verification import escape

    for folder in args.folders:
        missing = [n for n in ("virco.c", "virco.h", "design.json")
                   if not os.path.isfile(os.path.join(folder, n))]
        if missing:
            raise UsageError(f"DIR {escape(folder)}: not a generated folder (no "
                             f"{', '.join(missing)}); give a folder virco generate wrote")
    with contextlib.ExitStack() as stack:
        claims = claim_outputs(stack, args, {"--json": "json"})
        proofs = []
        for folder in args.folders:
            try:
                proof = prove(folder)
            except ProofUnavailable as exc:
                raise UsageError(str(exc)) from None
            except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
                print(f"{escape(folder)}: proof failed to run: {_one_line(exc)}",
                      file=sys.stderr)
                return 1
            proofs.append((folder, proof))
            print(f"{escape(folder)}: {proof.summary()}", flush=True)
        ok = all(p.proven for _, p in proofs)
        if "--json" in claims:
            claims["--json"].write(json_text(document(
                "prove", proven=ok, folders=[{"folder": f, **p.to_json()} for f, p in proofs])))
    return 0 if ok else 1
