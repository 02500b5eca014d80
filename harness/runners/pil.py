"""Processor-in-the-loop: the generated controller on an emulated Cortex-M4F (QEMU mps2-an386).

:func:`build_image` links a generated folder with the bare-metal driver of ``firmware_c/pil/``
(vector table, FPU-enabling reset handler, linker script, a semihosting ``main``), compiled with
the factory flags of :mod:`virco.harness.runners.target`. :func:`run_image` runs it under
``qemu-system-arm -M mps2-an386`` over a trajectory of ``(x_meas, x_ref)`` pairs and returns the
same outputs as :meth:`virco.harness.runners.firmware.Firmware.run`, plus the stack the target used
per
step. :func:`count_instructions` runs it with one guest instruction per translation block and an
execution trace, and counts the instructions from each entry of ``virco_step`` to its return.

Both sides compute with ``-ffp-contract=off`` (no fused multiply-add), so the emulated target and
a host build of the same folder round identically: :func:`bit_identical` compares them bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ... import firmware_c
from .firmware import BuildError, HOST_FLAGS, WARNING_FLAGS
from .target import CPU_FLAGS, compile_flags, cross_compiler, cross_tool

__all__ = ["PIL_DIR", "QEMU", "HOST_PIL_FLAGS", "PilRun", "build_image", "qemu_command",
           "run_image", "count_instructions", "static_path_lengths", "bit_identical",
           "host_library", "OUTPUTS"]

#: The hand-written bare-metal driver (startup, linker script, semihosting main), shipped as
#: package data of :mod:`virco.firmware_c`.
PIL_DIR = firmware_c.path("pil")
#: QEMU system emulator (override with the environment variable ``QEMU``).
QEMU = "qemu-system-arm"
#: The host build the target is compared with: the harness build (-ffp-contract=off, as the
#: target's).
HOST_PIL_FLAGS = HOST_FLAGS + WARNING_FLAGS
#: Output columns of the image, in file order (then the status words).
OUTPUTS = ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf")

_REAL = {"float": np.float32, "double": np.float64}
_BITS = {"float": np.uint32, "double": np.uint64}
_SUMMARY = re.compile(r"virco-pil steps=(\d+) state_bytes=(\d+) step_stack_bytes=(\d+)")
_TRACE_PC = re.compile(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")


@dataclasses.dataclass
class PilRun:
    """One run of the image.

    Attributes
    ----------
    outputs : dict of ndarray
        ``'i'``, ``'virtual_input'``, ``'position_estimate'``, ``'force_estimate'``,
        ``'force_eslkf'``
        holding the target's values exactly) and ``'status'`` (uint32), one entry per step.
    steps, state_bytes, step_stack_bytes : int
        As the target reports them: steps run, ``sizeof(virco_t)`` and the deepest stack one
        ``virco_step`` used (painted-stack measurement).
    seconds : float
        Wall-clock time of the QEMU process.
    """

    outputs: dict
    steps: int
    state_bytes: int
    step_stack_bytes: int
    seconds: float


def _qemu() -> str:
    return os.environ.get("QEMU", QEMU)


def _real_of(folder: Path) -> str:
    return json.loads((folder / "design.json").read_text())["real"]


def build_image(folder: str | Path, workdir: str | Path,
                controller: tuple[str | Path, ...] | None = None) -> Path:
    """Compile and link the PIL image of a generated folder; returns the ELF's path.

    Parameters
    ----------
    folder : path
        A folder written by ``virco generate`` (its ``virco.h`` and ``design.json`` are used).
    workdir : path
        Where the image goes.
    controller : tuple of paths, optional
        C sources of the controller (default: ``folder/virco.c``); e.g. a hand-written
        implementation of the same ABI, for a benchmark baseline.

    Raises
    ------
    BuildError
        If the cross compiler rejects any source (warnings are errors) or the link fails.
    """
    folder = Path(folder).resolve()
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    elf = work / "pil.elf"
    sources = [str(Path(c)) for c in controller] if controller else [str(folder / "virco.c")]
    cmd = [cross_compiler(), *compile_flags(_real_of(folder)), "-I", str(folder),
           *sources, str(PIL_DIR / "startup.c"), str(PIL_DIR / "pil_main.c"),
           "--specs=rdimon.specs", "-T", str(PIL_DIR / "mps2_an386.ld"), "-Wl,--gc-sections",
           f"-Wl,-Map={work / 'pil.map'}", "-o", str(elf)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}\n{proc.stderr}")
    return elf


def _one_insn_per_tb() -> list[str]:
    # QEMU 8.1 renamed -singlestep to the accelerator property one-insn-per-tb.
    text = subprocess.run([_qemu(), "--version"], capture_output=True, text=True).stdout
    m = re.search(r"version (\d+)\.(\d+)", text)
    if m and (int(m.group(1)), int(m.group(2))) >= (8, 1):
        return ["-accel", "tcg,one-insn-per-tb=on"]
    return ["-singlestep"]


def qemu_command(elf: str | Path, args: list[str], trace: str | Path | None = None,
                 trace_filter: str | None = None) -> list[str]:
    """The QEMU command line of the image, with ``args`` as its semihosting argv[1:].

    With ``trace``, QEMU translates one instruction per block and logs every executed block
    (``-d exec,nochain``: no block chaining, so none is skipped) to that file; ``trace_filter``
    (QEMU's ``-dfilter`` ranges) limits the log to those addresses.
    """
    semihosting = ",".join(["enable=on", "target=native", "arg=pil"] + [f"arg={a}" for a in args])
    cmd = [_qemu(), "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "null",
           "-semihosting-config", semihosting, "-kernel", str(elf)]
    if trace is not None:
        cmd[1:1] = _one_insn_per_tb() + ["-d", "exec,nochain", "-D", str(trace)]
        if trace_filter:
            cmd[1:1] = ["-dfilter", trace_filter]
    return cmd


def _write_inputs(path: Path, x_meas, x_ref, real: str) -> int:
    xm = np.asarray(x_meas, dtype=np.float64).ravel()
    xr = np.asarray(x_ref, dtype=np.float64).ravel()
    if xm.shape != xr.shape or xm.size == 0:
        raise ValueError("x_meas and x_ref must be non-empty 1-D arrays of the same length")
    # Little-endian, as the Cortex-M4 of the board (and x86 hosts) store them.
    np.stack([xm, xr], axis=1).astype(np.dtype(_REAL[real]).newbyteorder("<")).tofile(path)
    return xm.size


def _read_outputs(path: Path, n: int, real: str) -> dict:
    dtype = np.dtype(_REAL[real]).newbyteorder("<")
    data = path.read_bytes()
    k = len(OUTPUTS)
    size = k * n * dtype.itemsize + 4 * n
    if len(data) != size:
        raise RuntimeError(f"{path}: {len(data)} bytes, expected {size} for {n} steps")
    values = np.frombuffer(data, dtype=dtype, count=k * n).reshape(k, n)
    out = {name: values[j].astype(np.float64) for j, name in enumerate(OUTPUTS)}
    out["status"] = np.frombuffer(data, dtype="<u4", offset=k * n * dtype.itemsize).copy()
    return out


def run_image(elf: str | Path, x_meas, x_ref, real: str, workdir: str | Path | None = None,
              timeout: float = 120.0, trace: str | Path | None = None,
              trace_filter: str | None = None) -> PilRun:
    """Run the image over a trajectory (the controller starts with ``virco_init(x_meas[0])``).

    Parameters
    ----------
    elf : path
        From :func:`build_image`.
    x_meas, x_ref : array_like (N,)
        Camera readings and references [m]; rounded to ``real`` as the host ABI would.
    real : {'float', 'double'}
        The folder's real type.
    workdir : path, optional
        Where the input and output files go (default a temporary folder, removed).
    timeout : float
        Seconds before QEMU is killed (a hung target fails instead of blocking).
    trace, trace_filter : optional
        Execution trace file and address filter (see :func:`qemu_command`).

    Raises
    ------
    RuntimeError
        If QEMU exits non-zero (the target's main failed or it faulted) or the output is
        malformed.
    """
    own_tmp = workdir is None
    work = Path(tempfile.mkdtemp(prefix="virco-pil-")) if own_tmp else Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    try:
        n = _write_inputs(work / "pil_in.bin", x_meas, x_ref, real)
        out_file = work / "pil_out.bin"
        out_file.unlink(missing_ok=True)
        # Tracing counts instructions: the stack painting would only slow it down.
        args = ["pil_in.bin", "pil_out.bin"] + (["nopaint"] if trace else [])
        cmd = qemu_command(Path(elf).resolve(), args, trace, trace_filter)
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=work, timeout=timeout)
        seconds = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: exit status {proc.returncode}\n"
                               f"{proc.stdout}{proc.stderr}")
        m = _SUMMARY.search(proc.stdout)
        if not m or int(m.group(1)) != n:
            raise RuntimeError(f"unexpected target output: {proc.stdout!r}")
        return PilRun(outputs=_read_outputs(out_file, n, real), steps=n,
                      state_bytes=int(m.group(2)), step_stack_bytes=int(m.group(3)),
                      seconds=seconds)
    finally:
        if own_tmp:
            shutil.rmtree(work, ignore_errors=True)


def _function_ranges(elf: Path) -> dict[str, tuple[int, int]]:
    text = subprocess.run([cross_tool("nm"), "-S", str(elf)], capture_output=True, text=True,
                          check=True).stdout
    out = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "Tt":
            start = int(parts[0], 16) & ~1  # Thumb bit
            out[parts[3].split(".")[0]] = (start, start + int(parts[1], 16))
    return out


def _libgcc_functions() -> set[str]:
    """Names defined by the target's libgcc (software floating point and other helpers)."""
    lib = subprocess.run([cross_compiler(), *CPU_FLAGS, "-print-libgcc-file-name"],
                         capture_output=True, text=True, check=True).stdout.strip()
    text = subprocess.run([cross_tool("nm"), "--defined-only", lib], capture_output=True,
                          text=True).stdout
    return {line.split()[-1] for line in text.splitlines() if len(line.split()) == 3}


def _trace_filter(ranges: dict[str, tuple[int, int]]) -> str:
    """A ``-dfilter`` covering the controller, its libgcc helpers and ``pil_run``: the trace
    then skips start-up, stdio and semihosting, which are most of the instructions run."""
    libgcc = _libgcc_functions()
    keep = sorted(r for name, r in ranges.items()
                  if name.startswith("virco_") or name == "pil_run" or name in libgcc)
    merged: list[list[int]] = []
    for lo, hi in keep:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return ",".join(f"{lo:#x}..{hi - 1:#x}" for lo, hi in merged)


def count_instructions(elf: str | Path, x_meas, x_ref, real: str,
                       workdir: str | Path | None = None) -> np.ndarray:
    """Guest instructions executed by each ``virco_step`` call on the emulated target.

    A step is counted from its first instruction (the entry address, from ``nm``) up to the
    first instruction executed back in its caller ``pil_run``: the callee's own code and any
    run-time library helper it calls (software double arithmetic) are included, the call and
    the caller's argument set-up are not.

    Returns
    -------
    ndarray of int, shape (N,)
    """
    own_tmp = workdir is None
    work = Path(tempfile.mkdtemp(prefix="virco-trace-")) if own_tmp else Path(workdir)
    try:
        ranges = _function_ranges(Path(elf))
        entry = ranges["virco_step"][0]
        lo, hi = ranges["pil_run"]
        log = work / "exec.log"
        run = run_image(elf, x_meas, x_ref, real, workdir=work, trace=log,
                        trace_filter=_trace_filter(ranges))
        counts = []
        inside = False
        count = 0
        with open(log, encoding="utf-8", errors="replace") as f:
            for line in f:
                m = _TRACE_PC.match(line)
                if not m:
                    continue
                pc = int(m.group(1), 16)
                if inside:
                    if lo <= pc < hi:
                        counts.append(count)
                        inside = False
                    else:
                        count += 1
                elif pc == entry:
                    inside, count = True, 1
        if len(counts) != run.steps:
            raise RuntimeError(f"traced {len(counts)} calls of virco_step, expected {run.steps}")
        return np.array(counts)
    finally:
        if own_tmp:
            shutil.rmtree(work, ignore_errors=True)


_CONDITIONS = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge",
               "lt", "gt", "le")


def _objdump(elf: Path, function: str) -> list[tuple[int, str, str]]:
    text = subprocess.run([cross_tool("objdump"), "-d", f"--disassemble={function}", str(elf)],
                          capture_output=True, text=True, check=True).stdout
    out = []
    for line in text.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\t[0-9a-f ]+\t(\S+)\s*(.*)", line)
        if m and not m.group(2).startswith("."):  # .word: literal pool, not code
            out.append((int(m.group(1), 16), m.group(2), m.group(3)))
    return out


def static_path_lengths(elf: str | Path, function: str = "virco_step") -> dict:
    """Shortest and longest instruction path through a loop-free function, from its code.

    The control-flow graph is built from the disassembly: a conditional branch (``b<cond>``,
    ``cbz``, ``cbnz``) has two successors, ``b`` one, a return (``bx lr``, ``pop {..pc}``,
    ``ldr pc, ...``) none; an instruction under an IT block still executes (as a no-op when its
    condition fails), so it counts either way. A call of one of the firmware's own functions
    (``virco_*``, e.g. its input guard, which is not inlined) counts that function's shortest and
    longest paths, found the same way. On an acyclic graph the longest path is the worst-case
    instruction count of a call: a bound the measured counts must respect.

    Returns
    -------
    dict
        ``instructions`` in the function, ``shortest`` and ``longest`` entry-to-return path
        [instructions], ``calls`` (targets of ``bl``/``blx`` outside the firmware, such as a
        compiler's helpers: their instructions are not in these paths), ``callees`` (the
        firmware's own functions called, whose paths are).

    Raises
    ------
    ValueError
        If the graph has a cycle (a loop: no static bound this way) or a computed branch.
    """
    code = _objdump(Path(elf), function)
    index = {addr: k for k, (addr, _, _) in enumerate(code)}
    succ: list[list[int]] = []
    calls: list[str] = []
    callees: list[str] = []
    low, high = [1] * len(code), [1] * len(code)  # instructions of a node, callees included
    for k, (addr, mnemonic, operands) in enumerate(code):
        base = mnemonic.split(".")[0]
        target = re.search(r"\b([0-9a-f]+) <", operands)
        nxt = [k + 1] if k + 1 < len(code) else []
        if base in ("tbb", "tbh") or (base in ("mov", "add") and operands.startswith("pc,")):
            raise ValueError(f"{function}: computed branch at {addr:#x} ({mnemonic})")
        if base in ("bl", "blx"):
            name = operands.split()[-1]
            if name.startswith("<virco_") and name.endswith(">"):
                inner = static_path_lengths(elf, name[1:-1])
                low[k] += inner["shortest"]
                high[k] += inner["longest"]
                calls.extend(inner["calls"])
                callees.append(name[1:-1])
            else:
                calls.append(name)
            succ.append(nxt)
        elif base == "b" or base in ("cbz", "cbnz") or (
                base[:1] == "b" and base[1:] in _CONDITIONS):
            to = [index[int(target.group(1), 16)]] if target else []
            succ.append(to if base == "b" else to + nxt)
        elif (base.startswith("bx") or "pc" in re.split(r"[,\s{}]+", operands.split("[")[0])
              and base.startswith(("pop", "ldr", "ldm"))):
            conditional = base[-2:] in _CONDITIONS and base not in ("bx",)
            succ.append(nxt if conditional else [])
        else:
            succ.append(nxt)
    n = len(code)
    shortest, longest = [0] * n, [0] * n
    state = [0] * n  # 0 new, 1 on stack, 2 done

    def visit(k: int) -> None:
        stack = [(k, 0)]
        while stack:
            node, i = stack.pop()
            if i == 0:
                if state[node] == 2:
                    continue
                state[node] = 1
            if i < len(succ[node]):
                stack.append((node, i + 1))
                child = succ[node][i]
                if state[child] == 1:
                    raise ValueError(f"{function}: loop at {code[child][0]:#x}")
                if state[child] == 0:
                    stack.append((child, 0))
                continue
            nxt = succ[node]
            shortest[node] = low[node] + (min(shortest[c] for c in nxt) if nxt else 0)
            longest[node] = high[node] + (max(longest[c] for c in nxt) if nxt else 0)
            state[node] = 2

    visit(0)
    return {"instructions": n, "shortest": shortest[0], "longest": longest[0], "calls": calls,
            "callees": callees}


def bit_identical(a: dict, b: dict, real: str) -> dict[str, int]:
    """Number of samples whose bits differ, per output, between two runs of type ``real``."""
    bits = _BITS[real]
    diff = {}
    for name in OUTPUTS:
        x = np.asarray(a[name], dtype=np.float64).astype(_REAL[real]).view(bits)
        y = np.asarray(b[name], dtype=np.float64).astype(_REAL[real]).view(bits)
        diff[name] = int(np.count_nonzero(x != y))
    diff["status"] = int(np.count_nonzero(np.asarray(a["status"]) != np.asarray(b["status"])))
    return diff


def host_library(folder: str | Path) -> Path:
    """The host build of ``folder`` that the target is compared with (cached)."""
    from .firmware import build_shared
    return build_shared(folder, flags=HOST_PIL_FLAGS)
