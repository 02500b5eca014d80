"""``virco generate``: from a device to a self-contained firmware folder.

The folder holds ``virco.h``, ``virco.c`` and ``design.json`` and builds with
``cc -std=c99 -O2 -shared -fPIC DIR/*.c -lm`` and nothing else. Output is deterministic: the same
device and options give byte-identical files; headers carry the parameters and the SHA-256 of
``design.json``, never a timestamp. Nothing is written unless every stage succeeds: the files are
rendered in memory, written to a temporary sibling folder and moved into place.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import jinja2

from .. import __version__
from ..design.control_law import ControlLaw, make_control_law
from ..design.device import Device
from ..design.pid import make_pid_law
from ..design.assurance import Assurance, assess
from ..design.synthesis import Design, make_design
from .casadi_core import generate_core
from .config import CoreConfig, FirmwareConfig
from .numbers import c_literal, round_to

__all__ = ["GeneratedFolder", "LAWS", "render", "write_folder", "move_into_place", "generate",
           "MARKER"]

#: Control laws that can be generated: name -> (title for the file banners, law builder,
#: certified). Every law has the same C ABI, so the harness runs any of them. Only a certified
#: law goes through the robust-stability certificate (``assess``); an uncertified one is a
#: baseline for simulation, neither certified nor refused, and its files say it is not for
#: flashing. A device section named after a law (``[pid]``) configures that law alone and is left
#: out of every other law's files, so retuning a baseline never changes the product's firmware.
LAWS = {
    "virco": ("VIRCO position controller", make_control_law, True),
    "pid": ("PID baseline position controller (simulation only)", make_pid_law, False),
}

#: File whose presence marks a folder as virco output (and so safe to replace).
MARKER = "design.json"

_TEMPLATES = Path(__file__).with_name("templates")


def _environment() -> jinja2.Environment:
    # StrictUndefined: a misspelt variable is an error, not an empty string in shipped C.
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )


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
    # A section named after another law belongs to that law alone (see LAWS).
    return {s: keys for s, keys in device.sections().items()
            if s == controller or s not in LAWS}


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
    # Refuses (CertificateError, a ValueError) before anything is rendered or written.
    assurance = assess(design) if certified else None
    law = make_law(design)
    core = generate_core(law, config.core)
    design_json = _design_json(design, law, config, assurance)
    sha = hashlib.sha256(design_json.encode()).hexdigest()
    env = _environment()
    context = {
        "title": title,
        "controller": config.controller,
        "baseline": None if certified else _BASELINE,
        "tool_version": __version__,
        "casadi_version": ca.__version__,
        "command": command,
        "device_name": device.name,
        "design_sha256": sha,
        "real": config.real,
        "parameters": {s: {k: (repr(v) if isinstance(v, float) else v) for k, v in keys.items()}
                       for s, keys in _sections(device, config.controller).items()},
        "Ts_literal": c_literal(device.Ts, config.real),
        "i_max_literal": c_literal(device.i_max, config.real),
        "status_bits": law.status_bits,
        "constants": [{"name": c.name, "meaning": c.meaning,
                       "literal": c_literal(c.value, config.real)} for c in law.constants],
        "state_names": law.state_names,
        "int_state_names": law.int_state_names,
        "int_constants": [{"name": c.name, "meaning": c.meaning, "value": c.value,
                           "literal": c_literal(float(c.value), config.real)}
                          for c in law.int_constants],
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


def write_folder(folder: GeneratedFolder, out: str | Path) -> Path:
    """Write the files to ``out``, replacing an earlier virco output there, atomically.

    Raises
    ------
    FileExistsError
        If ``out`` exists and is not an earlier virco output folder (no ``design.json``), so a
        mistyped path cannot wipe unrelated files.
    """
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise FileExistsError(f"--out {out}: exists and is not a folder")
        if any(out.iterdir()) and not (out / MARKER).is_file():
            raise FileExistsError(f"--out {out}: folder exists, is not empty and holds no "
                                  f"{MARKER}; refusing to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for name, text in folder.files.items():
            (tmp / name).write_text(text, encoding="utf-8")
        move_into_place(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def move_into_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` with the finished folder ``tmp`` (a sibling of it).

    The old folder is moved aside before the new one takes its name and deleted only after, so
    ``out`` holds either the old complete output or the new one, never a mix.
    """
    os.chmod(tmp, 0o755)
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
        old.rmdir()
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old)
    else:
        tmp.rename(out)


def generate(device: Device, out: str | Path, config: FirmwareConfig = FirmwareConfig(),
             command: str = "virco generate --out DIR") -> GeneratedFolder:
    """Render and write a firmware folder; see :func:`render` and :func:`write_folder`."""
    folder = render(device, config, command)
    write_folder(folder, out)
    return folder
