"""``virco generate`` loads only what it uses (its start-up is timed in benchmarks/, not here)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

#: What a generate must not load: plotting, scipy (its matrix equations are mpmath's,
#: design/exact.py), process pools, the progress bar, the simulated instrument.
NOT_FOR_GENERATE = ("matplotlib", "scipy", "multiprocessing", "tqdm", "control",
                    "virco.harness")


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


@pytest.mark.slow
def test_generate_runs_one_blas_thread_unless_the_environment_says(tmp_path):
    """Its linear algebra is on small matrices, in threads of its own: OpenBLAS's pool (numpy's,
    the one BLAS a generate loads) is started with one thread; a count the user sets is kept."""
    code = ("import json\n"
            "from virco.cli import main\n"
            f"assert main(['generate', '--out', {str(tmp_path / 'out')!r}]) == 0\n"
            "from threadpoolctl import threadpool_info\n"
            "print(json.dumps(sorted(i['num_threads'] for i in threadpool_info()\n"
            "                        if i['user_api'] == 'blas')))\n")
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    for extra, threads in (({}, [1]), ({"OPENBLAS_NUM_THREADS": "2"}, [2])):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              check=True, env={**env, **extra})
        assert json.loads(proc.stdout.splitlines()[-1]) == threads, extra
