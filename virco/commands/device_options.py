"""Options shared by the subcommands that take a device: ``--device``, ``--w0``, ``--set``."""

from __future__ import annotations

import argparse

from ..design.device import SCHEMA, Device, DeviceError, default_device_path, load_device

__all__ = ["add_device_arguments", "device_from_args", "override_words"]


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", metavar="FILE",
                        help="device file (TOML, SI units); default: the paper's Table I "
                             f"({default_device_path().name})")
    parser.add_argument("--w0", type=float, metavar="W",
                        help="override observer.w0, the GeLESO setting parameter [rad/s]")
    keys = ", ".join(f.key for f in SCHEMA)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override any device parameter by key (repeatable): {keys}")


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
        return key, float(value)
    except ValueError:
        raise DeviceError(f"--set {key}={value!r}: must be a number [{field.unit}]") from None


def device_from_args(args: argparse.Namespace) -> Device:
    """The device of ``--device`` (or the default) with ``--set`` and ``--w0`` applied."""
    device = load_device(args.device or default_device_path())
    overrides = dict(_parse_override(t) for t in args.set)
    if args.w0 is not None:
        overrides["w0"] = args.w0
    return device.with_overrides(**overrides) if overrides else device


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
