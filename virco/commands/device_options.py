"""Options shared by the subcommands that take a device: ``--device``, ``--w0``, ``--set``."""

from __future__ import annotations

import argparse
import math

from ..design.device import SCHEMA, Device, DeviceError, default_device_path, load_device

__all__ = ["add_device_arguments", "bundled_devices", "device_file", "device_from_args",
           "device_help", "override_words", "set_help"]


def bundled_devices() -> dict:
    """Name -> path of the device files installed with virco (the paper's Table I first)."""
    folder = default_device_path().parent
    paths = sorted(folder.glob("*.toml"), key=lambda p: (p != default_device_path(), p.name))
    return {p.stem: p for p in paths}


def device_file(text: str):
    """The device file a ``--device`` value names: a path, or the name of a bundled device
    (``eggsense_table1``) when no file of that name is there."""
    from pathlib import Path

    path = Path(text)
    if not path.exists() and "/" not in text and path.suffix != ".toml":
        bundled = bundled_devices().get(text)
        if bundled is not None:
            return bundled
    return path


def device_help() -> str:
    """The help of ``--device``, one text for every command that takes it."""
    return ("device file (TOML, SI units), or the name of a bundled one (virco device list); "
            f"default: the paper's Table I ({default_device_path().stem})")


def set_help() -> str:
    """The help of ``--set``, one text for every command that takes it."""
    return ("override any device parameter by key (repeatable): "
            + ", ".join(f.key for f in SCHEMA))


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", metavar="FILE", help=device_help())
    parser.add_argument("--w0", type=float, metavar="W",
                        help="override observer.w0, the GeLESO setting parameter [rad/s]")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=set_help())


def _parse_override(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise DeviceError(f"--set {text!r}: expected KEY=VALUE")
    field = next((f for f in SCHEMA if f.key == key), None)
    if field is None:
        raise DeviceError(f"--set {text!r}: unknown parameter {key!r}; known: "
                          f"{', '.join(f.key for f in SCHEMA)}")
    if field.choices or field.pattern:
        return key, value.strip()
    try:
        number = float(value)
    except ValueError:
        raise DeviceError(f"--set {key}={value[:40]!r}: must be a number [{field.unit}]") from None
    if not math.isfinite(number):
        shown = value if len(value) <= 40 else f"{value[:20]}...({len(value)} characters)"
        raise DeviceError(f"--set {key}={shown}: must be a finite number [{field.unit}] "
                          f"({field.rule})")
    return key, number


def device_from_args(args: argparse.Namespace) -> Device:
    """The device of ``--device`` (or the default) with ``--set`` and ``--w0`` applied."""
    device = load_device(device_file(args.device) if args.device else default_device_path())
    given = {}  # key -> the option that set it, as typed
    for text in args.set:
        key, _ = _parse_override(text)
        given[key] = f"--set {text}"
    overrides = dict(_parse_override(t) for t in args.set)
    if args.w0 is not None:
        overrides["w0"] = args.w0
        given["w0"] = f"--w0 {args.w0!r}"
    try:
        return device.with_overrides(**overrides) if overrides else device
    except DeviceError as exc:
        raise override_error(exc, device, given) from None


def override_error(exc: DeviceError, device: Device, given: dict[str, str]) -> DeviceError:
    """A device rule broken by an override, named by the option that set the value (not by the
    device file, which holds another value): ``--set i_max=2000: controller.i_max = ...``."""
    import re

    text = str(exc)
    prefix = f"{device.source} (overridden): "
    if not text.startswith(prefix):
        return exc
    rest = text[len(prefix):]
    m = re.match(r"(?:\w+\.)?(\w+) ", rest)
    if m and m.group(1) in given:
        return DeviceError(f"{given[m.group(1)]}: {rest}")
    return DeviceError(f"{device.source} with {', '.join(given.values())}: {rest}")


def override_words(args: argparse.Namespace) -> list[str]:
    """The device options as command-line words, to print a regeneration command."""
    words = []
    if args.device:
        words += ["--device", args.device]
    for text in args.set:
        words += ["--set", text]
    if args.w0 is not None:
        words += ["--w0", repr(args.w0)]
    return words
