"""Reading a file a user named (a device file, a record): bounded, regular files only, UTF-8.

A wrong path must not hang the command (a FIFO, a terminal), read without end (``/dev/zero``, a
video) or end in a traceback (a binary or UTF-16 file): each is one message naming the file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["read_user_text"]


def read_user_text(path: str | Path, limit: int, noun: str, error: type[Exception]) -> tuple[
        str, bytes]:
    """The text (UTF-8) and bytes of the user's file ``path``.

    Parameters
    ----------
    path : path
    limit : int
        Largest size read [bytes].
    noun : str
        What the file should be, for messages (``"device file"``, ``"record"``).
    error : exception class
        Raised with a message naming the file and what is wrong.
    """
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer (it is refused just below).
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{path}: cannot read {noun}: {exc.strerror}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise error(f"{path}: not a {noun} (not a regular file)")
    with os.fdopen(fd, "rb") as f:
        try:
            data = f.read(limit + 1)
        except OSError as exc:
            raise error(f"{path}: cannot read {noun}: {exc.strerror}") from None
    if len(data) > limit:
        raise error(f"{path}: larger than {limit >> 20} MiB: not a {noun}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise error(f"{path}: line {line}: byte 0x{data[exc.start]:02x} is not UTF-8: a {noun} "
                    f"is UTF-8 text") from None
    return text, data
