"""Figures of the scenarios, drawn as the paper draws them (matplotlib, imported lazily).

Every function takes ``results`` (label ->
:class:`~virco.harness.experiments.scenarios.ScenarioResult`;
a label starts with the controller's name, ``"VIRCO"`` or ``"PID"``), the device and the path of
the PNG to write. :data:`PLOTS` maps a scenario name to its function. Axes are in µm, nN, ms or
s as the paper's figures are; forces are plotted as the force *applied to* the oocyte
(``-F_Oo``, positive), the usual sign of a force-indentation curve.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DPI", "METADATA", "figure", "save", "controller_color", "PLOTS", "plot_load_unload",
           "plot_free_response", "plot_force_indentation", "plot_contact_loss",
           "plot_stiffness_sweep", "plot_camera_envelope"]

_COLORS = {"VIRCO": "tab:blue", "PID": "tab:red"}
_STYLES = {"elastic": "-", "hertz": "--", "viscoelastic": ":"}


def _controller(label: str) -> str:
    return label.split(",")[0].strip()


#: Resolution of every figure virco draws (scenarios, tune, the build's report) [dots per inch].
DPI = 110
#: PNG metadata: matplotlib writes its version as "Software" by default; it is dropped, so that a
#: figure depends on what it shows only (a build's report is hashed into its manifest).
METADATA = {"Software": None}


def figure(size: tuple[float, float]):
    """A matplotlib ``Figure`` of ``size`` inches on the Agg canvas: files only, no display and
    no pyplot state (so figures drawn in one process never leak into each other)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save(fig, path) -> None:
    """Lay the figure out and write it as PNG, in virco's resolution and metadata."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata=METADATA)


def controller_color(label: str) -> str:
    """The colour of a controller (``"VIRCO"``, ``"PID"``, or a label starting with one)."""
    return _COLORS.get(_controller(label), "tab:green")


def plot_load_unload(results: dict, device, path) -> None:
    """Fig. 5: indenter position and reference against time, one row per stiffness."""
    stiff = sorted({r.figures["K_Oo"] for r in results.values()})
    fig = figure((11, 2.8 * len(stiff) + 0.4))
    axes = fig.subplots(len(stiff), 2,
                             squeeze=False, sharex=True)
    for row, K in enumerate(stiff):
        ax, ax_e = axes[row]
        first = True
        for label, res in results.items():
            if res.figures["K_Oo"] != K:
                continue
            tr = res.trace
            t = tr["t"] - tr["t"][0]
            if first:
                ax.plot(t, tr["x_ref"] * 1e6, "k--", lw=1.0, label="reference $x_{ref}$")
                ax.plot(t, tr["x_c"] * 1e6, color="0.6", lw=1.0, label="oocyte surface $x_c$")
                first = False
            name = _controller(label)
            rms = res.figures["rms_error"] * 1e6
            ax.plot(t, tr["x_true"] * 1e6, color=controller_color(label), lw=1.2,
                    label=f"{name} ($x_{{id}}$, RMS error {rms:.2f} µm)")
            ax_e.plot(t, (tr["x_true"] - tr["x_ref"]) * 1e6, color=controller_color(label), lw=0.8,
                      label=name)
        ax.set_ylabel("position [µm]")
        ax.set_title(f"load-unload, $K_{{Oo}}$ = {K:g} N/m", fontsize=10)
        ax.legend(fontsize=8, loc="lower center")
        ax.grid(alpha=0.3)
        ax_e.set_ylabel("$x_{id} - x_{ref}$ [µm]")
        ax_e.set_title("tracking error", fontsize=10)
        ax_e.axhline(0.0, color="k", lw=0.5)
        ax_e.legend(fontsize=8)
        ax_e.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    save(fig, path)


def plot_free_response(results: dict, device, path) -> None:
    """Fig. 2: the free indenter held, released at t = 0, running away; log scale with the fit."""
    fig = figure((11, 4))
    ax, ax_log = fig.subplots(1, 2)
    for label, res in results.items():
        tr, f = res.trace, res.figures
        off = np.flatnonzero(tr["phase"] == 0)
        t = tr["t"] - tr["t"][off[0]]
        ax.plot(t * 1e3, tr["x_meas"] * 1e6, color=controller_color(label), lw=1.2,
                label=f"{_controller(label)} on, then off")
        x_free = tr["x_meas"][off] - device.x_u
        ax_log.semilogy(t[off], np.abs(x_free) * 1e6, color=controller_color(label), lw=1.2,
                        label=f"{_controller(label)}: fitted rate "
                              f"{f.get('divergence_rate', np.nan):.3f} 1/s")
    ax.axvline(0.0, color="k", lw=0.8, ls="--")
    ax.axhline(device.x_u * 1e6, color="0.5", lw=0.8)
    ax.annotate("controller switched off", (0.0, ax.get_ylim()[1]), xytext=(5, -15),
                textcoords="offset points", fontsize=8)
    ax.set_xlabel("time after switch-off [ms]")
    ax.set_ylabel("measured position $x^m_{id}$ [µm]")
    ax.set_title("open-loop free response without oocyte (Fig. 2)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    first = next(iter(results.values()))
    off = np.flatnonzero(first.trace["phase"] == 0)
    t_free = first.trace["t"][off] - first.trace["t"][off[0]]
    pole = first.figures["plant_pole"]
    # Anchored at the last reading: late in the run only the unstable mode is left.
    x_end = abs(first.trace["x_meas"][off[-1]] - device.x_u)
    ax_log.semilogy(t_free, x_end * 1e6 * np.exp(pole * (t_free - t_free[-1])), "k--", lw=1.0,
                    label=f"slope of the plant pole {pole:.3f} 1/s, eq. (4)")
    ax_log.set_xlabel("time after switch-off [s]")
    ax_log.set_ylabel("$|x^m_{id} - x_u|$ [µm]")
    ax_log.set_title("divergence on a log scale", fontsize=10)
    ax_log.legend(fontsize=8, loc="upper left")
    ax_log.grid(alpha=0.3, which="both")
    save(fig, path)


def _moving_average(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples (NaN-free input), same length."""
    if n <= 1 or y.size < n:
        return y
    kernel = np.ones(n) / n
    return np.convolve(np.pad(y, (n // 2, n - 1 - n // 2), mode="edge"), kernel, mode="valid")


#: Moving-average window of the plotted force estimate [s]: 50 ms is 0.25 µm of travel at the
#: paper's 5 µm/s, below the curve's features, and cuts the estimate's camera noise by ~7.
SMOOTHING = 0.05


def _plot_eslkf(ax, tr: dict, d: np.ndarray) -> None:
    """The ES-LKF's force on a force-indentation panel: raw, no average, aligned like the
    GeLESO estimate (the prediction after step k-1 drawn at sample k)."""
    if "force_eslkf" not in tr:
        return
    P = -np.concatenate([[tr["force_eslkf"][0]], tr["force_eslkf"][:-1]]) * 1e9
    ax.plot(d, P, color="tab:orange", lw=0.9, label="ES-LKF, raw (no averaging)")


def plot_force_indentation(results: dict, device, path) -> None:
    """Fig. 6: force applied to the oocyte against indentation depth, loading and unloading.

    One panel per controller: the raw GeLESO estimate (light), its 50 ms moving average on the
    loading (solid) and unloading (dashed) branches, the ES-LKF's raw estimate (orange, not
    averaged) and the plant's true force (black) on top.
    """
    n = len(results)
    fig = figure((6.5 * n, 5))
    axes = fig.subplots(1, n, squeeze=False, sharey=True)
    n_avg = max(int(round(SMOOTHING / device.Ts)), 1)
    for ax, (label, res) in zip(axes[0], results.items()):
        tr, f = res.trace, res.figures
        d = (tr["x_true"] - tr["x_c"]) * 1e6
        P_raw = -np.concatenate([[tr["force_estimate"][0]], tr["force_estimate"][:-1]]) * 1e9
        P_avg = _moving_average(P_raw, n_avg)
        dr = np.diff(tr["x_ref"], prepend=tr["x_ref"][0])
        line_color = controller_color(label)
        ax.plot(d, P_raw, color=line_color, lw=0.4, alpha=0.25, label="GeLESO estimate, raw")
        for mask, style, branch in ((dr > 0, "-", "loading"), (dr < 0, "--", "unloading")):
            ax.plot(np.where(mask, d, np.nan), np.where(mask, P_avg, np.nan), style,
                    color=line_color, lw=1.8, label=f"GeLESO estimate, {branch} (50 ms average)")
        _plot_eslkf(ax, tr, d)
        ax.plot(d, -tr["force_true"] * 1e9, "k-", lw=0.9, label="true force (plant)")
        ax.axvline(0.0, color="0.5", lw=0.8)
        extra = ""
        if "stiffness_linear" in f:
            extra = (f"\nloading fits: linear {f['stiffness_linear']:.4g} N/m, "
                     f"Hertz {f['stiffness_hertz']:.3g} N/m$^{{1.5}}$")
        if "eslkf_error_rms" in f:
            extra += (f"\nforce error RMS: GeLESO {f['force_error_rms'] * 1e9:.2f} nN, "
                      f"ES-LKF {f['eslkf_error_rms'] * 1e9:.2f} nN")
        if f.get("preload", 0.0) > 0.0:
            extra += f"\npreload {f['preload'] * 1e9:.2f} nN"
        ax.set_title(f"{_controller(label)}: {f.get('model', '')} oocyte, "
                     f"$K_{{Oo}}$ = {f.get('K_Oo', np.nan):g} N/m{extra}", fontsize=9)
        ax.set_xlabel("indentation depth $x_{id} - x_c$ [µm]")
        ax.legend(fontsize=8, loc="upper left")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("force applied to the oocyte $-F_{Oo}$ [nN]")
    fig.suptitle("force-indentation (Fig. 6)", fontsize=10)
    save(fig, path)


def plot_contact_loss(results: dict, device, path) -> None:
    """Position, reference and oocyte surface against time; true force underneath."""
    fig = figure((10, 6))
    ax, ax_f = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    first = True
    for label, res in results.items():
        tr = res.trace
        t = tr["t"] - tr["t"][0]
        if first:
            ax.plot(t, tr["x_ref"] * 1e6, "k--", lw=1.0, label="reference")
            ax.plot(t, tr["x_c"] * 1e6, color="0.6", lw=1.5, label="oocyte surface $x_c$")
            first = False
        ax.plot(t, tr["x_true"] * 1e6, color=controller_color(label), lw=1.2,
                label=f"{_controller(label)} ($x_{{id}}$)")
        ax_f.plot(t, -tr["force_true"] * 1e9, color=controller_color(label), lw=1.0,
                  label=_controller(label))
    ax.set_ylabel("position [µm]")
    ax.set_title("contact loss: the oocyte is withdrawn and brought back", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    ax_f.set_ylabel("$-F_{Oo}$ [nN]")
    ax_f.set_xlabel("time [s]")
    ax_f.legend(fontsize=8)
    ax_f.grid(alpha=0.3)
    save(fig, path)


def _plot_force_errors(ax, results: dict) -> None:
    """RMS error of both force estimates against stiffness (the sweep's right panel)."""
    for label, res in results.items():
        for model in dict.fromkeys(r["model"] for r in res.rows):
            rows = [r for r in res.rows if r["model"] == model and "eslkf_error_rms" in r]
            K = [r["K_Oo"] for r in rows]
            for key, marker, name in (("force_error_rms", "o", "GeLESO"),
                                      ("eslkf_error_rms", "s", "ES-LKF")):
                ax.plot(K, [r[key] * 1e9 for r in rows], _STYLES.get(model, "-"),
                        marker=marker,
                        color=controller_color(label) if name == "GeLESO" else "tab:orange",
                        label=f"{_controller(label)}, {model}: {name}")
    ax.set_xlabel("oocyte stiffness $K_{Oo}$ [N/m]")
    ax.set_ylabel("RMS force error [nN]")
    ax.set_title("force estimates against the plant's force (ES-LKF raw)", fontsize=10)
    ax.set_ylim(bottom=0.0)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)


def plot_stiffness_sweep(results: dict, device, path) -> None:
    """RMS tracking error against stiffness, per controller and oocyte model; beside it the
    RMS error of both force estimates."""
    fig = figure((13, 4.5))
    ax, ax_f = fig.subplots(1, 2)
    _plot_force_errors(ax_f, results)
    for label, res in results.items():
        for model in dict.fromkeys(r["model"] for r in res.rows):
            rows = [r for r in res.rows if r["model"] == model]
            K = [r["K_Oo"] for r in rows]
            rms = [r["rms_error"] * 1e6 for r in rows]
            ax.semilogy(K, rms, _STYLES.get(model, "-"), marker="o", color=controller_color(label),
                        label=f"{_controller(label)}, {model}")
            lost = [(k, e) for k, e, r in zip(K, rms, rows) if r["lost"]]
            if lost:
                ax.plot(*zip(*lost), "kx", ms=10)
    ax.axhline(0.5, color="k", lw=0.8, ls="--", label="0.5 µm")
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter
    ax.yaxis.set_major_locator(FixedLocator([0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20]))
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("oocyte stiffness $K_{Oo}$ [N/m]")
    ax.set_ylabel("RMS tracking error [µm]")
    ax.set_title("load-unload over the stiffness range (x: indenter lost)", fontsize=10)
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3, which="both")
    save(fig, path)


#: Scenario name -> plotting function ``(results, device, path)``.
def plot_camera_faults(results: dict, device, path) -> None:
    """Position and reference with the camera's failures shaded; the tracking error; the
    firmware's status bits (frozen, reading not used, re-seeded, fault) against time."""
    fig = figure((10, 8))
    ax, ax_e, ax_s = fig.subplots(3, 1, sharex=True,
                                  gridspec_kw={"height_ratios": [3, 2, 1.4]})
    first = True
    for row, (label, res) in enumerate(results.items()):
        tr = res.trace
        t = tr["t"] - tr["t"][0]
        if first:
            ax.plot(t, tr["x_ref"] * 1e6, "k--", lw=1.0, label="reference $x_{ref}$")
            ax.plot(t, tr["x_c"] * 1e6, color="0.6", lw=1.0, label="oocyte surface $x_c$")
            faulty = tr["faults"] > 0
            for a in (ax, ax_e):
                a.fill_between(t, 0, 1, where=faulty, color="tab:red", alpha=0.12,
                               transform=a.get_xaxis_transform(), label="camera failing")
            first = False
        name = _controller(label)
        ax.plot(t, tr["x_true"] * 1e6, color=controller_color(label), lw=1.2,
                label=f"{name} $x_{{id}}$")
        ax_e.plot(t, (tr["x_true"] - tr["x_ref"]) * 1e6, color=controller_color(label), lw=0.8,
                  label=name)
        for k, (bit, _what) in enumerate(((16, "frozen"), (2, "not used"), (32, "re-seeded"),
                                         (8, "fault"))):
            on = (tr["status"] & bit) != 0
            y = k + 0.3 * row
            ax_s.plot(t[on], np.full(on.sum(), y), "|", color=controller_color(label), ms=6,
                      label=name if k == 0 else None)
    ax_s.set_yticks(range(4), ["FROZEN", "MEAS_REJECTED", "RESEEDED", "FAULT"], fontsize=8)
    ax_s.set_ylim(-0.5, 4.0)
    ax.set_ylabel("position [µm]")
    ax.set_title("camera faults during the load-unload test", fontsize=10)
    ax.legend(fontsize=8, loc="lower center")
    ax_e.set_ylabel("$x_{id} - x_{ref}$ [µm]")
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.legend(fontsize=8)
    ax_s.legend(fontsize=8, loc="upper right")
    ax_s.set_xlabel("time [s]")
    for a in (ax, ax_e, ax_s):
        a.grid(alpha=0.3)
    save(fig, path)


PLOTS = {
    "camera-faults": plot_camera_faults,
    "load-unload": plot_load_unload,
    "free-response": plot_free_response,
    "force-indentation": plot_force_indentation,
    "contact-loss": plot_contact_loss,
    "stiffness-sweep": plot_stiffness_sweep,
}


def plot_camera_envelope(result, device, path, past_bound: float = 2e-6,
                         force_bound: float = 1.0) -> None:
    """Heat maps of the camera-fault envelope (harness/experiments/envelope.py) over fault
    duration x phase, one column per fault kind: the worst true position past the reference
    [µm] (top) and the worst peak force on the oocyte over ``F_max`` (bottom), each cell the
    worst over the oocytes and noises, annotated with its value and whether a fault latched.
    Green below the bound, red above it (``past_bound`` [m], ``force_bound`` [F_max]).

    ``result``: an :class:`~virco.harness.experiments.envelope.EnvelopeResult` or its JSON
    (``to_json()``). Not in :data:`PLOTS`: it draws a matrix, not scenario runs.
    """
    from matplotlib.colors import TwoSlopeNorm

    worst = result["worst"] if isinstance(result, dict) else result.worst
    kinds = list(dict.fromkeys(w["kind"] for w in worst))
    durations = sorted({w["duration"] for w in worst})
    phases = list(dict.fromkeys(w["phase"] for w in worst))
    fig = figure((6.2 * len(kinds) + 1.0, 7.0))
    axes = fig.subplots(2, len(kinds), squeeze=False)
    rows = (("past_reference", 1e6, past_bound * 1e6, "worst $x_{id} - x_{ref}$ [µm]"),
            ("force_ratio", 1.0, force_bound, "worst peak force / $F_{max}$"))
    for r, (key, scale, bound, label) in enumerate(rows):
        values = np.full((len(kinds), len(phases), len(durations)), np.nan)
        latched = np.zeros(values.shape, bool)
        for w in worst:
            at = (kinds.index(w["kind"]), phases.index(w["phase"]),
                  durations.index(w["duration"]))
            values[at] = np.nan if w[key] is None else w[key] * scale
            latched[at] = w["latched"] > 0
        top = np.nanmax(values) if np.isfinite(values).any() else bound
        norm = TwoSlopeNorm(vmin=min(0.0, float(np.nanmin(values))) if np.isfinite(
            values).any() else 0.0, vcenter=bound, vmax=max(float(top), 2.0 * bound))
        for c, kind in enumerate(kinds):
            ax = axes[r][c]
            image = ax.imshow(values[c], cmap="RdYlGn_r", norm=norm, aspect="auto")
            for i in range(len(phases)):
                for j in range(len(durations)):
                    v = values[c, i, j]
                    text = ("" if not np.isfinite(v)
                            else f"{v:.2f}" if abs(v) < 10 else f"{v:.0f}")
                    ax.text(j, i, text + ("\nL" if latched[c, i, j] else ""), ha="center",
                            va="center", fontsize=6.5)
            ax.set_xticks(range(len(durations)),
                          [f"{d * 1e3:g}" for d in durations], fontsize=7, rotation=45)
            ax.set_yticks(range(len(phases)), phases, fontsize=8)
            ax.set_xlabel("fault duration [ms]")
            ax.set_title(f"{kind}: {label}" + (" (L: latched)" if r == 0 else ""),
                         fontsize=9)
            fig.colorbar(image, ax=ax, shrink=0.85).ax.axhline(bound, color="k", lw=1.0)
    fig.suptitle(f"camera-fault envelope, worst over oocytes and camera noise "
                 f"(bounds: {past_bound * 1e6:g} µm, {force_bound:g} $F_{{max}}$)",
                 fontsize=10)
    save(fig, path)
