"""Build a generated folder for the Cortex-M4F and report flash, RAM and stack against the budget.

`virco cross --firmware DIR [--json FILE.json] [--strict]` compiles DIR/virco.c with
{cc} {flags}
(C99, -Wall -Wextra -Werror -pedantic; a float folder also -Wdouble-promotion
-Wfloat-conversion), links the controller alone with --gc-sections and measures it. Budget:
code + constants <= {flash} B flash, state (sizeof(virco_t) and static data) <= {state} B
RAM, virco_step <= {step_stack} B stack. Exit status 0 when it builds (1 with --strict and a budget
exceeded), 1 when the compiler rejects the code, 2 when the cross compiler is missing.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
from pathlib import Path

from ..harness.runners.firmware import BuildError
from ..harness.runners.target import cross_build, cross_compiler, format_report
from ..harness.runners.target import BUDGET, CPU_FLAGS, CROSS_CC, TARGET_FLAGS
from .aliases import hidden_alias, require, spelled
from .output_options import add_force_argument, claim_outputs, write_claimed

# The budget and flags as the cross build applies them (harness/runners/target.py).
__doc__ = __doc__.format(cc=CROSS_CC, flags=" ".join(TARGET_FLAGS[:len(CPU_FLAGS) + 3]),
                         **BUDGET)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--firmware", metavar="DIR", help="a folder written by virco generate "
                        "(required)")
    hidden_alias(parser, "--folder", dest="firmware")
    parser.add_argument("--json", metavar="FILE.json",
                        help="write the build report (JSON) to this file")
    hidden_alias(parser, "--report", dest="json")
    parser.add_argument("--strict", action="store_true",
                        help="exit with status 1 when any budget is exceeded")
    add_force_argument(parser)


def run(args: argparse.Namespace) -> int:
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    from ..cli import UsageError

    require(args._parser, args, "firmware", "--firmware")
    folder = Path(args.firmware)
    if not (folder / "design.json").is_file() or not (folder / "virco.c").is_file():
        raise UsageError(f"{spelled(args, 'firmware', '--firmware')} {folder}: not a folder "
                         f"written by virco generate (needs virco.c and design.json)")
    if shutil.which(cross_compiler()) is None:
        raise UsageError(f"{cross_compiler()} not found on PATH (apt-get install "
                         f"gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    json_option = spelled(args, "json", "--json")  # an error names the option as typed
    outputs = claim_outputs(stack, args, {json_option: "json"})
    try:
        report = cross_build(folder)
    except BuildError as exc:
        print(f"virco cross: the target build failed:\n{exc}", file=sys.stderr)
        return 1
    print(format_report(report))
    if args.json:
        write_claimed(outputs[json_option], lambda path: Path(path).write_text(
            json.dumps(report, indent=2) + "\n", encoding="utf-8"))
        print(f"wrote {args.json}")
    if args.strict and not all(report["within_budget"].values()):
        return 1
    return 0
