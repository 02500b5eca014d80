"""Progress of the long commands: a tqdm bar on stderr, and result lines as they finish.

The bar is drawn only when stderr is a terminal (tqdm's ``disable=None``), so logs, pipes and
CI stay clean; the results themselves go to stdout, each line as soon as it is known (the bar is
cleared around it). A bar that counts slow steps (``virco build``'s checks) also ticks its
elapsed time between them (:func:`bar` with ``tick``), and a command that has no count of its
own shows how long it has been working once that passes :data:`DELAY` (:func:`working`).
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator

__all__ = ["bar", "emit", "working", "DELAY", "TICK"]

#: A command without a bar of its own shows one after this long at work [s].
DELAY = 2.0
#: How often a ticking bar redraws its elapsed time [s].
TICK = 0.5


def _terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class _Ticker:
    """Redraws a tqdm bar every :data:`TICK` s in a thread, so its elapsed time runs while no
    step finishes."""

    def __init__(self, progress):
        self._bar = progress
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="virco-progress", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(TICK):
            self._bar.refresh()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def bar(total: int, desc: str, unit: str = "run", leave: bool = False, tick: bool = False):
    """A tqdm progress bar on stderr, silent unless stderr is a terminal.

    ``leave``: keep the finished bar on screen (for a command whose results follow it) rather
    than clearing it (for one that prints its rows while the bar runs). ``tick``: redraw it
    every :data:`TICK` s, so its elapsed time runs while a step takes long (a build's check).
    """
    from tqdm import tqdm  # only the commands that draw one pay for the import

    progress = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=None,
                    dynamic_ncols=True, leave=leave)
    if tick and not progress.disable:
        ticker = _Ticker(progress)
        close = progress.close

        def close_ticking() -> None:
            ticker.stop()
            close()
        progress.close = close_ticking
    return progress


def emit(line: str = "") -> None:
    """Print one result line to stdout now, without tearing a bar drawn on stderr."""
    from tqdm import tqdm

    tqdm.write(line, file=sys.stdout)
    sys.stdout.flush()


class _Working:
    """The line ``DESC: working, N s`` on the terminal's stderr, from :data:`DELAY` s after the
    start until the command writes anything (or ends)."""

    def __init__(self, desc: str, stream, delay: float):
        self._desc, self._stream, self._delay = desc, stream, delay
        self._start = time.perf_counter()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._bar = None
        self._thread = threading.Thread(target=self._run, name="virco-progress", daemon=True)
        self._thread.start()

    def _text(self) -> str:
        return f"{self._desc}: working, {time.perf_counter() - self._start:.0f} s"

    def _run(self) -> None:
        if self._stop.wait(self._delay):
            return  # done (or writing) before the delay: nothing is drawn, tqdm not imported
        from tqdm import tqdm
        with self._lock:
            if self._stop.is_set():
                return
            self._bar = tqdm(total=None, desc=self._text(), bar_format="{desc}",
                             file=self._stream, dynamic_ncols=True, leave=False)
        while not self._stop.wait(TICK):
            with self._lock:
                if self._bar is not None:
                    self._bar.set_description_str(self._text())

    def stop(self) -> None:
        """Clear the line (if it was drawn) and end the thread; safe to call twice."""
        self._stop.set()
        with self._lock:
            if self._bar is not None:
                self._bar.close()
                self._bar = None
        if threading.current_thread() is not self._thread:
            self._thread.join()


class _StopOnWrite:
    """A text stream that ends the working line before its first write goes through."""

    def __init__(self, stream, working: _Working):
        self._stream, self._working = stream, working

    def write(self, text: str) -> int:
        self._working.stop()
        return self._stream.write(text)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def working(desc: str, delay: float | None = None) -> Iterator[None]:
    """Show ``DESC: working, N s`` on stderr while the body runs, if it runs longer than
    ``delay`` seconds (default :data:`DELAY`) and stderr is a terminal (otherwise nothing, and
    tqdm is not imported).

    For a command with no steps to count (``virco generate``, ``identify``, ``verify``): its
    results follow at once when it is done. The line is cleared before anything the command
    prints to stdout or stderr, so it never tears a result line.
    """
    if not _terminal(sys.stderr):
        yield
        return
    out, err = sys.stdout, sys.stderr
    line = _Working(desc, err, DELAY if delay is None else delay)
    sys.stdout, sys.stderr = _StopOnWrite(out, line), _StopOnWrite(err, line)
    try:
        yield
    finally:
        line.stop()
        if isinstance(sys.stdout, _StopOnWrite):
            sys.stdout = out
        if isinstance(sys.stderr, _StopOnWrite):
            sys.stderr = err
