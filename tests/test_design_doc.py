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
