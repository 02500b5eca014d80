"""The top-level Python API: lazily imported, and the README's example runs as written."""

from __future__ import annotations

import doctest
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _readme_block() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if ">>>" in b]
    assert len(blocks) == 1, "the README has one Python example"
    return blocks[0]


@pytest.mark.slow
def test_readme_example_runs_as_a_doctest(monkeypatch):
    monkeypatch.chdir(ROOT)  # the example reads examples/*.csv
    test = doctest.DocTestParser().get_doctest(_readme_block(), {}, "README.md", "README.md", 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.attempted >= 12 and result.failed == 0, "see the doctest output above"


def test_import_virco_is_cheap_and_names_load_on_use():
    code = ("import sys, virco\n"
            "heavy = [m for m in ('numpy', 'scipy', 'casadi', 'jinja2') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            "assert 'load_device' in dir(virco) and 'simulate' in virco.__all__\n"
            "d = virco.load_device()\n"
            "print(type(d).__name__, d.w0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "Device 140.0"


def test_unknown_name_is_an_attribute_error():
    import virco

    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        virco.nope  # noqa: B018


@pytest.mark.slow
def test_simulate_a_device_generates_for_it_and_names_it(default_device):
    import virco

    run = virco.simulate(default_device.with_overrides(w0=120.0), "free-response", noise=0.0)
    assert run.device.w0 == 120.0 and run.scenario == "free-response"
    # The free indenter's unstable pole, fitted from the run away, against eq. (4)'s.
    d = default_device
    pole = max(np.roots([d.m, d.K_v, d.K_m]).real)
    assert run.figures["divergence_rate"] == pytest.approx(pole, rel=0.01)
    assert repr(run).startswith("Simulation('free-response' on firmware:")


def test_certify_refuses_without_raising(default_device):
    import virco

    c = virco.certify(default_device.with_overrides(K_i=3e5))
    assert not c.passed and c.hold is None and "spectral radius" in c.reason
    assert repr(c).startswith("Certification(refused: robust-stability certificate refused")
