"""``virco generate``: from a device to a self-contained firmware folder.

The folder holds ``virco.h``, ``virco.c`` and ``design.json`` and builds with
``cc -std=c99 -O2 -shared -fPIC DIR/*.c -lm`` and nothing else. Output is deterministic: the same
device and options give byte-identical files; headers carry the parameters and the SHA-256 of
``design.json``, never a timestamp. Nothing is written unless every stage succeeds: the files are
rendered in memory, written to a temporary sibling folder and exchanged with the old one in one
step, and an existing folder is replaced only if virco wrote it (:mod:`virco.outputs`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # for the annotations; imported where used (see _environment)
    import jinja2

from .. import __version__
from ..outputs import replace_folder
from ..design.control_law import ControlLaw, make_control_law, rejected_readings
from ..design.device import Device, device_from_mapping
from ..design.assurance import Assurance, Attempt, start_assessment
from ..design.synthesis import Design, make_design
from .c_text import UserText, install_filters
from .casadi_core import generate_core
from .config import FirmwareConfig
from .numbers import c_literal, round_to

__all__ = ["GeneratedFolder", "LAWS", "render", "write_folder", "generate", "device_of"]


def _make_pid_law(design: Design) -> ControlLaw:
    from ..design.pid import make_pid_law  # imported by the baseline's generate alone

    return make_pid_law(design)


#: Control laws that can be generated: name -> (title for the file banners, law builder,
#: certified). Every law has the same C ABI, so the harness runs any of them. Only a certified
#: law goes through the robust-stability certificate (``assess``); an uncertified one is a
#: baseline for simulation, neither certified nor refused, and its files say it is not for
#: flashing. A device section named after a law (``[pid]``) configures that law alone and is left
#: out of every other law's files, so retuning a baseline never changes the product's firmware.
LAWS = {
    "virco": ("VIRCO position controller", make_control_law, True),
    "pid": ("PID baseline position controller (simulation only)", _make_pid_law, False),
}

_TEMPLATES = Path(__file__).with_name("templates")


def _environment() -> jinja2.Environment:
    import jinja2  # here, not at import: render imports it while the radii are computed

    # StrictUndefined: a misspelt variable is an error, not an empty string in shipped C.
    # The bytecode cache (Jinja's own, a private per-user folder in the temporary directory,
    # keyed by each template's checksum) spares every generate compiling the templates again:
    # a fifth of its work.
    # install_filters: text a user controls comes as UserText, which only the c_comment and
    # c_string filters print (codegen/c_text.py); unfiltered, rendering fails.
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
        bytecode_cache=jinja2.FileSystemBytecodeCache(),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )
    install_filters(env)
    return env


@dataclasses.dataclass(frozen=True)
class GeneratedFolder:
    """The rendered files (name -> text) and what they were made from."""

    files: dict[str, str]
    design: Design
    law: ControlLaw
    config: FirmwareConfig
    assurance: Assurance | None = None

    @property
    def design_json(self) -> dict:
        return json.loads(self.files["design.json"])

    def __repr__(self) -> str:
        proof = ("certified, holds" if self.assurance is not None
                 else "baseline, not certified")
        return (f"GeneratedFolder({', '.join(sorted(self.files))}: {self.config.controller}, "
                f"{self.config.real}, device {self.design.device.name!r}, "
                f"w0 = {self.design.device.w0:g} rad/s, {proof})")


def _design_json(design: Design, law: ControlLaw, config: FirmwareConfig,
                 assurance: Assurance | None = None) -> str:
    dev = design.device
    doc = {
        "tool": {"name": "virco", "version": __version__, "casadi": ca.__version__},
        "device": {"name": dev.name, **_sections(dev, config.controller)},
        "real": config.real,
        "controller": config.controller,
        **({} if LAWS[config.controller][2] else {"baseline": _BASELINE}),
        "derived": design.to_json(),
        "parameter_table": [
            {"name": c.name, "value": c.value, "as_real": round_to(c.value, config.real),
             "meaning": c.meaning}
            for c in law.constants
        ],
        "state": list(law.state_names),
        "int_state": list(law.int_state_names),
        # docs/firmware.md, "State bounds": each state's bound and why the step keeps it.
        "state_bounds": [b.to_json() for b in law.state_bounds],
        "int_table": [{"name": c.name, "value": c.value, "meaning": c.meaning}
                      for c in law.int_constants],
        "status_bits": {name: {"bit": bit, "meaning": meaning}
                        for name, (bit, meaning) in law.status_bits.items()},
    }
    if assurance is not None:
        doc.update(assurance.to_json())  # certificate, margins, noise
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


#: What an uncertified law's files say about themselves.
_BASELINE = ("NOT FOR FLASHING: a baseline controller for simulation and comparison only. It is "
             "not certified (the robust-stability certificate covers VIRCO alone); it is "
             "designed for one oocyte stiffness, and with the default [pid] tuning the free "
             "indenter (out of contact) is unstable under it.")


def _sections(device: Device, controller: str) -> dict:
    # A section named after another law belongs to that law alone (see LAWS). An optional key
    # without a default (device.serial) that is not set is left out, and so is its section.
    sections = {s: {k: v for k, v in keys.items() if v is not None}
                for s, keys in device.sections().items() if s == controller or s not in LAWS}
    return {s: keys for s, keys in sections.items() if keys}


def device_of(design_json: dict, source: str = "design.json") -> Device:
    """The :class:`Device` a firmware folder was generated for, from its ``design.json``
    (parsed): every key of the device file, validated again (``source`` names it in errors)."""
    sections = dict(design_json["device"])
    name = sections.pop("name")
    return device_from_mapping(sections, name=name, source=source)


def render(device: Device, config: FirmwareConfig = FirmwareConfig(),
           command: str = "virco generate --out DIR") -> GeneratedFolder:
    """Render the firmware folder in memory.

    Parameters
    ----------
    device : Device
        A validated device.
    config : FirmwareConfig
    command : str
        The command that regenerates these files, printed in their headers.
    """
    if config.controller not in LAWS:
        raise ValueError(f"controller {config.controller!r}: must be one of {', '.join(LAWS)}")
    title, make_law, certified = LAWS[config.controller]
    design = make_design(device)
    # The assurance's spectral radii (most of its work) are computed in threads from here on,
    # while the firmware functions are built and printed (design/spectral.py).
    pending = start_assessment(design) if certified else None
    try:
        env = _environment()
        law = make_law(design)
        core = Attempt(generate_core, law, config.core)
        # Refuses (CertificateError, HoldError, LimitError: ValueErrors) before anything is
        # rendered to a file or written, and before the printed core is used.
        assurance = pending.finish(law) if certified else None
    finally:
        if pending is not None:
            pending.cancel()
    core = core.value()
    design_json = _design_json(design, law, config, assurance)
    sha = hashlib.sha256(design_json.encode()).hexdigest()
    context = {
        "title": title,
        "controller": config.controller,
        "baseline": None if certified else _BASELINE,
        "tool_version": __version__,
        "casadi_version": ca.__version__,
        # Text a user controls (paths in the command, the device's name, its serial): UserText.
        "command": UserText(command),
        "device_name": UserText(device.name),
        "serial": None if device.serial is None else UserText(device.serial),
        "design_sha256": sha,
        "real": config.real,
        "parameters": {s: {k: (UserText(v) if isinstance(v, str) else repr(v))
                           for k, v in keys.items()}
                       for s, keys in _sections(device, config.controller).items()},
        "Ts_literal": c_literal(device.Ts, config.real),
        "i_max_literal": c_literal(device.i_max, config.real),
        "status_bits": law.status_bits,
        "constants": [{"name": c.name, "meaning": c.meaning,
                       "literal": c_literal(c.value, config.real)} for c in law.constants],
        "state_names": law.state_names,
        "n_law_state": law.n_law_state,
        "has_eslkf": law.eslkf is not None,
        "has_bounds": law.bounds is not None,
        "int_state_names": law.int_state_names,
        "int_constants": [{"name": c.name, "meaning": c.meaning, "value": c.value,
                           "literal": c_literal(float(c.value), config.real)}
                          for c in law.int_constants],
        "view": _view_literals(law, config.real),
        "core": core.text,
        "core_printer": core.printer,
        "body": core.body,
    }
    files = {}
    for name in ("virco.h", "virco.c"):
        template = f"{name}.j2"
        files[name] = env.get_template(template).render(filename=name, template=template,
                                                        **context)
    files["design.json"] = design_json
    return GeneratedFolder(files=files, design=design, law=law, config=config,
                           assurance=assurance)


def _view_literals(law, real: str) -> dict | None:
    """The C literals of the two values that bound what the core is given, below and above the
    field of view it accepts (:func:`rejected_readings`)."""
    if law.view is None:
        return None
    lo, hi = law.view
    below, above = rejected_readings(lo, hi)
    as_real = np.float32 if real == "float" else np.float64
    if not as_real(below) < as_real(lo) <= as_real(hi) < as_real(above):
        raise AssertionError(f"the rejected readings {below!r}, {above!r} are not outside "
                             f"[{lo!r}, {hi!r}] in {real}")
    return {"below": c_literal(below, real), "above": c_literal(above, real)}


def write_folder(folder: GeneratedFolder, out: str | Path, option: str = "--out") -> Path:
    """Write the files to ``out``, replacing an earlier virco output there, atomically.

    The folder gets virco's record of what it wrote (:data:`virco.outputs.RECORD`); an existing
    ``out`` is replaced only if it holds exactly such files (:func:`virco.outputs.replace_folder`).

    Raises
    ------
    OutputError
        If ``out`` is not provably an earlier virco output, or cannot be written; naming the
        first file that is not virco's, so a mistyped path cannot wipe unrelated files.
    """
    return replace_folder(out, folder.files, option)


def generate(device: Device, out: str | Path, config: FirmwareConfig = FirmwareConfig(),
             command: str = "virco generate --out DIR") -> GeneratedFolder:
    """Render and write a firmware folder; see :func:`render` and :func:`write_folder`."""
    folder = render(device, config, command)
    write_folder(folder, out)
    return folder
