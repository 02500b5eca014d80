"""``virco generate`` loads only what it uses (its start-up is timed in benchmarks/, not here)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: What a generate must not load: plotting, root finders and statistics, ODE solvers, process
#: pools, the progress bar, the simulated instrument.
NOT_FOR_GENERATE = ("matplotlib", "scipy.optimize", "scipy.stats", "scipy.integrate",
                    "scipy.signal", "multiprocessing", "tqdm", "control", "virco.harness")


@pytest.mark.slow
def test_generate_imports_nothing_it_does_not_use(tmp_path):
    code = ("import json, sys\n"
            "from virco.cli import main\n"
            f"code = main(['generate', '--out', {str(tmp_path / 'out')!r}])\n"
            "print(json.dumps([code, sorted(sys.modules)]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    status, modules = json.loads(proc.stdout.splitlines()[-1])
    assert status == 0 and (tmp_path / "out" / "virco.c").is_file()
    loaded = [m for m in modules if any(m == bad or m.startswith(bad + ".")
                                        for bad in NOT_FOR_GENERATE)]
    assert loaded == []
    assert "casadi" in modules and "jinja2" in modules  # what it does use
