"""Spectral radii of a stack in threads, and the design's one BLAS thread."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import scipy.linalg
from threadpoolctl import threadpool_info

from virco.design import spectral
from virco.design.certificate import certify, corners
from virco.design.force_limit import check_limited_loop, limited_loop
from virco.design.loop import closed_loop
from virco.design.eslkf import make_eslkf
from virco.design.synthesis import make_design
from virco.design.threads import one_blas_thread, workers


@pytest.mark.parametrize("threads", [1, 2, 3, 7])
def test_threads_give_the_radii_of_one_call_to_the_last_bit(threads):
    rng = np.random.default_rng(3)
    M = rng.standard_normal((5, 401, 9, 9))  # 2005 matrices: slices of unequal length
    want = np.abs(np.linalg.eigvals(M)).max(axis=-1)
    got = spectral.spectral_radii(M, threads=threads)
    assert got.shape == (5, 401) and np.array_equal(got, want)


def test_radii_of_known_spectra():
    # Upper triangular: the eigenvalues are the diagonal; a rotation by 0.3 rad scaled by 0.95.
    rng = np.random.default_rng(0)
    T = np.triu(rng.standard_normal((600, 6, 6)))
    want = np.abs(np.diagonal(T, axis1=-2, axis2=-1)).max(axis=-1)
    c, s = 0.95 * np.cos(0.3), 0.95 * np.sin(0.3)
    R = np.array([[c, -s], [s, c]])
    got = spectral.spectral_radii(T, threads=2)
    assert np.allclose(got, want, rtol=1e-12, atol=0.0)
    assert spectral.spectral_radii(R) == pytest.approx(0.95, rel=1e-15)


def test_a_nan_is_refused_as_by_eigvals():
    M = np.zeros((1000, 3, 3))
    M[700, 1, 1] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        spectral.spectral_radii(M, threads=2)


def test_the_slices_run_at_once_and_the_job_runs_beside_its_caller():
    """Two slices meet at a barrier, which only threads running at the same time can pass;
    the job computes while its caller does something else, and a cancelled job stops."""
    if not spectral._THREAD_SAFE:
        pytest.skip("numpy < 2: the radii are computed in the caller's thread")
    barrier = threading.Barrier(2, timeout=30)
    radii = spectral._radii

    def meet(M):
        barrier.wait()
        return radii(M)

    spectral._radii = meet
    try:
        job = spectral.RadiiJob(np.zeros((2 * spectral.CHUNK, 2, 2)), threads=2)
        assert job.result().shape == (2 * spectral.CHUNK,)
    finally:
        spectral._radii = radii
    started = threading.Event()
    release = threading.Event()

    def held(M):
        started.set()
        release.wait(30)
        return radii(M)

    spectral._radii = held
    try:
        job = spectral.RadiiJob(np.eye(3)[None].repeat(3 * spectral.CHUNK, 0), threads=2)
        assert started.wait(30)  # the background thread works while this one goes on
        release.set()
        job.cancel()  # the slice taken is finished, the others are dropped
        assert job._threads == [] and job._next == len(job._slices)
    finally:
        spectral._radii = radii
    assert workers() >= 1


@pytest.mark.slow
def test_certificate_and_limited_loop_radii_are_eigvals_of_their_loops(default_device):
    """The certificate and the force-limit check, against eigvals of the loops one by one
    (built alone, their matrix exponential is scaled for one matrix, not the stack: 1e-12)."""
    design = make_design(default_device)
    cert = certify(design)
    f = corners(default_device.uncertainty)
    for c, k, j in [(0, 0, 0), (5, 100, 1), (16, 200, 0), cert.worst_index]:
        F = closed_loop(design, cert.K_Oo[k], f[c], j, 1).F
        assert cert.rho[c, k, j] == pytest.approx(np.abs(np.linalg.eigvals(F)).max(), abs=1e-12)
    eslkf = make_eslkf(default_device)
    check = check_limited_loop(design, eslkf)
    for c, k, j in [(0, 0, 0), (9, 50, 1), (16, check.K_Oo.size - 1, 1)]:
        M = limited_loop(design, eslkf, check.K_Oo[k], f[c], j, 1)
        assert check.rho[c, k, j] == pytest.approx(np.abs(np.linalg.eigvals(M)).max(), abs=1e-12)


def _blas_threads():
    return sorted(lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas")


def test_one_blas_thread_inside_the_block_and_as_before_after():
    before = _blas_threads()
    with one_blas_thread():
        assert set(_blas_threads()) == {1}
    assert _blas_threads() == before


def test_riccati_solution_is_the_same_with_one_blas_thread(default_device):
    e = make_eslkf(default_device)
    R = (e.sigma / 1e-6) ** 2
    C_s = e.C * e.S / 1e-6
    Q_s = e.Q / e.S[:, None] / e.S[None, :]
    P = scipy.linalg.solve_discrete_are(e.A_s.T, C_s[:, None], Q_s, np.array([[R]]))
    assert np.allclose(e.P / e.S[:, None] / e.S[None, :], P, rtol=1e-10, atol=0.0)


@pytest.mark.slow
def test_assessment_under_way_refuses_as_assess_in_order_and_leaves_no_thread(default_device):
    """K_i = 3e5 fails the certificate, i_max = 1 A passes it and fails the hold check: the
    work done ahead of the certificate changes neither refusal, and no thread is left."""
    from virco.codegen import generate as gen
    from virco.design.assurance import assess
    from virco.design.certificate import CertificateError
    from virco.design.hold import HoldError

    before = threading.active_count()
    for over, error in (({"K_i": 3e5}, CertificateError), ({"i_max": 1.0}, HoldError)):
        dev = default_device.with_overrides(**over)
        with pytest.raises(error) as direct:
            assess(make_design(dev))
        with pytest.raises(error) as rendered:
            gen.render(dev)
        assert str(direct.value) == str(rendered.value)
        assert threading.active_count() == before
    # A passing design: the figures are those of the checks run one by one.
    a = assess(make_design(default_device))
    assert np.array_equal(a.certificate.rho, certify(make_design(default_device)).rho)
    assert np.array_equal(a.force_limit.rho, check_limited_loop(
        make_design(default_device), make_eslkf(default_device)).rho)
    assert threading.active_count() == before
