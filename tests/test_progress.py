"""Long commands print each result row as it finishes and draw a progress bar on stderr only when
stderr is a terminal (virco/progress.py)."""

from __future__ import annotations

import io
import os
import sys

from virco.cli import main
from virco.commands import tune
from virco.harness.experiments import scenarios


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _rows_printed(text: str, first_words) -> int:
    return sum(1 for line in text.splitlines() if line.split()[:1] and
               line.split()[0] in first_words)


def test_simulate_prints_each_sweep_row_before_the_next_run(monkeypatch):
    out, err = io.StringIO(), _Terminal()
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", err)
    seen = []
    real = scenarios.load_unload_test

    def spy(*args, **kwargs):
        seen.append(_rows_printed(out.getvalue(), ("elastic", "hertz")))
        return real(*args, **kwargs)
    monkeypatch.setattr(scenarios, "load_unload_test", spy)
    assert main(["simulate", "--scenario", "stiffness-sweep", "--model", "elastic",
                 "--model", "hertz", "--stiffness", "0.01", "--stiffness", "0.04",
                 "--noise", "0", "--hold", "0.05"]) == 0
    assert seen == [0, 1, 2, 3]  # run k starts after k rows are out
    assert _rows_printed(out.getvalue(), ("elastic", "hertz")) == 4
    assert "simulate stiffness-sweep" in err.getvalue()  # the bar, on the terminal


def test_tune_prints_each_row_before_the_next_design(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 1)  # rows in this process, one after another
    out = io.StringIO()
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # not a terminal: no bar
    seen = []
    real = tune.tracking_rms

    def spy(device, stiffnesses):
        seen.append(_rows_printed(out.getvalue(), ("120", "140", "160")))
        return real(device, (0.05,))
    monkeypatch.setattr(tune, "tracking_rms", spy)
    assert main(["tune", "--w0", "120:160:20"]) == 0
    assert seen == [0, 1, 2]
    lines = out.getvalue().splitlines()
    assert lines[-1].startswith("certificate:") and _rows_printed(out.getvalue(),
                                                                  ("120", "140", "160")) == 3
    assert sys.stderr.getvalue() == ""
