"""The README's quick loop: the command it gives, the share of the tests it runs and the time it
promises are the benchmarks' (``benchmarks/tool_latency.py``, which times it against that
promise), and the share is counted here, from pytest's own collection."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.tool_latency import QUICK_LOOP, QUICK_LOOP_SECONDS, QUICK_LOOP_SHARE

ROOT = Path(__file__).resolve().parents[1]


def _promise() -> re.Match:
    text = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    found = re.search(r"`(python -m pytest [^`]*)` runs at least (\d+) % of the tests in at "
                      r"most (\d+) s on a 2-core machine", text)
    assert found, "README: the quick loop's sentence is missing or reworded"
    return found


def _collected(*args: str) -> tuple[int, int]:
    """(selected, collected) of ``pytest --collect-only`` with ``args``."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                           "-p", "no:cacheprovider", *args], cwd=ROOT, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    last = proc.stdout.strip().splitlines()[-1]
    found = re.match(r"(?:(\d+)/)?(\d+) tests? collected", last)
    assert found, last
    return int(found.group(1) or found.group(2)), int(found.group(2))


def test_the_readme_gives_the_benchmarked_command_and_promise():
    found = _promise()
    assert shlex.split(found.group(1)) == ["python", *QUICK_LOOP[1:]]
    assert int(found.group(2)) == round(QUICK_LOOP_SHARE * 100)
    assert int(found.group(3)) == QUICK_LOOP_SECONDS


@pytest.mark.slow  # two collections of the whole suite
def test_the_quick_loop_runs_the_share_the_readme_promises():
    selected, total = _collected("-m", "not slow")
    every, _ = _collected()
    assert total == every and 0 < selected < every
    assert selected / every >= int(_promise().group(2)) / 100, (selected, every)
