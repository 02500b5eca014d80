"""The design report of a build: why this firmware is safe to flash, for a reader who was not there.

:func:`write_report` writes ``report.md`` and four PNG figures into a folder:

* ``poles.png``: the plant (4) over the certified stiffness range, the target model (5) and the
  GeLESO in the s-plane; the observer and the closed loop in the z-plane;
* ``certificate.png``: the spectral radius over ``K_Oo`` (worst over the uncertainty box and the
  latencies, and the nominal plant) against the bound ``exp(-Ts/tau_max)``;
* ``load_unload.png``: the paper's load-unload test on the generated double C, position against
  reference, tracking error and coil current, at each checked stiffness;
* ``camera_envelope.png``: the camera-fault envelope of the float firmware (the build's
  ``camera_envelope`` check), heat maps of the worst position past the reference and force
  over fault duration x phase.

Reproducible byte for byte: matplotlib's object API on the Agg canvas (no pyplot, no global
state), fixed sizes and DPI, no ``Software`` metadata in the PNGs, and every number in the text
formatted to fixed digits. matplotlib is imported only here, and only when a report is written.
"""

from __future__ import annotations

import shlex
from pathlib import Path

import numpy as np

from .check import Check
from .harness.experiments.plots import figure, save
from .codegen.generate import LAWS
from .design import exact
from .design.certificate import decay_bound
from .design.device import SCHEMA
from .proof import INPUTS


def _code(text) -> str:
    """``text`` as Markdown inline code, verbatim: fenced by more backticks than any run of
    them in it, line breaks as spaces (not for a table's cell, where a pipe splits it)."""
    import re

    text = " ".join(str(text).splitlines())
    fence = "`" * (max((len(run) for run in re.findall(r"`+", text)), default=0) + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def _text(text) -> str:
    """``text`` (a name a user chose: a device, a record file) as plain Markdown text: every
    character Markdown gives a meaning backslash-escaped, line breaks as spaces."""
    import re

    return re.sub(r"([\\`*_{}\[\]<>()#+\-.!|~&])", r"\\\1", " ".join(str(text).splitlines()))

__all__ = ["write_report", "draw_figures", "write_text", "FIGURES"]

#: The figures of a report.
FIGURES = ("poles.png", "certificate.png", "load_unload.png", "camera_envelope.png")
def _stiffness_grid(device, n: int = 101) -> np.ndarray:
    # Denser at the soft end: the free indenter's real poles meet where K_Oo cancels K_m
    # (9.79e-4 N/m for Table I) and the locus changes fastest there.
    lo, hi = device.K_Oo_min, device.K_Oo_max
    knee = min(hi, lo + 0.05 * (hi - lo))
    return np.unique(np.concatenate([np.linspace(lo, knee, n // 2), np.linspace(knee, hi, n)]))


def _closed_loop_eigenvalues(design, K) -> np.ndarray:
    from .design.loop import closed_loop
    return np.linalg.eigvals(closed_loop(design, K).F)


def _plot_poles(path: Path, design) -> None:
    dev = design.device
    K = _stiffness_grid(dev)
    plant = np.array([design.plant_poles_at(k) for k in K])
    cl = _closed_loop_eigenvalues(design, K)
    fig = figure((13.0, 4.6))
    ax_s, ax_z, ax_zz = fig.subplots(1, 3)

    # s-plane: the plant moves with the oocyte's stiffness; target and observer do not.
    for j in range(plant.shape[1]):
        sc = ax_s.scatter(plant[:, j].real, plant[:, j].imag, c=K, s=6, cmap="viridis",
                          vmin=K[0], vmax=K[-1])
    ax_s.plot(plant[0].real, plant[0].imag, "kx", ms=8, mew=2,
              label=f"plant (4), K_Oo = {K[0]:g} N/m")
    ax_s.plot(plant[-1].real, plant[-1].imag, "k+", ms=9, mew=2,
              label=f"plant (4), K_Oo = {K[-1]:g} N/m")
    ax_s.plot(design.target_poles.real, design.target_poles.imag, "s", color="tab:orange",
              ms=7, label="target model (5)")
    ax_s.plot(design.observer_poles.real, design.observer_poles.imag, "D", color="tab:red",
              ms=6, label=f"GeLESO (10), w0 = {dev.w0:g} rad/s")
    ax_s.axvline(0.0, color="k", lw=0.8)
    ax_s.axhline(0.0, color="k", lw=0.5)
    ax_s.set_xlabel("Re s [1/s]")
    ax_s.set_ylabel("Im s [rad/s]")
    ax_s.set_title("continuous poles (s-plane)", fontsize=10)
    ax_s.legend(fontsize=7, loc="center left")
    ax_s.grid(True, alpha=0.3)
    cb = fig.colorbar(sc, ax=ax_s, pad=0.02)
    cb.set_label("K_Oo [N/m]", fontsize=8)

    bound = decay_bound(dev.Ts, dev.tau_max)
    theta = np.linspace(0.0, 2.0 * np.pi, 721)
    obs_d = design.observer_poles_d
    for ax, _zoom in ((ax_z, False), (ax_zz, True)):
        ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8, label="unit circle")
        ax.plot(bound * np.cos(theta), bound * np.sin(theta), "r--", lw=0.8,
                label=f"bound |z| = exp(-Ts/τ_max) = {bound:.4f}")
        ax.scatter(cl.real.ravel(), cl.imag.ravel(), c=np.repeat(K, cl.shape[1]), s=5,
                   cmap="viridis", vmin=K[0], vmax=K[-1], label="closed loop, nominal plant")
        ax.plot(obs_d.real, obs_d.imag, "D", color="tab:red", ms=6,
                label="GeLESO, discretised")
        ax.set_xlabel("Re z")
        ax.set_ylabel("Im z")
        ax.grid(True, alpha=0.3)
        ax.set_aspect("equal")
    ax_z.set_xlim(-1.1, 1.1)
    ax_z.set_ylim(-1.1, 1.1)
    ax_z.set_title(f"discrete poles (z-plane), Ts = {dev.Ts * 1e3:g} ms", fontsize=10)
    ax_z.legend(fontsize=7, loc="lower left")
    # Zoom on the cluster near z = 1 where every mode of the loop lives.
    lo = min(float(cl.real.min()), float(obs_d.real.min())) - 0.02
    half = max(float(np.abs(cl.imag).max()), float(np.abs(obs_d.imag).max())) + 0.02
    ax_zz.set_xlim(lo, 1.0 + 0.02)
    ax_zz.set_ylim(-half, half)
    ax_zz.set_aspect("auto")
    ax_zz.set_title("z-plane, zoomed near z = 1", fontsize=10)
    fig.tight_layout()
    save(fig, path)


def _plot_certificate(path: Path, cert) -> None:
    K = cert.K_Oo
    worst = cert.rho.max(axis=(0, 2))
    fig = figure((8.0, 4.6))
    ax = fig.subplots()
    ax.plot(K, worst, "-", color="tab:blue", lw=2,
            label=f"worst of {cert.factors.shape[0]} plant corners and latency "
                  f"0..{int(cert.latencies[-1])}")
    for j, lat in enumerate(cert.latencies):
        ax.plot(K, cert.rho[0, :, j], "--" if lat == 0 else ":", lw=1.2,
                label=f"nominal plant, latency {int(lat)}")
    ax.axhline(cert.bound, color="r", lw=1.5,
               label=f"bound exp(-Ts/τ_max) = {cert.bound:.6f} (τ_max = {cert.tau_max:g} s)")
    w = cert.worst_case()
    ax.plot([w["K_Oo"]], [w["spectral_radius"]], "o", color="k", ms=7,
            label=f"worst case ρ = {w['spectral_radius']:.6f} at K_Oo = {w['K_Oo']:.4g} N/m")
    lo = float(min(worst.min(), cert.rho[0].min()))
    ax.set_ylim(lo - 0.1 * (cert.bound - lo), 1.0 + 0.05 * (1.0 - lo))
    top = 1.0 + 0.05 * (1.0 - lo)
    ax.axhspan(cert.bound, top, color="r", alpha=0.08, lw=0)
    ax.text(K[0], 0.5 * (cert.bound + 1.0), "  refused: slower than τ_max, or unstable above 1",
            fontsize=8, color="darkred", va="center")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("oocyte stiffness K_Oo [N/m]")
    ax.set_ylabel("spectral radius ρ of the closed loop")
    ax.set_title("robust-stability certificate: every case must stay below the bound",
                 fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    save(fig, path)


def _plot_load_unload(path: Path, runs: dict, device) -> None:
    fig = figure((13.0, 7.5))
    axes = fig.subplots(3, len(runs), sharex=True, squeeze=False)
    for col, (K_Oo, run) in enumerate(sorted(runs.items())):
        tr = run.trace
        t = tr["t"]
        ax_x, ax_e, ax_i = axes[:, col]
        ax_x.plot(t, (tr["x_ref"] - device.x_u) * 1e6, "k--", lw=1.2, label="reference x_ref")
        ax_x.plot(t, (tr["x_true"] - device.x_u) * 1e6, "-", color="tab:blue", lw=1,
                  label="position x (simulated indenter)")
        ax_x.axhline(0.0, color="tab:green", lw=0.8, label="oocyte surface (at x_u)")
        ax_x.set_title(f"K_Oo = {K_Oo:g} N/m: RMS error {run.figures['rms_error'] * 1e6:.3f} "
                       f"µm", fontsize=10)
        ax_e.plot(t, (tr["x_true"] - tr["x_ref"]) * 1e6, "-", color="tab:purple", lw=0.8)
        ax_i.plot(t, tr["i"] * 1e3, "-", color="tab:red", lw=0.6)
        for ax in (ax_x, ax_e, ax_i):
            ax.grid(True, alpha=0.3)
        ax_i.set_xlabel("t [s]")
        if col == 0:
            ax_x.set_ylabel("x - x_u [µm]")
            ax_e.set_ylabel("x - x_ref [µm]")
            ax_i.set_ylabel("coil current i [mA]")
            ax_x.legend(fontsize=7, loc="lower center")
    fig.suptitle("load-unload test on the generated double C (simulated indenter, camera "
                 "0.05 µm RMS noise, 1 frame latency)", fontsize=11)
    fig.tight_layout()
    save(fig, path)


# -- text ------------------------------------------------------------------------------------


def _g(v, digits: int = 4) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.{digits}g}"


def _cplx(p: complex, digits: int = 4) -> str:
    if abs(p.imag) < 1e-12 * max(1.0, abs(p.real)):
        return f"{p.real:.{digits}g}"
    return f"{p.real:.{digits}g} {'+' if p.imag >= 0 else '-'} {abs(p.imag):.{digits}g}j"


def _sampled(poles, Ts: float) -> list[complex]:
    """``exp(s Ts)`` of each pole, in mpmath and correctly rounded (the C library's ``exp``,
    ``cos`` and ``sin`` may differ in their last bits between processors)."""
    return exact.rounded(lambda: [exact.mp().exp(exact.mp().mpc(complex(s)) * Ts)
                                  for s in poles])


def _pairs(poles) -> str:
    """Conjugate pairs once, as ``a ± bj``."""
    out = []
    for p in poles:
        if p.imag < -1e-12:
            continue
        out.append(f"{p.real:.4g} ± {p.imag:.4g}j" if p.imag > 1e-12 else f"{p.real:.4g}")
    return ", ".join(out)


def _table(head, rows) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _margin_rows(margins: dict) -> list:
    rows = []
    for name, m in margins.items():
        def db(x):
            return "none" if x is None else f"{x:+.2f} dB"
        rows.append([name, _g(m["K_Oo"]), str(m["latency"]),
                     ", ".join(f"{k} x{v:g}" for k, v in m["factors"].items()),
                     db(m["gain_margin_high_dB"]), db(m["gain_margin_low_dB"]),
                     "none" if m["phase_margin_deg"] is None else
                     f"{m['phase_margin_deg']:.1f}° at {m['gain_crossover_rad_s']:.1f} rad/s",
                     "none" if m["delay_margin_s"] is None else
                     f"{m['delay_margin_s'] * 1e3:.2f} ms ({m['delay_margin_samples']:.2f} "
                     f"samples)"])
    return rows


def _check_numbers(c) -> str:
    """The headline numbers of a check, short."""
    m = c.measured
    if c.name == "certificate":
        return f"ρ = {m['worst_spectral_radius']:.6f} <= {m['bound']:.6f} ({m['cases']} cases)"
    if c.name == "host_build":
        s = m.get("state_bytes", {})
        return ", ".join(f"sizeof(virco_t) {k} {v} B" for k, v in s.items())
    if c.name == "proof":
        return (f"Frama-C {m['frama_c']} EVA: " + ", ".join(
            f"{real} {m[real]['alarms']} alarms, |i| <= i_max, the accessors finite and the "
            f"states within their bounds {'proven' if m[real]['proven'] else 'not proven'}"
            for real in ("double", "float") if real in m)
            + f", {INPUTS}, an unbounded run")
    if c.name == "mcdc":
        return f"{m['clang']}: " + ", ".join(
            f"{real} MC/DC {m[real]['conditions_covered'][0]}/{m[real]['conditions_covered'][1]}"
            f" conditions ({m[real]['justified']} justified), decisions "
            f"{m[real]['decisions_covered'][0]}/{m[real]['decisions_covered'][1]}, outcomes "
            f"{m[real]['outcomes_covered'][0]}/{m[real]['outcomes_covered'][1]}"
            for real in ("double", "float") if real in m)
    if c.name == "double_vs_reference":
        return ", ".join(f"{k} N/m: {v['max_relative_deviation']:.2g}" for k, v in m.items())
    if c.name == "tracking":
        return ", ".join(f"{k} N/m: {v['rms_error_m'] * 1e6:.3f} µm" for k, v in m.items())
    if c.name == "float_vs_reference":
        return ", ".join(f"{k} N/m: {v['max_current_error_A'] * 1e3:.3g} mA, "
                         f"{v['max_position_estimate_error_m'] * 1e9:.3g} nm" for k, v in m.items())
    if c.name == "cross_build" and m:
        return (f"flash {m['flash_bytes']} B, state {m['state_bytes']} B, step stack "
                f"{m['step_stack_bytes']} B")
    if c.name == "pil" and m:
        return ", ".join(f"{k} N/m: {v['steps']} steps, "
                         f"{sum(v['differing_samples'].values())} differing" for k, v in m.items())
    if c.name == "sanitizers" and m:
        return ", ".join(f"{k}: {v['closed_loop_steps']} closed-loop steps, "
                         f"{v['fuzz_samples']} fuzz inputs, {v['differing_samples']} differing"
                         for k, v in m.items())
    if c.name == "misra" and m:
        return (f"{m['findings']} findings, all recorded deviations "
                f"({', '.join(m['deviated_findings_by_rule'])})" if not m["uncovered"]
                else f"{m['uncovered']} findings not recorded")
    if c.name == "identification_within_box" and m:
        return ", ".join(f"{k} ±{v * 100:.2f} %" for k, v in m["relative_half_width"].items())
    return ""


def _markdown(device, folders, checks, runs, identification, figures: bool) -> str:
    design = folders["float"].design
    doc = folders["float"].design_json
    cert = folders["float"].assurance.certificate
    w = cert.worst_case()
    by = {c.name: c for c in checks}
    L = [f"# Design report: VIRCO firmware for device {_code(device.name)}", ""]
    passed = [c.name for c in checks if c.status == "passed"]
    skipped = [c for c in checks if c.status == "skipped"]
    # The verdict as the manifest records it (a failed build writes no report).
    result = "incomplete" if skipped else "passed"
    L += [f"Serial number: `{device.serial}` (`VIRCO_SERIAL` in `float/virco.h` and "
          f"`double/virco.h`).", "",
          f"**Result: {result}.** " + (
              (f"All {len(checks)} checks ran and passed." if "identification_within_box" in by
               else f"All {len(checks)} checks that apply ran and passed "
                    f"(`identification_within_box` does not apply: the device file records no "
                    f"identification, so the certificate's box is taken as given).")
              if not skipped else
              f"{len(skipped)} check(s) could not run ({', '.join(c.name for c in skipped)}): "
              "this build was written with `--allow-skip`, it is **not for flashing**, and "
              "`virco verify` refuses it."), ""]
    L += [f"Built by `virco build`. {len(passed)} checks passed"
          + (f", {len(skipped)} skipped ({'; '.join(f'{c.name}: {c.reason}' for c in skipped)})"
             if skipped else "") + ". The firmware to flash on the Cortex-M4F is `float/`; "
          "`double/` is the same design in double precision, the one checked against the "
          "reference. `manifest.json` lists every file with its SHA-256 and the tools used.", ""]

    # -- the argument --
    L += ["## Why this firmware is safe to flash", ""]
    tau = w["time_constant"]
    L.append(f"1. **It settles for every oocyte, not one.** The robust-stability certificate "
             f"checked the discrete closed loop (plant (4) on an elastic oocyte, the discretised "
             f"GeLESO, the control law, camera latency) at {cert.rho.size} cases: "
             f"{cert.K_Oo.size} stiffnesses K_Oo in [{cert.K_Oo[0]:g}, {cert.K_Oo[-1]:g}] N/m, "
             f"latency 0..{int(cert.latencies[-1])} frames, the centre and corners of "
             f"±{cert.uncertainty * 100:g} % on m, K_v, K_m, K_e. The worst spectral radius is "
             f"{w['spectral_radius']:.6f} <= {cert.bound:.6f} = exp(-Ts/τ_max): the slowest "
             f"mode decays with a time constant of {_g(tau, 3)} s <= τ_max = {cert.tau_max:g} s "
             f"(worst at K_Oo = {w['K_Oo']:.4g} N/m, latency {w['latency']}). Figure "
             f"`certificate.png`.")
    mw = doc["margins"]["worst"]
    mn = doc["margins"]["K_Oo_min"]
    L.append(f"2. **It has room to spare.** Loop broken at the coil current: phase margin "
             f"{_g(mn['phase_margin_deg'], 3)}° and delay margin "
             f"{_g(mn['delay_margin_samples'], 3)} samples for the nominal free indenter, "
             f"{_g(mw['phase_margin_deg'], 3)}° and {_g(mw['delay_margin_samples'], 3)} samples "
             f"in the certificate's worst case; the coil gain may vary by "
             f"{_g(mw['gain_margin_low'], 3)}x to {_g(mw['gain_margin_high'], 3)}x there.")
    if identification is not None:
        box = by.get("identification_within_box")
        worst_rel = max(e.relative for e in (identification.K_v, identification.K_m,
                                             identification.K_e) if e.std > 0) \
            if any(e.std > 0 for e in (identification.K_v, identification.K_m,
                                       identification.K_e)) else 0.0
        L.append(f"3. **The plant is this indenter's.** m, K_v, K_m, K_e, x_u were identified "
                 f"from its own records; the 95 % confidence intervals are at most "
                 f"±{worst_rel * 100:.2f} %, inside the certificate's ±{cert.uncertainty * 100:g}"
                 f" % box ({box.status if box else 'not checked'}).")
    else:
        L.append(f"3. **The plant is the device file's** ({_code(device.name + '.toml')}, "
                 f"SHA-256 in the "
                 f"manifest); the certificate covers deviations of the true plant of up to "
                 f"±{cert.uncertainty * 100:g} % on m, K_v, K_m, K_e.")
    code = [by[n] for n in ("double_vs_reference", "float_vs_reference", "sanitizers", "misra",
                            "proof", "mcdc", "cross_build", "pil") if n in by]
    L.append("4. **The C is the design.** " + "; ".join(
        f"`{c.name}` {c.status}" + (f" ({_check_numbers(c)})" if c.status == "passed" else
                                    f" ({c.reason})") for c in code) + ".")
    if "tracking" in by:
        L.append(f"5. **It does the job.** Load-unload tracking RMS "
                 f"{_check_numbers(by['tracking'])} (requirement <= 0.5 µm); figure "
                 f"`load_unload.png`.")
    L.append("")

    # -- parameters --
    copy = f"{device.name}.toml"
    generate = ["virco", "generate", "--device", copy]
    L += ["## Parameters", "", f"The device file as built ({_code(copy)})."
          + (" Plant values identified with 95 % confidence intervals." if identification
             else "") + " Sections of the simulation-only baselines (" + ", ".join(
              f"`[{law}]`" for law in LAWS if law != "virco") + ") are not part of this "
          "firmware and are left out.", ""]
    est = {e.name: e for e in identification.estimates} if identification else {}
    rows = []
    for f in SCHEMA:
        if f.section in LAWS:
            continue
        v = device.values[f.name]
        e = est.get(f.key)
        ci = ""
        if e is not None:
            ci = (f"[{e.interval[0]:.5g}, {e.interval[1]:.5g}] ({_text(e.source)})"
                  if e.std > 0 else _text(e.source))
        rows.append([f"`{f.name}`", v if isinstance(v, str) else _g(v, 6), f.unit,
                     f.meaning] + ([ci] if identification else []))
    L += _table(["key", "value", "unit", "meaning"] + (["95 % CI / source"] if identification
                                                         else []), rows)
    L.append("")

    # -- poles --
    Ts = device.Ts
    L += ["## Poles", "", "Continuous poles s and their discrete images z = exp(s Ts), "
          f"Ts = {Ts * 1e3:g} ms.", ""]
    rows = []
    for K in sorted({device.K_Oo_min, 0.006, 0.02, device.K_Oo_max}):
        if device.K_Oo_min <= K <= device.K_Oo_max:
            p = design.plant_poles_at(K)
            rows.append([f"plant (4), K_Oo = {K:g} N/m", _pairs(p), _pairs(_sampled(p, Ts))])
    rows.append(["target model (5)", _pairs(design.target_poles),
                 _pairs(_sampled(design.target_poles, Ts))])
    rows.append([f"GeLESO (10), w0 = {device.w0:g} rad/s, {device.gains} gains",
                 _pairs(design.observer_poles), _pairs(design.observer_poles_d)
                 + f" (discretised, {device.method})"])
    for K in (device.K_Oo_min, device.K_Oo_max):
        ev = _closed_loop_eigenvalues(design, np.array([K]))[0]
        dom = ev[np.argmax(np.abs(ev))]
        rows.append([f"closed loop, nominal plant, K_Oo = {K:g} N/m", "-",
                     f"slowest {_cplx(dom, 6)}, |z| = {abs(dom):.6f}"])
    L += _table(["system", "s [1/s]", "z"], rows)
    L += ["", "![poles](poles.png)" if figures else "(figures not drawn: see the checks)", ""]

    # -- certificate --
    L += ["## Robust-stability certificate", "",
          cert.message() + ".", "",
          "Worst spectral radius by latency: " + ", ".join(
              f"{k} frame(s) {v:.6f}" for k, v in
              doc["certificate"]["worst_spectral_radius_by_latency"].items())
          + f"; nominal plant {doc['certificate']['nominal_plant_spectral_radius']:.6f}.", "",
          f"Model: {doc['certificate']['model']}.", ""]
    L += ["![certificate](certificate.png)" if figures else "", ""]

    # -- hold check --
    hold = folders["float"].assurance.hold
    if hold is not None:
        from .design.hold import CAMERA_NOISE

        L += ["## Hold check", "",
              "The firmware's own arithmetic in a nonlinear closed loop on the nominal plant: the "
              "coil current saturating at i_max, readings from the paper's sub-pixel tracker "
              f"(white noise of {CAMERA_NOISE * 1e6:g} µm RMS, not rounded to pixels), the loading "
              "test into the stiffest certified oocyte (design/hold.py).", "",
              hold.summary() + ".", ""]

    # -- margins, noise --
    L += ["## Stability margins", "",
          "Loop broken at the coil current (the plant receives the external current, the "
          "firmware runs on its own command): gain margins up and down (the free indenter is "
          "open-loop unstable, so there is a lower one), phase margin, and the delay margin "
          "(smallest added transport delay that destabilises).", ""]
    L += _table(["case", "K_Oo [N/m]", "latency", "plant", "gain margin up", "gain margin down",
                 "phase margin", "delay margin"], _margin_rows(doc["margins"]))
    L += ["", "## Noise", "",
          "Stationary RMS responses to white camera noise (discrete Lyapunov equation), per "
          "1 µm RMS and at the paper's tracker (0.05 µm RMS).", ""]
    rows = []
    for name, n in doc["noise"].items():
        if not isinstance(n, dict):
            continue
        rows.append([name, _g(n["K_Oo"]), _g(n["current_A_per_um"] * 1e3, 4),
                     _g(n["current_A_per_um"] * 0.05e3, 3), _g(n["position_um_per_um"], 4),
                     _g(n["position_um_per_um"] * 0.05e3, 3),
                     _g(n["estimate_um_per_um"], 4)])
    L += _table(["case", "K_Oo [N/m]", "current [mA/µm]", "current at 0.05 µm [mA]",
                 "position [µm/µm]", "position at 0.05 µm [nm]", "estimate x̂ [µm/µm]"], rows)
    L.append("")

    # -- load-unload --
    if runs:
        L += ["## Load-unload response", "",
              "The paper's test (Fig. 5): from 2 µm before the oocyte (out of contact, where the "
              "free indenter is unstable), 10 µm into it at 5 µm/s and back out, on the "
              "generated double C closing the loop on the simulated indenter.", ""]
        rows = []
        for K, r in sorted(runs.items()):
            f = r.figures
            rows.append([_g(K), f"{f['rms_error'] * 1e6:.3f}", f"{f['max_error'] * 1e6:.3f}",
                         f"{f['peak_current'] * 1e3:.1f}", f"{f['current_noise'] * 1e3:.1f}",
                         f"{f['max_force'] * 1e9:.1f}", _g(f["lost"])])
        L += _table(["K_Oo [N/m]", "RMS error [µm]", "max error [µm]", "peak current [mA]",
                     "current noise [mA]", "max force [nN]", "lost"], rows)
        L += ["", "![load-unload](load_unload.png)" if figures else "", ""]

    # -- camera-fault envelope --
    env = next((c for c in checks if c.name == "camera_envelope"), None)
    if env is not None and env.measured:
        m = env.measured
        L += ["## Camera-fault envelope", "",
              f"{m['cells']} freezes and dropouts (1 ms to 3 s, every phase of the load/unload "
              f"test, three oocyte models, 0.006-0.05 N/m, 0-50 nm of camera noise) and "
              f"{m['runs_without_fault']} runs of 60 s without a fault, on the float firmware "
              f"in C (docs/firmware.md, \"Measured envelope\"): at most "
              f"{m['past_reference_max'] * 1e6:.2f} µm past the reference, "
              f"{m['force_ratio_max']:.3f} F_max; {m['latched_below_max_dropout']} latches "
              f"below max_dropout; {m['late_alarm_cells']} cells with an alarm bit more than "
              f"0.5 s after the fault; {m['alarm_runs_without_fault']} runs without a fault "
              f"with an alarm bit.", ""]
        L += ["![camera envelope](camera_envelope.png)" if figures else "", ""]

    # -- checks --
    L += ["## Checks", ""]
    L += _table(["check", "status", "measured", "requirement"],
                [[f"`{c.name}`", c.status, _check_numbers(c) or (c.reason or ""),
                  c.requirement] for c in checks])
    L += ["", "## Reproduce", "",
          f"In the build folder, {_code(shlex.join([*generate, '--out', 'double']))} and "
          f"{_code(shlex.join([*generate, '--real', 'float', '--out', 'float']))} "
          f"regenerate the "
          "firmware byte for byte with the toolchain recorded in `manifest.json`.", ""]
    return "\n".join(L)


def draw_figures(folder: Path, device, folders: dict, runs: dict, envelope=None) -> Check:
    """Draw the report's figures into ``folder``; returns the ``report_figures`` check.
    ``envelope``: the camera-fault envelope's result, drawn as its heat maps.

    The figures need no check's outcome, so a build draws them while its last checks run.
    Without matplotlib nothing is drawn and the check is skipped.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    req = f"the report's figures ({', '.join(FIGURES)}) are drawn (matplotlib, Agg)"
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return Check("report_figures", "skipped", req,
                     reason="matplotlib not installed (pip install matplotlib)")
    _plot_poles(folder / "poles.png", folders["float"].design)
    _plot_certificate(folder / "certificate.png", folders["float"].assurance.certificate)
    if runs:
        _plot_load_unload(folder / "load_unload.png", runs, device)
    if envelope is not None:
        from .harness.experiments.plots import plot_camera_envelope
        plot_camera_envelope(envelope, device, folder / "camera_envelope.png")
    return Check("report_figures", "passed", req,
                 {"figures": [f for f in FIGURES if (folder / f).is_file()]})


def write_text(folder: Path, device, folders: dict, checks: list, runs: dict,
               identification, figures: Check) -> None:
    """Write ``report.md`` into ``folder``: every check, ``figures`` (of :func:`draw_figures`)
    last."""
    text = _markdown(device, folders, checks + [figures], runs, identification,
                     figures.status == "passed")
    (Path(folder) / "report.md").write_text(text, encoding="utf-8")


def write_report(folder: Path, device, folders: dict, checks: list, runs: dict,
                 identification=None):
    """Write ``report.md`` and its figures into ``folder``; returns the ``report_figures`` check.

    Without matplotlib the text is written without figures and the check is skipped.
    """
    check = draw_figures(folder, device, folders, runs)
    write_text(folder, device, folders, checks, runs, identification, check)
    return check
