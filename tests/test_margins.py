"""Gain, phase and delay margins, checked against the closed loop's stability boundary.

The margins come from the frequency response L(e^{jwTs}); the checks use eigenvalues of the
closed loop instead: a coil gain equal to a gain margin puts an eigenvalue on the unit circle,
and a transport delay longer than the delay margin destabilises.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_oracle import margins_by_control
from virco.codegen import generate as gen
from virco.design.loop import closed_loop
from virco.design.margins import loop_response, margins
from virco.design.synthesis import make_design

# (K_Oo, factors, latency): the free indenter, the stiffest oocyte, the certificate's worst case.
CASES = {
    "free": (0.0, None, 0),
    "stiff": (0.05, None, 0),
    "worst": (0.05, (0.9, 1.1, 0.9, 0.9), 1),
}


def radius_with_gain(loop, g: float) -> float:
    return float(np.abs(np.linalg.eigvals(loop.A_open + g * np.outer(loop.B_plant,
                                                                     loop.H_current))).max())


def radius_with_delay(loop, d: int) -> float:
    """Closed loop with d extra samples between the firmware's command and the coil."""
    n = loop.n
    A = np.zeros((n + d, n + d))
    A[:n, :n] = loop.A_open
    if d == 0:
        A[:n, :n] += np.outer(loop.B_plant, loop.H_current)
    else:
        A[n, :n] = loop.H_current                # u_k enters the delay line
        for j in range(1, d):
            A[n + j, n + j - 1] = 1.0
        A[:n, n + d - 1] = loop.B_plant          # the coil gets u_{k-d}
    return float(np.abs(np.linalg.eigvals(A)).max())


@pytest.fixture(scope="module")
def design(default_device):
    return make_design(default_device)


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_gain_margins_are_the_stability_boundary(design, case):
    K, f, lat = CASES[case]
    m = margins(design, K, f, lat)
    loop = closed_loop(design, K, f, lat)
    assert m.stable and radius_with_gain(loop, 1.0) < 1.0
    for g, outward in ((m.gain_margin_high, 1.01), (m.gain_margin_low, 0.99)):
        assert g is not None
        assert radius_with_gain(loop, g) == pytest.approx(1.0, abs=1e-9)
        inward = 1.0 / outward
        assert radius_with_gain(loop, g * inward) < 1.0 < radius_with_gain(loop, g * outward)
    # The free indenter is open-loop unstable: too little coil gain loses it as well.
    assert m.gain_margin_low < 1.0 < m.gain_margin_high


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_delay_margin_in_samples_is_where_a_transport_delay_destabilises(design, case):
    K, f, lat = CASES[case]
    m = margins(design, K, f, lat)
    loop = closed_loop(design, K, f, lat)
    d = m.delay_margin_samples
    assert d > 1.0 and not float(d).is_integer()
    assert radius_with_delay(loop, math.floor(d)) < 1.0 < radius_with_delay(loop, math.ceil(d))
    # Here one crossover sets both: the delay margin is the phase margin over its frequency.
    assert m.delay_crossover == m.gain_crossover and m.phase_margin > 0
    assert m.delay_margin == pytest.approx(math.radians(m.phase_margin) / m.gain_crossover,
                                           rel=1e-12)


def test_frequency_response_obeys_the_determinant_identity(design):
    """det(zI - F) = det(zI - A_open) (1 + L(z)) for the rank-one feedback F = A_open + B H.

    (scipy's dlti.freqresp goes through polynomial coefficients, which the double pole at z = 1
    and the 14 decades of the SI loop make meaningless, so it cannot serve as the reference.)
    """
    loop = closed_loop(design, 0.02, None, 1)
    Ts = design.device.Ts
    w = np.geomspace(0.1, math.pi / Ts, 40)
    z = np.exp(1j * w * Ts)
    eye = np.eye(loop.n)
    closed = np.array([np.linalg.det(zi * eye - loop.F) for zi in z])
    opened = np.array([np.linalg.det(zi * eye - loop.A_open) for zi in z])
    np.testing.assert_allclose(opened * (1.0 + loop_response(loop, Ts, w)), closed, rtol=1e-8)


@pytest.mark.slow
def test_default_design_margins_are_comfortable_and_in_design_json(default_device, design):
    """design.json's margins are python-control's (tests/control_oracle.py), and comfortable."""
    doc = gen.render(default_device).design_json["margins"]
    assert set(doc) == {"K_Oo_min", "worst"}
    assert doc["K_Oo_min"]["K_Oo"] == 0.0 and doc["worst"]["latency"] == 1
    worst = doc["worst"]
    f = [worst["factors"][p] for p in ("m", "K_v", "K_m", "K_e")]
    for name, K, factors, lat in (("K_Oo_min", 0.0, (1.0, 1.0, 1.0, 1.0), 0),
                                  ("worst", worst["K_Oo"], f, worst["latency"])):
        high, low, pm, w_pm = margins_by_control(default_device, K, factors, lat)
        m = doc[name]
        assert m["gain_margin_high"] == pytest.approx(high, rel=1e-5)
        assert m["gain_margin_low"] == pytest.approx(low, rel=1e-4)
        assert m["phase_margin_deg"] == pytest.approx(pm, abs=1e-3)
        assert m["gain_crossover_rad_s"] == pytest.approx(w_pm, rel=1e-5)
    # Comfortable: the free indenter 11.4 dB / 29.9 deg / 6.4 samples, the worst case still
    # more than 6 dB and 20 deg.
    free = doc["K_Oo_min"]
    assert 11.0 < free["gain_margin_high_dB"] < 12.0 and 28 < free["phase_margin_deg"] < 32
    assert worst["gain_margin_high_dB"] > 6.0 and worst["phase_margin_deg"] > 20


def test_an_unstable_loop_has_no_margins(default_device):
    m = margins(make_design(default_device.with_overrides(K_i=3e5)), 0.05)
    assert not m.stable and m.gain_margin_high is None and m.delay_margin is None
    assert "unstable" in m.summary()
