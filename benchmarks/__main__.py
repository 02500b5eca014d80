"""Run the performance figures and print them as one table.

    python -m benchmarks [--quick] [--skip-suite] [--skip-target] [--skip-commands] [--json FILE]
                         [--markdown FILE]

``--markdown docs/performance.md`` also writes the table as the documentation's page, with the
method it was measured by (``benchmarks/page.py``).

Every figure is a ratio against a baseline measured in the same run, interleaved with it, the
median of several rounds (the machine may be shared: its speed drifts). Instruction counts
(callgrind on the host, QEMU on the target) do not drift and are printed beside the times.
"""

from __future__ import annotations

import sys as _sys
from pathlib import Path as _Path

# Checkout-only: the benchmarks time the checked-in golden firmware and the hand-written
# baseline against the virco installed from this checkout (pip install -e .). Said in one line,
# before anything that would fail less clearly.
_CHECKOUT = _Path(__file__).resolve().parent.parent
try:
    import virco as _virco
    _ok = (_CHECKOUT / "firmware_c" / "eggsense_table1").is_dir() and \
        _Path(_virco.__file__).resolve().is_relative_to(_CHECKOUT)
except ImportError:
    _ok = False
if not _ok:
    _sys.exit(f"python -m benchmarks: checkout-only; run it in a virco checkout with virco "
              f"installed from it (pip install -e .), not from {_CHECKOUT}")

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import commands, harness_throughput, host_step, page, target, tool_latency


def machine() -> str:
    """CPU model, cores, OS, Python and C compiler, in one line."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cc = subprocess.run(["cc", "--version"], capture_output=True, text=True).stdout
        cc = cc.splitlines()[0]
    except (OSError, IndexError):
        cc = "cc ?"
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, {cc}")


def commit() -> str:
    """The checkout's commit, ``-dirty`` when its files differ from it (``git describe``)."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=_CHECKOUT,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "an unknown commit"


def _row(figure: str, measured: str, baseline: str, ratio: str, target_: str) -> str:
    return f"{figure:<56} {measured:>16} {baseline:>16} {ratio:>7} {target_:>8}"


class Table(list):
    """The figures in the order measured: a row is a :class:`page.Row`, a note a string."""

    def row(self, figure: str, measured: str, baseline: str = "", ratio: str = "",
            target_: str = "", note: str = "") -> None:
        self.append(page.Row(figure, measured, baseline, ratio, target_, note))

    def note(self, text: str) -> None:
        self.append(text)

    def text(self) -> list[str]:
        """The table as printed: fixed columns, a row's note after them."""
        out = [_row("figure", "measured", "baseline", "ratio", "target"), "-" * 107]
        for item in self:
            if isinstance(item, page.Row):
                out.append(_row(item.figure, item.measured, item.baseline, item.ratio,
                                item.target) + (f"  [{item.note}]" if item.note else ""))
            else:
                out.append(item)
        return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="fewer rounds and 1000 Monte Carlo trials (a smoke run)")
    parser.add_argument("--skip-suite", action="store_true",
                        help="do not time the test suite and its quick loop")
    parser.add_argument("--skip-target", action="store_true", help="skip the QEMU figure")
    parser.add_argument("--skip-commands", action="store_true",
                        help="do not time the commands (figure 5)")
    parser.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    parser.add_argument("--markdown", metavar="FILE",
                        help="also write the table with its method as a Markdown page "
                             "(docs/performance.md)")
    args = parser.parse_args(argv)
    for option, value in (("--json", args.json), ("--markdown", args.markdown)):
        if value is not None and not Path(value).resolve().parent.is_dir():
            parser.exit(2, f"python -m benchmarks: {option} {value}: its folder does not "
                           f"exist\n")
    started = time.monotonic()
    load = os.getloadavg()[0]
    rounds = 61 if args.quick else 301
    trials = 1000 if args.quick else 10_000
    record: dict = {"machine": machine()}
    table = Table()

    with tempfile.TemporaryDirectory(prefix="virco-bench-") as tmp:
        work = Path(tmp)
        # 1. Host step.
        steps = host_step.measure(work / "host", rounds=rounds)
        record["host_step"] = [dataclasses.asdict(s) for s in steps]
        for s in steps:
            ir = s.instructions
            for side, label in (("gen", "generated"), ("casadi", "CasADi printer (before)")):
                extra = ""
                if ir[side] and ir["hand"]:
                    extra = (f"instr {ir[side][0]:.0f}/{ir['hand'][0]:.0f} = "
                             f"{ir[side][0] / ir['hand'][0]:.2f}x")
                table.row(f"1 host closed-loop step, {s.real}, {label}", f"{s.ns[side]:.2f} ns",
                          f"hand {s.ns['hand']:.2f} ns", f"{s.ratio[side]:.2f}x",
                          "<= 1.2x" if side == "gen" else "", extra)
        # 2. Target.
        missing = None if not args.skip_target else "skipped (--skip-target)"
        missing = missing or target.available()
        if missing:
            table.row("2 target instr/step, float (QEMU M4F)", missing, target_="<= 1.2x")
        else:
            rows = target.measure()
            record["target"] = rows
            hand = rows.get(target.HAND)
            for name in (target.GENERATED, target.BEFORE):
                r = rows.get(name)
                if r is None or hand is None:
                    continue
                table.row(f"2 target instr/step, {name}", f"{r['mean']:.0f}",
                          f"hand {hand['mean']:.0f}", f"{r['mean'] / hand['mean']:.2f}x",
                          "<= 1.2x" if name == target.GENERATED else "",
                          f"flash {r['controller_bytes']}/{hand['controller_bytes']} B, "
                          f"stack {r['step_stack_bytes']}/{hand['step_stack_bytes']} B")
        # 3. Harness throughput.
        th = harness_throughput.measure(work / "throughput", trials=trials,
                                        rounds=3 if args.quick else 5)
        record["throughput"] = dataclasses.asdict(th)
        for name, rate in th.steps_per_s.items():
            table.row(f"3 {name}", f"{rate / 1e6:.3f} M steps/s", "",
                      f"{1e9 / rate / th.hand_ns:.1f}x")
        ir = ""
        if th.model_instructions and th.hand_instructions:
            ir = ("; instr " + "/".join(f"{v:.0f}" for v in th.model_instructions.values())
                  + f" vs hand {th.hand_instructions:.0f}")
        table.row("3 Monte Carlo, marginal cost per step per core", f"{th.core_ns:.1f} ns",
                  f"hand {th.hand_ns:.2f} ns", f"{th.ratio:.2f}x", "<= 4x",
                  ", ".join(f"{k} {v / th.hand_ns:.1f}x" for k, v in th.model_ns.items()) + ir)
        table.note(f"  (figure 3 ratios: ns per closed-loop step / the hand-written C step; "
                   f"Monte Carlo: {th.trials} trials, per core: CPU time in one process, "
                   f"per-round ratio quartiles "
                   f"{th.ratio_spread[0]:.2f}-{th.ratio_spread[1]:.2f}x; "
                   f"{th.mc_ns:.1f} ns per step of wall time on {th.jobs} processes)")
        # 4. Tool latency.
        cert = tool_latency.measure_certificate(rounds=3 if args.quick else 7)
        record["certificate"] = dataclasses.asdict(cert)
        table.row("4 certificate inside generate (CPU)", f"{cert.certify * 1e3:.0f} ms",
                  f"eigvals {cert.eigvals * 1e3:.0f} ms", f"{cert.ratio:.2f}x", "",
                  f"{cert.cases} closed loops")
        # 5. The commands people wait for.
        if not args.skip_commands:
            rows = commands.measure(work / "commands", rounds=3 if args.quick else 5,
                                    python_loop=not args.quick)
            record["commands"] = [dataclasses.asdict(r) for r in rows]
            for r in rows:
                target_ = f"<= {r.target}" if r.target.endswith("x") else f"<= {r.target} s"
                extra = "met" if r.met else "NOT MET"
                if r.python_loop is not None:
                    extra += (f"; Python closed loop {r.python_loop:.1f} s = "
                              f"{r.python_loop / r.seconds:.0f}x slower")
                table.row(f"5 {r.label}", f"{r.seconds:.2f} s", f"import {r.bare_import:.2f} s",
                          f"{r.ratio:.2f}x", target_, extra)
            imp = commands.measure_imports()
            record["generate_imports"] = dataclasses.asdict(imp)
            top = ", ".join(f"{m} {ms:.0f}" for ms, m in imp.heaviest[:4])
            table.note(f"  (virco generate imports {len(imp.extra_modules)} modules beyond "
                       f"`{commands.BARE_IMPORT}`, {imp.extra_ms:.0f} ms of import: {top} ms; "
                       f"unused libraries loaded: {', '.join(imp.forbidden) or 'none'})")
    if not args.skip_suite:
        suite = tool_latency.measure_suite()
        record["suite"] = dataclasses.asdict(suite)
        table.row("4 test suite (python -m pytest -q)", f"{suite.seconds:.0f} s",
                  note=f"{suite.summary}; slowest:")
        for seconds, name in suite.slowest[:8]:
            table.note(f"    {seconds:6.2f} s  {name}")
        quick = tool_latency.measure_quick_loop()
        record["quick_loop"] = dataclasses.asdict(quick)
        table.row("4 quick loop (python -m pytest -q -m \"not slow\")", f"{quick.seconds:.0f} s",
                  target_=f"<= {tool_latency.QUICK_LOOP_SECONDS:g} s",
                  note=f"{'met' if quick.met else 'NOT MET'}: {quick.ran} of {quick.total} "
                       f"tests ({quick.share:.0%}, at least "
                       f"{tool_latency.QUICK_LOOP_SHARE:.0%}); {quick.summary}")
    print("\n".join([f"machine: {record['machine']}", *table.text()]))
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=2, default=str) + "\n")
    if args.markdown:
        words = ["python -m benchmarks", *(argv if argv is not None else sys.argv[1:])]
        Path(args.markdown).write_text(page.render(
            table, machine=record["machine"], command=" ".join(words), commit=commit(),
            load=(load, os.getloadavg()[0]), minutes=(time.monotonic() - started) / 60),
            encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
