"""docs/design.md's hold-check figures are what design/hold.py computes: the default device's run
and each variant the page quotes, read from the page's text and recomputed."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from virco.api import certify

PAGE = Path(__file__).resolve().parents[1] / "docs" / "design.md"


@pytest.fixture(scope="module")
def section() -> str:
    text = PAGE.read_text(encoding="utf-8")
    part = text.split("## Plausible values and the hold check", 1)[1].split("\n## ", 1)[0]
    return " ".join(part.split())


def _hold(default_device, **overrides):
    return certify(default_device.with_overrides(**overrides) if overrides else default_device)


def _µm(x: float) -> str:
    return f"{x * 1e6:.3g}"


def test_the_default_run(section, default_device):
    c = _hold(default_device)
    h = c.hold
    m = re.search(r"For Table I the run \((\d+) samples\) has a largest error of ([\d.]+) µm, a "
                  r"peak current of ([\d.]+) A, no saturated sample and no rejected reading",
                  section)
    assert m, "the page no longer states the default run's figures in the expected words"
    assert c.passed and h.saturated == 0 and h.rejected == 0
    assert (int(m[1]), m[2], m[3]) == (h.samples, _µm(h.max_error), f"{h.peak_current:.3g}")
    # ... and virco generate prints the same figures on its hold: line.
    assert f"max error {h.max_error * 1e6:.3f} µm, peak {h.peak_current:.3g} A" in h.summary()
    needed = re.search(r"`\(K_m \+ K_Oo_max\) · 10 µm = K_e i` gives ([\d.]+) A for Table I",
                       section)
    assert needed and needed[1] == f"{h.i_needed:.3g}"


@pytest.mark.slow
def test_the_current_limit_variants(section, default_device):
    m = re.search(r"`i_max = 1\.4 A` still holds \((\d+) saturated samples, ([\d.]+) µm\)",
                  section)
    c = _hold(default_device, i_max=1.4)
    h = c.hold
    assert m and c.passed and (int(m[1]), m[2]) == (h.saturated, _µm(h.max_error))
    m = re.search(r"`i_max = 1\.3 A` is refused \((\d+) saturated samples, ([\d.]+) µm, and "
                  r"([\d.]+) A needed\)", section)
    h = _hold(default_device, i_max=1.3).hold
    assert m and not h.passed
    assert (int(m[1]), m[2], m[3]) == (h.saturated, _µm(h.max_error), f"{h.i_needed:.3g}")
    m = re.search(r"`i_max = 1\.0 A` strays ([\d.]+) µm and is refused", section)
    h = _hold(default_device, i_max=1.0).hold
    assert m and not h.passed and m[1] == _µm(h.max_error)


def test_the_stiffness_variant(section, default_device):
    m = re.search(r"`K_Oo_max = 0\.1 N/m` \(([\d.]+) A needed\)", section)
    c = _hold(default_device, K_Oo_max=0.1)
    assert m and not c.passed and m[1] == f"{c.hold.i_needed:.3g}"


def test_the_page_says_the_camera_is_not_rounded(section):
    """design/hold.py reads the true position plus noise, not pixels."""
    import inspect

    from virco.design import hold

    source = inspect.getsource(hold.hold_check)
    assert "round" not in source.replace("int(round(", "")
    assert "not rounded to the 0.5 µm pixels" in section
    assert "rounded to the pixel grid" not in section


@pytest.mark.slow
def test_the_force_limits_loop_figures(default_device):
    """"Force-limited indentation": the capped loop's spectral radii and the stiffness up to
    which its nominal loop (one frame of latency) stays stable, as design/force_limit.py
    computes them."""
    import numpy as np

    from virco.design.eslkf import make_eslkf
    from virco.design.force_limit import check_limited_loop, limited_loop
    from virco.design.synthesis import make_design

    text = " ".join(PAGE.read_text(encoding="utf-8").split("## Force-limited indentation", 1)[1]
                    .split("\n## ", 1)[0].split())
    m = re.search(r"the worst is `rho` = ([\d.]+) \(a ([\d.]+) s mode\) at ([\d.]+) N/m, .*? at "
                  r"0\.05 N/m it is ([\d.]+) \(([\d.]+) s\)\. The nominal loop with one frame of "
                  r"latency stays stable up to `K_Oo` = ([\d.]+) N/m, .*? a `K_limit` of 0\.01 N/m "
                  r"is unstable at 0\.05 N/m \(`rho` = ([\d.]+)\)", text)
    assert m, "the page no longer states the capped loop's figures in the expected words"
    dev = default_device
    design, eslkf = make_design(dev), make_eslkf(dev)
    check = check_limited_loop(design, eslkf)
    worst, stiff = check.worst_case(), check.at_stiffest()
    assert m[1] == f"{worst['spectral_radius']:.6f}" and m[2] == f"{worst['time_constant']:.3g}"
    assert float(m[3]) == pytest.approx(worst["K_Oo"])
    assert m[4] == f"{stiff['spectral_radius']:.5f}" and m[5] == f"{stiff['time_constant']:.2f}"
    # The stiffness limit: stable just below the stated figure, unstable just above it.
    limit = float(m[6])

    def rho(K):
        return float(np.abs(np.linalg.eigvals(limited_loop(design, eslkf, K, None, 1))).max())

    assert rho(limit - 0.0005) < 1.0 < rho(limit + 0.0005)
    weak = dev.with_overrides(K_limit=0.01)
    bad = check_limited_loop(make_design(weak), make_eslkf(weak))
    assert m[7] == f"{bad.worst_case()['spectral_radius']:.6f}" and not bad.passed


def test_the_firmware_pages_defaults_are_the_schemas():
    """docs/firmware.md, "Defaults and measured margins": every `key = value unit` it lists
    is the device file's default (design/device.py's SCHEMA), unit by unit."""
    from virco.design.device import SCHEMA

    page = (PAGE.parent / "firmware.md").read_text(encoding="utf-8")
    part = " ".join(page.split("### Defaults and measured margins", 1)[1].split("####", 1)[0]
                    .split())
    units = {"": 1.0, "s": 1.0, "A": 1.0, "nN": 1e-9, "µm": 1e-6, "µm/s": 1e-6}
    defaults = {f.key: f.default for f in SCHEMA}
    found = re.findall(r"`(\w+) = ([\d.]+) ?(s|A|nN|µm/s|µm|)`", part)
    assert len(found) >= 25, found
    for key, value, unit in found:
        assert float(value) * units[unit] == pytest.approx(defaults[key], rel=1e-12), key
