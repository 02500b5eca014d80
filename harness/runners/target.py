"""Cross build of a generated firmware folder for the Cortex-M4F and its flash/RAM/stack report.

The controller is compiled exactly as the factory builds it (:data:`TARGET_FLAGS`: the README's
``-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2``, C99, warnings as errors) and
linked alone with ``--gc-sections``, rooted at the ``virco_*`` ABI, so the image holds exactly what
a firmware that calls the controller gets: its code, its constants and any run-time library helper
it needs (software double arithmetic, for a ``double`` build). Then

* flash = ``.text`` + ``.rodata`` + ``.data`` of that image (``arm-none-eabi-size -A``),
* RAM = the controller's state, ``sizeof(virco_t)`` on the target (read from the size of a probe
  object, ``arm-none-eabi-nm -S``), plus static data (none: the controller has no globals),
* stack = the deepest call chain from each ABI function, summed from GCC's ``-fstack-usage``
  frames along its ``-fcallgraph-info`` call graph. A call to a function outside the unit (a
  libgcc helper) has no frame size there; the report then says the figure is incomplete.

The PIL image (:mod:`virco.harness.runners.pil`) measures the stack actually used by one step, which
checks this static figure from the other side.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from .firmware import BuildError, WARNING_FLAGS

__all__ = ["CPU_FLAGS", "TARGET_FLAGS", "FLOAT_WARNINGS", "BUDGET", "ABI", "CROSS_CC",
           "cross_compiler", "cross_tool", "compile_flags", "cross_build", "format_report"]

#: The Cortex-M4F with its single-precision FPU, hard-float calling convention.
CPU_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
#: The factory build. ``-ffp-contract=off``: no fused multiply-add, so the target computes the same
#: roundings as the host build the PIL test compares it with (C99 mode implies it for GCC; stated
#: so that no other default can change it). Separate sections let the linker drop what no ABI
#: function reaches. ``-fno-tree-pre -fno-reorder-blocks``: the generated step is straight-line
#: code of selects, which partial-redundancy elimination and block reordering only duplicate
#: (with them the default float step took 4344 B of flash and 128 B of stack, without them
#: 3940 B and 120 B; the arithmetic, and so the PIL comparison, is the same). Jump threading
#: duplicates them too: with the frozen-camera probe the step took 4256 B with it, 3600 B
#: without (-Os: 3872 B, but 144 B of stack). If-conversion turns the selects' short branches
#: into IT blocks whose both sides execute: with the input guard it took the float step to
#: 4076 B and 739 instructions a step, without it 3956 B and 696 (stack 128 B either way; a
#: device with x_u != 0, 4108 B with it, over budget). ``-fno-tree-loop-distribute-patterns``:
#: no call to a memcpy that a bare-metal image without libc does not have.
TARGET_FLAGS = CPU_FLAGS + ("-O2", "-fno-tree-pre", "-fno-reorder-blocks", "-fno-thread-jumps",
                            "-fno-if-conversion",
                            "-fno-tree-loop-distribute-patterns", "-std=c99",
                            "-ffp-contract=off", "-ffunction-sections", "-fdata-sections")
#: A float build must not promote to double anywhere (software double on this FPU).
FLOAT_WARNINGS = ("-Wdouble-promotion", "-Wfloat-conversion")
#: The Cortex-M4F budget [bytes] (README, "On the microcontroller"), each an upper bound that may
#: be reached: controller code + constants, state, stack of one step. (Re-acquisition, the state
#: bounds and the limit's hysteresis took the default float firmware past 3 KiB, 96 B and 100 B.)
BUDGET = {"flash": 4096, "state": 128, "step_stack": 128}
#: The exported functions of the firmware ABI (docs/firmware.md): the roots of the size image.
ABI = ("virco_size", "virco_init", "virco_step", "virco_virtual_input",
       "virco_position_estimate", "virco_force_estimate", "virco_force_eslkf", "virco_status")
#: Default cross compiler (override with the environment variable ``CROSS_CC``).
CROSS_CC = "arm-none-eabi-gcc"

_PROBE = "#include \"virco.h\"\nchar virco_sizeof_probe[sizeof(virco_t)];\n"
_FLASH_SECTIONS = (".text", ".rodata", ".data", ".ARM.exidx", ".ARM.extab")
_RAM_SECTIONS = (".data", ".bss")


def cross_compiler() -> str:
    """The cross compiler's command name."""
    return os.environ.get("CROSS_CC", CROSS_CC)


def cross_tool(name: str) -> str:
    """A binutils program of the cross toolchain (``size``, ``nm``, ``objdump``), named like the
    compiler: ``arm-none-eabi-gcc`` gives ``arm-none-eabi-nm``."""
    cc = cross_compiler()
    return (cc[: -len("gcc")] if cc.endswith("gcc") else "arm-none-eabi-") + name


def _run(cmd: list[str], cwd: Path | None = None) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(map(str, cmd))}\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def compile_flags(real: str) -> tuple[str, ...]:
    """Compiler flags of the target build for a folder of real type ``real``."""
    warnings = WARNING_FLAGS + (FLOAT_WARNINGS if real == "float" else ())
    return TARGET_FLAGS + warnings


def _section_sizes(elf: Path) -> dict[str, int]:
    out = {}
    for line in _run([cross_tool("size"), "-A", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = out.get(parts[0], 0) + int(parts[1])
    return out


def _symbols(elf: Path) -> dict[str, tuple[str, int]]:
    """name -> (nm type letter, size) of every sized symbol; aliases of one address (libgcc's
    ``__aeabi_dadd = __adddf3``) are one entry, named ``alias1=alias2``."""
    by_address: dict[tuple[int, str], tuple[list[str], int]] = {}
    for line in _run([cross_tool("nm"), "-S", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 4:
            names, _ = by_address.setdefault((int(parts[0], 16), parts[2]), ([], int(parts[1], 16)))
            names.append(parts[3])
    return {"=".join(sorted(names)): (kind, size)
            for (_, kind), (names, size) in by_address.items()}


def _stack_frames(su: Path) -> dict[str, tuple[int, str]]:
    """function -> (frame bytes, qualifier) from a ``-fstack-usage`` file."""
    frames = {}
    for line in su.read_text().splitlines():
        where, size, qualifier = line.rsplit("\t", 2)
        name = where.rsplit(":", 1)[-1].split(".")[0]  # strips .constprop.0 / .isra.0
        frames[name] = (int(size), qualifier)
    return frames


def _call_graph(ci: Path) -> dict[str, set[str]]:
    """caller -> callees from a ``-fcallgraph-info=su`` file (VCG format)."""
    graph: dict[str, set[str]] = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci.read_text()):
        src, dst = (s.rsplit(":", 1)[-1].split(".")[0] for s in m.groups())
        graph.setdefault(src, set()).add(dst)
    return graph


def _deepest(fn: str, frames, graph, seen=()) -> tuple[int, list[str]]:
    """Worst-case stack [bytes] of a call from ``fn`` down, and the callees without a frame."""
    own, qualifier = frames.get(fn, (0, "unknown"))
    unknown = [] if fn in frames and qualifier == "static" else [fn]
    below = 0
    for callee in sorted(graph.get(fn, ())):
        if callee in seen or callee == fn:
            unknown.append(f"{callee} (recursion)")
            continue
        depth, missing = _deepest(callee, frames, graph, seen + (fn,))
        below = max(below, depth)
        unknown += missing
    return own + below, sorted(set(unknown))


def _version(cc: str) -> str:
    return _run([cc, "--version"]).splitlines()[0]


def cross_build(folder: str | Path, workdir: str | Path | None = None) -> dict:
    """Build ``folder`` for the Cortex-M4F and measure it.

    Parameters
    ----------
    folder : path
        A folder written by ``virco generate``.
    workdir : path, optional
        Where the objects go (kept); default a temporary folder (removed).

    Returns
    -------
    dict
        The build report (JSON-serialisable): compiler and flags, ``flash`` (total and per
        symbol), ``ram`` (state and static), ``stack`` (per ABI function, with
        ``complete`` false if a callee's frame is unknown), ``undefined`` (symbols the object
        needs from libraries: none for a float build), ``budget`` and ``within_budget``.

    Raises
    ------
    BuildError
        If the compiler rejects the code, including any warning (``-Werror``).
    """
    folder = Path(folder).resolve()
    design = json.loads((folder / "design.json").read_text())
    real = design["real"]
    cc = cross_compiler()
    own_tmp = workdir is None
    work = Path(tempfile.mkdtemp(prefix="virco-cross-")) if own_tmp else Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    try:
        flags = compile_flags(real)
        obj = work / "virco.o"
        _run([cc, *flags, "-fstack-usage", "-fcallgraph-info=su", "-I", str(folder), "-c",
              str(folder / "virco.c"), "-o", str(obj)], cwd=work)
        undefined = sorted(_run([cross_tool("nm"), "-u", str(obj)]).split()[1::2])

        # The controller alone, rooted at the ABI; libgcc supplies any software-float helper.
        elf = work / "controller.elf"
        roots = [f"-Wl,--undefined={name}" for name in ABI]
        _run([cc, *CPU_FLAGS, "-nostdlib", "-Wl,--gc-sections", f"-Wl,--entry={ABI[2]}",
              *roots, str(obj), "-lgcc", "-o", str(elf), f"-Wl,-Map={work / 'controller.map'}"],
             cwd=work)
        sections = _section_sizes(elf)
        symbols = _symbols(elf)
        functions = {name: size for name, (kind, size) in symbols.items() if kind in "Tt"}
        constants = {name: size for name, (kind, size) in symbols.items() if kind in "Rr"}

        probe = work / "probe.c"
        probe.write_text(_PROBE)
        _run([cc, *flags, "-I", str(folder), "-c", str(probe), "-o", str(work / "probe.o")])
        state = _symbols(work / "probe.o")["virco_sizeof_probe"][1]

        frames = _stack_frames(work / "virco.su")
        graph = _call_graph(work / "virco.ci")
        stack = {}
        for name in ABI:
            depth, unknown = _deepest(name, frames, graph)
            stack[name] = {"bytes": depth, "complete": not unknown, "unknown_callees": unknown}
    finally:
        if own_tmp:
            shutil.rmtree(work, ignore_errors=True)

    flash = sum(sections.get(s, 0) for s in _FLASH_SECTIONS)
    ram_static = sum(sections.get(s, 0) for s in _RAM_SECTIONS)
    report = {
        "target": "Cortex-M4F (ARMv7E-M, FPv4-SP-D16, hard-float ABI)",
        "folder": str(folder),
        "device": design["device"]["name"],
        "real": real,
        "design_sha256": hashlib.sha256((folder / "design.json").read_bytes()).hexdigest(),
        "compiler": _version(cc),
        "flags": list(flags),
        "flash": {"bytes": flash, "sections": {s: sections[s] for s in _FLASH_SECTIONS
                                               if s in sections},
                  "functions": dict(sorted(functions.items())),
                  "constants": dict(sorted(constants.items()))},
        "ram": {"state_bytes": state, "static_bytes": ram_static},
        "stack": stack,
        "undefined": undefined,
        "budget": dict(BUDGET),
    }
    step = stack["virco_step"]
    report["within_budget"] = {
        "flash": flash <= BUDGET["flash"],
        "state": state + ram_static <= BUDGET["state"],
        "step_stack": step["complete"] and step["bytes"] <= BUDGET["step_stack"],
    }
    return report


def format_report(report: dict) -> str:
    """The report as a few human-readable lines against the budget."""
    def verdict(ok):
        return "ok" if ok else "OVER BUDGET"
    ok = report["within_budget"]
    step = report["stack"]["virco_step"]
    lines = [
        f"{report['folder']}: {report['device']}, {report['real']}, {report['target']}",
        f"  compiler  {report['compiler']}",
        f"  flash     {report['flash']['bytes']:5d} B  (budget <= {report['budget']['flash']} B: "
        f"code + constants)  {verdict(ok['flash'])}",
        f"  RAM       {report['ram']['state_bytes']:5d} B  (budget <= {report['budget']['state']} "
        f"B: sizeof(virco_t); static data {report['ram']['static_bytes']} B)  "
        f"{verdict(ok['state'])}",
        f"  stack     {step['bytes']:5d} B  (budget <= {report['budget']['step_stack']} B: "
        f"virco_step and its callees"
        + ("" if step["complete"] else f"; frames unknown for {', '.join(step['unknown_callees'])}")
        + f")  {verdict(ok['step_stack'])}",
    ]
    biggest = sorted(report["flash"]["functions"].items(), key=lambda kv: -kv[1])[:6]
    lines.append("  largest   " + ", ".join(f"{n} {s} B" for n, s in biggest))
    if report["undefined"]:
        lines.append("  needs     " + " ".join(report["undefined"]))
    return "\n".join(lines)
