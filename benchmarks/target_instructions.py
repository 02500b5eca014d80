"""Instructions per ``virco_step`` on the emulated Cortex-M4F (QEMU mps2-an386), as a table.

Every variant runs in the same invocation, on the same recorded closed-loop trajectory (the
paper's load/unload on a 0.02 N/m oocyte, noisy camera, recorded from the host float build), in
the same bare-metal image (``firmware_c/pil/``) built with the factory flags:

* generated float, the default typed core printer (what ships);
* generated float with CasADi's own printer (``CoreConfig(printer='casadi')``), the "before";
* the hand-written controller ``firmware_c/hand/virco_hand.c`` in float (with the constants
  :mod:`virco.harness.runners.hand` writes for it), the baseline: the shortest code the semantics
  allow;
* generated double, to show what software double costs on this FPU.

Counts are guest instructions from the entry of ``virco_step`` to its return, including any
libgcc helper it calls (``harness/runners/pil.py``), and the static shortest/longest path of the
function
where it calls nothing. Instructions are not cycles: on a Cortex-M4F most FPU and integer
instructions take one cycle, loads two, and a taken branch two to four.

Usage::

    python benchmarks/target_instructions.py [--steps N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path


from virco.codegen.config import CoreConfig, FirmwareConfig
from virco.codegen.generate import generate
from virco.design.device import default_device_path, load_device
from virco.harness.runners import pil
from virco.harness.world.camera import Camera
from virco.harness.runners.firmware import BuildError, Firmware
from virco.harness.experiments.scenarios import load_unload
from virco.harness.runners.target import cross_build

ROOT = Path(__file__).resolve().parent.parent
HAND = ROOT / "firmware_c" / "hand" / "virco_hand.c"
BASELINE = "hand-written float"


def _controller_bytes(folder: Path, sources: tuple[Path, ...] | None, work: Path) -> int:
    """Flash of the controller alone, as ``virco cross`` measures it (harness/runners/target.py):
    for
    the hand-written one, its source stands in for virco.c next to the same virco.h."""
    if sources:
        alt = work / "hand_folder"
        shutil.copytree(folder, alt, dirs_exist_ok=True)
        shutil.copyfile(sources[0], alt / "virco.c")
        folder = alt
    return cross_build(folder)["flash"]["bytes"]


def variants(work: Path, device) -> dict[str, tuple[Path, tuple[Path, ...] | None]]:
    """name -> (generated folder for virco.h/design.json, controller sources or None)."""
    out = {}
    for name, config in (("generated float", FirmwareConfig(CoreConfig("float"))),
                         ("generated float, CasADi printer",
                          FirmwareConfig(CoreConfig("float", printer="casadi"))),
                         ("generated double", FirmwareConfig(CoreConfig("double")))):
        folder = work / name.replace(" ", "_").replace(",", "")
        generate(device, folder, config)
        out[name] = (folder, None)
    # The yardstick of the benchmarks (harness/runners/hand.py writes its constants from
    # design.json).
    try:
        from virco.harness.runners.hand import hand_folder
    except ImportError:
        hand_folder = None
    if hand_folder is not None and HAND.is_file():
        folder = hand_folder(out["generated float"][0], work / "hand_float")
        out[BASELINE] = (folder, (folder / HAND.name,))
    return out


def measure(steps: int) -> list[dict]:
    device = load_device(default_device_path())
    rows = []
    with tempfile.TemporaryDirectory(prefix="virco-bench-") as tmp:
        work = Path(tmp)
        todo = variants(work, device)
        host = Firmware(todo["generated float"][0])
        trace = load_unload(host, device, 0.02, camera=Camera(seed=5, latency=1)).trace
        xm, xr = trace["x_meas"][:steps], trace["x_ref"][:steps]
        for name, (folder, sources) in todo.items():
            real = json.loads((folder / "design.json").read_text())["real"]
            try:
                elf = pil.build_image(folder, work / f"img_{len(rows)}", controller=sources)
            except BuildError as exc:
                print(f"{name}: build failed, skipped\n{exc}", file=sys.stderr)
                continue
            counts = pil.count_instructions(elf, xm, xr, real)
            run = pil.run_image(elf, trace["x_meas"], trace["x_ref"], real)
            try:
                paths = pil.static_path_lengths(elf, "virco_step")
            except ValueError:
                paths = None
            rows.append({
                "variant": name, "real": real, "steps": int(counts.size),
                "mean": float(counts.mean()), "min": int(counts.min()), "max": int(counts.max()),
                "longest_path": paths["longest"] if paths and not paths["calls"] else None,
                "controller_bytes": _controller_bytes(folder, sources, work),
                "step_stack_bytes": run.step_stack_bytes,
                "qemu_seconds": run.seconds, "qemu_steps": run.steps,
            })
    base = next((r for r in rows if r["variant"] == BASELINE), None)
    for r in rows:
        r["vs_baseline"] = r["mean"] / base["mean"] if base else None
    return rows


def format_table(rows: list[dict]) -> str:
    head = (f"{'variant':<34} {'instr/step':>10} {'min':>6} {'max':>6} {'worst path':>10} "
            f"{'vs hand':>8} {'flash B':>7} {'stack B':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        worst = str(r["longest_path"]) if r["longest_path"] is not None else "calls"
        ratio = f"{r['vs_baseline']:.2f}x" if r["vs_baseline"] is not None else "-"
        lines.append(f"{r['variant']:<34} {r['mean']:>10.1f} {r['min']:>6} {r['max']:>6} "
                     f"{worst:>10} {ratio:>8} {r['controller_bytes']:>7} "
                     f"{r['step_stack_bytes']:>7}")
    r0 = rows[0]
    lines.append(f"(counted over {r0['steps']} closed-loop steps; a full run of "
                 f"{r0['qemu_steps']} steps takes {r0['qemu_seconds']:.2f} s in QEMU)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500,
                        help="closed-loop steps to trace per variant (default 500)")
    parser.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = parser.parse_args(argv)
    rows = measure(args.steps)
    print(format_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
