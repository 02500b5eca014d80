"""The design's Lyapunov and Riccati solvers (design/matrix_equations.py) against scipy's.

scipy solves the Riccati equation by generalised Schur vectors (QZ), a method unrelated to the
design's doubling iteration; its Lyapunov solver is the Kronecker form for these sizes, so the
Lyapunov checks add python-control's ``dlyap`` and the equation's own residual.
"""

from __future__ import annotations

import doctest

import numpy as np
import pytest
import scipy.linalg

import virco.design.eslkf as eslkf
import virco.design.exact as exact
import virco.design.matrix_equations as me
from virco.design.loop import closed_loop
from virco.design.synthesis import make_design


def _residual(A, B, Q, R, X):
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    return np.max(np.abs(A.T @ X @ A - A.T @ X @ B @ K + Q - X)) / np.max(np.abs(X))


def _eslkf_problem(device, monkeypatch):
    """The Riccati equation the ES-LKF's design solves for this device, in the filter's dual
    form ``(A', C, Q, R)`` as :func:`virco.design.exact.solve_dare` receives it, with that
    solver's solution (all as doubles)."""
    seen, solve = [], exact.solve_dare

    def spy(*args):
        X = solve(*args)
        seen.append([np.array(a.tolist(), dtype=float) for a in (*args, X)])
        return X

    monkeypatch.setattr(eslkf.exact, "solve_dare", spy)
    eslkf._designed.cache_clear()
    eslkf._design(device)
    eslkf._designed.cache_clear()
    return seen[0]


@pytest.mark.parametrize("latency", [0, 1, 2, 3])
@pytest.mark.parametrize("sigma, q", [(0.05e-6, 2e-14), (0.01e-6, 1e-12), (0.2e-6, 1e-16)])
def test_the_es_lkf_riccati_equation_agrees_with_scipy(default_device, monkeypatch, latency,
                                                         sigma, q):
    """The filter's own equations (an unstable spring, a double integrator of the force, delay
    states), over camera noises and force-rate intensities two decades either side of the
    default. The design solves it in high precision and rounds once (design/exact.py). Measured:
    2.0e-14 to 4.0e-13 relative to scipy's solution (scipy's own error), residual below 4.1e-16
    (scipy's own: up to 1e-13)."""
    dev = default_device.with_overrides(latency=latency, sigma_camera=sigma, q_force_rate=q)
    A, B, Q, R, X = _eslkf_problem(dev, monkeypatch)
    X0 = scipy.linalg.solve_discrete_are(A, B, Q, R)
    assert np.max(np.abs(X - X0)) <= 1e-12 * np.max(np.abs(X0))
    assert _residual(A, B, Q, R, X) <= 1e-15
    # The stabilising solution: the filter A - K C (here A' - B K') has its poles inside.
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0


def test_random_riccati_equations_agree_with_scipy():
    """200 random stabilisable problems of 1 to 7 states and 1 to 2 inputs, spectral radius up
    to 4.5. Where A is at most mildly unstable (radius <= 1.5, 46 problems) the residual is
    below 1.7e-14 and the solutions agree to 8.1e-14; over all of them the doubling's median
    residual is 3.3e-15 against scipy's 1.9e-14, its largest 1.5e-8 (scipy's 1.2e-9, both on
    the most unstable problems)."""
    rng = np.random.default_rng(1)
    ours, theirs = [], []
    for _ in range(200):
        n, m = int(rng.integers(1, 8)), int(rng.integers(1, 3))
        A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
        Q = rng.normal(size=(n, n))
        Q = Q @ Q.T
        R = np.eye(m) * rng.uniform(0.1, 2.0)
        X, X0 = me.solve_discrete_are(A, B, Q, R), scipy.linalg.solve_discrete_are(A, B, Q, R)
        ours.append(_residual(A, B, Q, R, X))
        theirs.append(_residual(A, B, Q, R, X0))
        if np.abs(np.linalg.eigvals(A)).max() <= 1.5:
            assert ours[-1] <= 5e-14
            assert np.max(np.abs(X - X0)) <= 2e-13 * np.max(np.abs(X0))
    assert np.median(ours) <= np.median(theirs) and max(ours) <= 1e-7


def test_a_riccati_equation_without_a_stabilising_solution_is_refused():
    """An unstable mode no input reaches: the recursion grows for ever."""
    with pytest.raises(np.linalg.LinAlgError, match="did not converge"):
        me.solve_discrete_are(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2),
                              np.eye(1))


@pytest.mark.parametrize("latency", [0, 1, 2])
@pytest.mark.parametrize("K_Oo", [0.0, 0.05])
def test_the_noise_lyapunov_equation_agrees_with_scipy_and_python_control(default_device,
                                                                          latency, K_Oo):
    """The closed loops whose noise the design reports (7 to 9 states). Measured: equal to
    scipy's to 7e-14 relative; residual near 1e-15."""
    control = pytest.importorskip("control")
    loop = closed_loop(make_design(default_device), K_Oo, None, latency)
    F, W = loop.F, np.outer(loop.G_noise, loop.G_noise)
    X = me.solve_discrete_lyapunov(F, W)
    scale = np.max(np.abs(X))
    assert np.max(np.abs(F @ X @ F.T - X + W)) <= 1e-13 * scale
    assert np.max(np.abs(X - scipy.linalg.solve_discrete_lyapunov(F, W))) <= 1e-12 * scale
    assert np.max(np.abs(X - control.dlyap(F, W))) <= 1e-10 * scale


def test_the_examples_in_the_docstrings_hold():
    result = doctest.testmod(me)
    assert result.attempted == 3 and result.failed == 0
