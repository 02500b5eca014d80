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


@pytest.mark.slow
def test_a_loop_too_slow_for_the_ramp_is_refused_by_its_stray_alone(section, default_device):
    """The page's stray limit (2 µm) is what refuses w0 = 60 rad/s in design/hold.py (run
    alone: the certificate refuses both designs before the hold check): nothing saturates, no
    reading is rejected, nothing latches and the coils could hold the deepest point, yet the
    indenter lags the 5 µm/s ramp by more than the limit; w0 = 80 rad/s holds."""
    from virco.design.control_law import make_control_law
    from virco.design.hold import hold_check
    from virco.design.synthesis import make_design

    def hold(w0):
        design = make_design(default_device.with_overrides(w0=w0))
        return hold_check(design, make_control_law(design))

    limit = re.search(r"lets the indenter stray more than ([\d.]+) µm from the reference",
                      section)
    m = re.search(r"`w0 = 60 rad/s` strays ([\d.]+) µm with no saturated sample, no rejected "
                  r"reading and no latch, where `w0 = 80 rad/s` holds \(([\d.]+) µm\)", section)
    assert limit and m
    slow, fast = hold(60.0), hold(80.0)
    assert (slow.saturated, slow.rejected, slow.faulted) == (0, 0, False)
    assert slow.i_needed <= slow.i_max
    assert m[1] == _µm(slow.max_error) and m[2] == f"{fast.max_error * 1e6:.3f}"
    # Between the limit and ten times it: a looser limit would pass it.
    assert float(limit[1]) * 1e-6 < slow.max_error < 10 * float(limit[1]) * 1e-6
    assert not slow.passed and fast.passed
    assert slow.refusal().endswith(f"the indenter strays {_µm(slow.max_error)} µm from the "
                                   f"reference (held means within {limit[1]} µm)")


def _within_limits(section) -> tuple[dict, float]:
    """HoldResult fields of a run within every limit, and the page's stray limit [m]."""
    stray = float(re.search(r"stray more than ([\d.]+) µm", section)[1]) * 1e-6
    return dict(K_Oo=0.05, depth=10e-6, i_needed=1.3, i_max=2.0, hold_range=7e-4,
                max_error=0.5 * stray, peak_current=1.4, saturated=0, rejected=0,
                faulted=False, samples=5700), stray


@pytest.mark.parametrize("limit", ["current", "rejected", "latched", "stray"])
def test_each_limit_alone_refuses_and_is_named(section, limit):
    """A run that passes everything but one of the page's four limits is refused, and the
    refusal names that limit alone: the coils short of the deepest point, a rejected reading,
    a latched fault, a stray past the page's limit."""
    from virco.design.hold import HoldResult

    ok, stray = _within_limits(section)
    assert HoldResult(**ok).passed and HoldResult(**ok).refusal() == ""
    bad = {"current": dict(i_needed=2.1), "rejected": dict(rejected=1),
           "latched": dict(faulted=True), "stray": dict(max_error=1.01 * stray)}[limit]
    result = HoldResult(**{**ok, **bad})
    assert not result.passed
    named = {"current": "the coils must give", "rejected": "ordinary readings rejected",
             "latched": "the fault latched", "stray": "the indenter strays"}
    text = result.refusal()
    assert [name for name, words in named.items() if words in text] == [limit], text


@pytest.mark.parametrize("at", ["current", "stray"])
def test_a_figure_exactly_at_its_limit_is_within_it(section, at):
    """The coils giving exactly i_max, or a stray of exactly the page's limit, is within the
    limit: a run refused for another reason does not name it."""
    from virco.design.hold import HoldResult

    run, stray = _within_limits(section)
    run.update(i_needed=2.0) if at == "current" else run.update(max_error=stray)
    assert HoldResult(**run).passed
    text = HoldResult(**{**run, "faulted": True}).refusal()
    assert "the coils must give" not in text and "the indenter strays" not in text, text


@pytest.mark.slow
def test_the_hold_check_does_not_depend_on_where_x_u_is(default_device):
    """The hold check runs relative to x_u (the oocyte's surface there, the readings, the
    reference and the stray measured from it): moved by 12.5 µm (and its field of view with
    it), the same device holds the same way, to rounding."""
    from virco.design.control_law import make_control_law
    from virco.design.hold import hold_check
    from virco.design.synthesis import make_design

    def hold(device):
        design = make_design(device)
        return hold_check(design, make_control_law(design))

    shift = 12.5e-6
    d = default_device
    moved = d.with_overrides(x_u=d.x_u + shift, x_min=d.x_min + shift, x_max=d.x_max + shift)
    here, there = hold(d), hold(moved)
    assert (there.saturated, there.rejected, there.faulted) == (here.saturated, here.rejected,
                                                                here.faulted)
    assert there.max_error == pytest.approx(here.max_error, rel=1e-6)
    assert there.peak_current == pytest.approx(here.peak_current, rel=1e-6)


def test_the_hold_lines_give_their_figures_in_the_units_they_name(section, default_device):
    """generate's hold: line and a refusal's reasons, in µm, A and mm, from the SI figures;
    the free indenter's hold range is the page's K_e i_max / |K_m| (0.76 mm for Table I)."""
    from virco.design.hold import CAMERA_NOISE, DEPTH, HoldResult

    d = default_device
    h = _hold(d).hold
    reach = d.K_e * d.i_max / abs(d.K_m)
    assert h.hold_range == pytest.approx(reach, rel=1e-12)
    m = re.search(r"held up to `K_e i_max / \|K_m\|` = ([\d.]+) mm", section)
    assert m and m[1] == f"{reach * 1e3:.2f}"
    assert h.summary().startswith(f"hold: {DEPTH * 1e6:g} µm into K_Oo = {h.K_Oo:g} N/m needs "
                                  f"{h.i_needed:.3g} A of i_max {d.i_max:g} A;")
    assert h.summary().endswith(f"held up to {reach * 1e3:.3g} mm from x_u")
    assert f"{DEPTH * 1e6:g}" == "10" and f"{CAMERA_NOISE * 1e6:g}" == "0.05"
    text = HoldResult(**{**{f: getattr(h, f) for f in h.__dataclass_fields__},
                         "i_needed": 2.5, "rejected": 3}).refusal()
    assert "at 10 µm into the stiffest certified oocyte" in text
    assert "with 0.05 µm RMS of camera noise" in text
