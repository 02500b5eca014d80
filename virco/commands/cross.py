"""Build a generated folder for the Cortex-M4F and report flash, RAM and stack against the budget.

Compiles DIR/virco.c with arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard
-mfpu=fpv4-sp-d16 -O2 (C99, -Wall -Wextra -Werror -pedantic; a float folder also
-Wdouble-promotion -Wfloat-conversion), links the controller alone with --gc-sections and
measures it. Budget: code + constants < 2 KiB flash, sizeof(virco_t) < 64 B RAM, virco_step
< 100 B stack. Exit status 0 when it builds (1 with --strict and a budget exceeded), 1 when the
compiler rejects the code, 2 when the cross compiler is missing.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from ..harness.runners.firmware import BuildError
from ..harness.runners.target import cross_build, cross_compiler, format_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--folder", required=True, metavar="DIR",
                        help="a folder written by virco generate")
    parser.add_argument("--report", metavar="FILE.json",
                        help="write the build report (JSON) to this file")
    parser.add_argument("--strict", action="store_true",
                        help="exit with status 1 when any budget is exceeded")


def run(args: argparse.Namespace) -> int:
    from ..cli import UsageError

    folder = Path(args.folder)
    if not (folder / "design.json").is_file() or not (folder / "virco.c").is_file():
        raise UsageError(f"--folder {folder}: not a folder written by virco generate "
                         f"(needs virco.c and design.json)")
    if shutil.which(cross_compiler()) is None:
        raise UsageError(f"{cross_compiler()} not found on PATH (apt-get install "
                         f"gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    try:
        report = cross_build(folder)
    except BuildError as exc:
        print(f"virco cross: the target build failed:\n{exc}", file=sys.stderr)
        return 1
    print(format_report(report))
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.report}")
    if args.strict and not all(report["within_budget"].values()):
        return 1
    return 0
