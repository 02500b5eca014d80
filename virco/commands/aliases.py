"""Old spellings of options, kept working but not shown in ``--help``.

One option name for one thing (``--firmware DIR``, ``--json FILE``, hyphens throughout); what a
user's script typed before still works: each old spelling is an option of its own that stores
into the new one's destination, with its help suppressed.
"""

from __future__ import annotations

import argparse

__all__ = ["hidden_alias", "require", "spelled"]


class _Alias(argparse.Action):
    """Stores like the option it stands for, and remembers that the old spelling was typed (an
    error then names the option as the user wrote it)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        typed = dict(getattr(namespace, "_spelled", {}))
        typed[self.dest] = option_string
        namespace._spelled = typed


def hidden_alias(parser: argparse.ArgumentParser, *names: str, dest: str, **kwargs) -> None:
    """``names`` as options storing into ``dest``, absent from ``--help`` (no default of their
    own: the shown option's default stands)."""
    parser.add_argument(*names, dest=dest, help=argparse.SUPPRESS, default=argparse.SUPPRESS,
                        action=_Alias, **kwargs)


def spelled(args: argparse.Namespace, dest: str, option: str) -> str:
    """The option of ``dest`` as the user typed it: ``option``, or the old spelling used."""
    return getattr(args, "_spelled", {}).get(dest, option)


def require(parser: argparse.ArgumentParser, args: argparse.Namespace, dest: str,
            option: str) -> None:
    """The usage error argparse gives a missing required option, for an option that has a
    hidden alias (argparse's ``required`` would refuse the alias alone)."""
    if getattr(args, dest, None) is None:
        parser.error(f"the following arguments are required: {option}")
