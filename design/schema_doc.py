"""``docs/device-file.md``, generated from :data:`virco.design.device.SCHEMA`.

``python -m virco.design.schema_doc docs/device-file.md`` rewrites the page (without an argument
it prints it); ``tests/test_schema_doc.py`` fails when the page and the schema differ.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .device import CROSS_RULES, SCHEMA, Field, default_device_path, load_device

__all__ = ["markdown", "REFRESH", "main"]

#: The command that refreshes the page, from the repository's root.
REFRESH = "python -m virco.design.schema_doc docs/device-file.md"


def _number(v) -> str:
    return repr(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else f'"{v}"'


def _range(f: Field) -> str:
    if f.choices:
        return "one of " + ", ".join(f"`{c}`" for c in f.choices)
    if f.lo is None:
        return "-"
    unit = "" if f.unit == "-" else f" {f.unit}"
    if f.integer:
        return f"[{int(f.lo)}, {int(f.hi)}]{unit}"
    return f"[{f.lo:g}, {f.hi:g}]{unit}"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown() -> str:
    """The page, deterministic text."""
    lines = [
        "# The device file",
        "",
        f"<!-- Generated from SCHEMA in design/device.py; do not edit. Refresh: {REFRESH} -->",
        "",
        "A device file is TOML: the identified parameters of one EggSense indenter and its VIRCO",
        "tuning, in SI units, named by the paper's symbols. `virco generate --device FILE` reads "
        "it;",
        "`--set KEY=VALUE` overrides one key on the command line, `--w0 W` the observer's setting.",
        "",
        "* A key without a default is required; a file with exactly the required keys is "
        "complete.",
        "* Unknown sections and keys are refused, so that a typo cannot be silently ignored.",
        "* Every value must keep its **rule** (a law of physics or of the firmware) and lie in its",
        "  **plausible range** (what an EggSense indenter can have). A value outside the range is",
        "  refused in one line, with a hint when it looks like a unit slip: `i_max = 2000` reads",
        "  \"controller.i_max = 2000.0 A is outside the plausible range [0.01, 20] A; did you "
        "type mA",
        "  (2000 mA = 2 A)?\"; `Ts = 1.0` suggests ms, `m = 8` mg, `x_u = 120` µm.",
        "* Then `virco generate` proves the design before it writes anything: the robust-stability",
        "  certificate (`[certificate]`) and the hold check (the firmware's arithmetic in a "
        "nonlinear",
        "  closed loop on the nominal plant, coils saturating, readings with the sub-pixel",
        "  tracker's noise, holding the stiffest certified oocyte 10 µm deep); see",
        "  `docs/design.md`.",
        "",
    ]
    sections: dict[str, list[Field]] = {}
    for f in SCHEMA:
        sections.setdefault(f.section, []).append(f)
    for section, fields in sections.items():
        lines += [f"## [{section}]", "",
                  "| key | unit | default | rule | plausible range | meaning |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for f in fields:
            default = ("required" if f.required else "none (optional)" if f.default is None
                       else f"`{_number(f.default)}`")
            lines.append(f"| `{f.key}` | {_cell(f.unit)} | {default} | {_cell(f.rule)} | "
                         f"{_cell(_range(f))} | {_cell(f.meaning)} |")
        lines.append("")
    lines += ["## Rules between keys", ""]
    lines += [f"* {rule}" for _, _, rule in CROSS_RULES]
    table1 = load_device(default_device_path())
    lines += ["", "## A complete file", "", "The required keys alone, with the values of the "
              f"default device (`{default_device_path().name}`, the paper's Table I); every "
              "other key takes its default:", "", "```toml"]
    for section, fields in sections.items():
        required = [f for f in fields if f.required]
        if not required:
            continue
        lines.append(f"[{section}]")
        lines += [f"{f.key} = {_number(table1.values[f.name])}  # [{f.unit}] "
                  f"{f.meaning.split(':')[0].split(',')[0]}" for f in required]
        lines.append("")
    lines[-1:] = ["```", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) > 1 or (args and args[0].startswith("-")):
        print("usage: python -m virco.design.schema_doc [PAGE.md]", file=sys.stderr)
        return 2
    text = markdown()
    if not args:
        sys.stdout.write(text)
        return 0
    Path(args[0]).write_text(text, encoding="utf-8")
    print(f"wrote {args[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
