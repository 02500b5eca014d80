"""Run the performance figures and print them as one table.

    python -m benchmarks [--quick] [--skip-suite] [--skip-target] [--json FILE]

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
from pathlib import Path

from . import harness_throughput, host_step, target, tool_latency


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


def _row(figure: str, measured: str, baseline: str, ratio: str, target_: str) -> str:
    return f"{figure:<56} {measured:>16} {baseline:>16} {ratio:>7} {target_:>8}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--quick", action="store_true",
                        help="fewer rounds and 1000 Monte Carlo trials (a smoke run)")
    parser.add_argument("--skip-suite", action="store_true", help="do not time the test suite")
    parser.add_argument("--skip-target", action="store_true", help="skip the QEMU figure")
    parser.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    args = parser.parse_args(argv)
    rounds = 61 if args.quick else 301
    trials = 1000 if args.quick else 10_000
    record: dict = {"machine": machine()}
    lines = [f"machine: {record['machine']}",
             _row("figure", "measured", "baseline", "ratio", "target"), "-" * 107]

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
                    extra = (f"  [instr {ir[side][0]:.0f}/{ir['hand'][0]:.0f} = "
                             f"{ir[side][0] / ir['hand'][0]:.2f}x]")
                lines.append(_row(f"1 host closed-loop step, {s.real}, {label}",
                                  f"{s.ns[side]:.2f} ns", f"hand {s.ns['hand']:.2f} ns",
                                  f"{s.ratio[side]:.2f}x",
                                  "<= 1.2x" if side == "gen" else "") + extra)
        # 2. Target.
        missing = None if not args.skip_target else "skipped (--skip-target)"
        missing = missing or target.available()
        if missing:
            lines.append(_row("2 target instr/step, float (QEMU M4F)", missing, "", "", "<= 1.2x"))
        else:
            rows = target.measure()
            record["target"] = rows
            hand = rows.get(target.HAND)
            for name in (target.GENERATED, target.BEFORE):
                r = rows.get(name)
                if r is None or hand is None:
                    continue
                lines.append(_row(f"2 target instr/step, {name}", f"{r['mean']:.0f}",
                                  f"hand {hand['mean']:.0f}", f"{r['mean'] / hand['mean']:.2f}x",
                                  "<= 1.2x" if name == target.GENERATED else "")
                             + f"  [flash {r['controller_bytes']}/{hand['controller_bytes']} B,"
                               f" stack {r['step_stack_bytes']}/{hand['step_stack_bytes']} B]")
        # 3. Harness throughput.
        th = harness_throughput.measure(work / "throughput", trials=trials,
                                        rounds=3 if args.quick else 5)
        record["throughput"] = dataclasses.asdict(th)
        for name, rate in th.steps_per_s.items():
            mc = name.startswith("batched")
            lines.append(_row(f"3 {name}", f"{rate / 1e6:.3f} M steps/s",
                              f"hand {th.hand_ns:.2f} ns" if mc else "",
                              f"{th.ratio:.1f}x" if mc else f"{1e9 / rate / th.hand_ns:.0f}x",
                              "<= 10x" if mc else ""))
        lines.append(f"  (figure 3 ratios: ns per closed-loop step / the hand-written C step; "
                     f"Monte Carlo: {th.trials} trials, {th.mc_ns:.1f} ns per step on {th.jobs} "
                     f"processes, ratio quartiles {th.ratio_spread[0]:.1f}-"
                     f"{th.ratio_spread[1]:.1f}x)")
        # 4. Tool latency.
        lat = tool_latency.measure_generate(work / "latency", rounds=3 if args.quick else 5)
        record["generate"] = dataclasses.asdict(lat)
        lines.append(_row("4 virco generate, end to end", f"{lat.generate:.2f} s",
                          f"python {lat.python:.2f} s", f"{lat.generate / lat.python:.0f}x",
                          "<= 1.5 s") + f"  [import casadi {lat.casadi_import:.2f} s]")
        cert = tool_latency.measure_certificate(rounds=3 if args.quick else 7)
        record["certificate"] = dataclasses.asdict(cert)
        lines.append(_row("4 certificate inside generate (CPU)", f"{cert.certify * 1e3:.0f} ms",
                          f"eigvals {cert.eigvals * 1e3:.0f} ms", f"{cert.ratio:.2f}x", "")
                     + f"  [{cert.cases} closed loops]")
    if not args.skip_suite:
        suite = tool_latency.measure_suite()
        record["suite"] = dataclasses.asdict(suite)
        lines.append(_row("4 test suite (python -m pytest -q)", f"{suite.seconds:.0f} s",
                          "", "", "") + f"  [{suite.summary}; slowest:]")
        for seconds, name in suite.slowest[:8]:
            lines.append(f"    {seconds:6.2f} s  {name}")
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
