"""Long commands print each result row as it finishes and draw a progress bar on stderr only when
stderr is a terminal (virco/progress.py); the others show how long they have been working once
that passes a delay. (virco build's lines and bar: tests/test_build.py, on a real terminal.)"""

from __future__ import annotations

import io
import os
import re
import sys
import time
from pathlib import Path

import pytest

from virco import progress as progress_module
from virco.cli import OWN_BAR, main
from virco.commands import tune
from virco.harness.experiments import scenarios
from virco.progress import TICK, bar, working

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _rows_printed(text: str, first_words) -> int:
    return sum(1 for line in text.splitlines() if line.split()[:1] and
               line.split()[0] in first_words)


@pytest.mark.slow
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


@pytest.mark.slow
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


def _frames(text: str, prefix: str) -> list[str]:
    return [f for f in re.split(r"[\r\n]", text) if f.startswith(prefix)]


def _wait_for(condition, seconds: float = 30.0) -> bool:
    end = time.perf_counter() + seconds
    while not condition() and time.perf_counter() < end:
        time.sleep(0.05)
    return condition()


def test_a_ticking_bar_redraws_while_no_step_finishes(monkeypatch):
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    progress = bar(3, "virco build", unit="check", tick=True)
    try:  # no update: only the ticker redraws it
        assert _wait_for(lambda: len(_frames(err.getvalue(), "virco build:")) >= 3)
    finally:
        progress.close()
    n = len(_frames(err.getvalue(), "virco build:"))
    time.sleep(TICK + 0.2)
    assert len(_frames(err.getvalue(), "virco build:")) == n  # closed: the ticker stopped
    assert all("0/3" in f for f in _frames(err.getvalue(), "virco build:"))


def test_working_shows_the_time_after_the_delay_and_clears_it_before_output(monkeypatch):
    out, err = io.StringIO(), _Terminal()
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", err)
    with working("virco test", delay=0.0):
        assert _wait_for(lambda: "virco test: working, " in err.getvalue())
        shown = err.getvalue()
        print("the result")
        cleared = err.getvalue()
    assert sys.stdout is out and sys.stderr is err  # the streams are given back
    assert out.getvalue() == "the result\n"
    # Cleared (blanked, then the cursor back at the line's start) before the result was printed.
    assert cleared.startswith(shown) and cleared[len(shown):].strip(" \r") == ""
    assert cleared.endswith("\r") and len(cleared) > len(shown)
    time.sleep(TICK + 0.2)
    assert err.getvalue() == cleared  # nothing drawn after the first output


def test_working_is_silent_for_quick_work_and_off_a_terminal(monkeypatch):
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    with working("virco test", delay=5.0):
        pass
    assert err.getvalue() == ""
    plain = io.StringIO()
    monkeypatch.setattr(sys, "stderr", plain)
    with working("virco test", delay=0.0):
        time.sleep(TICK + 0.2)
    assert plain.getvalue() == "" and sys.stderr is plain


@pytest.mark.parametrize("command", ["generate", "identify"])
def test_commands_without_a_bar_show_how_long_they_work(command, tmp_path, monkeypatch):
    """virco generate, identify (and every command without a bar of its own) show the line
    once the delay has passed; here it is 0 s, so that even a quick run shows it."""
    out, err = io.StringIO(), _Terminal()
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(progress_module, "DELAY", 0.0)
    args = {"generate": ["--controller", "pid", "--out", tmp_path / "g"],  # uncertified: quick
            "identify": ["--free-response", EXAMPLES / "SN0042_free.csv", "--mass", "8.1e-6",
                         "--serial", "SN0042", "--out", tmp_path / "SN0042.toml"]}[command]
    assert command not in OWN_BAR
    assert main([command, *map(str, args)]) == 0
    assert _frames(err.getvalue(), f"virco {command}: working, ")
    assert "\r" not in out.getvalue()  # the line went before the first result: nothing torn
    assert any(line.startswith("wrote ") for line in out.getvalue().splitlines())
