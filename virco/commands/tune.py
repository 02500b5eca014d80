"""Sweep the GeLESO setting w0 (and the integral gain K_i) and print the trade-offs.

For each value: the continuous observer poles; how fast the virtual-input estimate converges
(1 % settling of I_hat after a step of the virtual input, measured on the discrete observer,
and the decay time of the slowest observer mode); the coil-current and position noise per µm RMS
of camera noise (discrete Lyapunov equation, worst of K_Oo_min and K_Oo_max); the robust-stability
certificate's worst spectral radius; and the RMS tracking error of the paper's load-unload test
(reference controller on the simulated indenter, ideal camera, worst over the stiffnesses).
Designs the certificate refuses are marked REFUSED: `virco generate` would not build them.
--json FILE writes every row (SI units; keys in docs/results.md).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os

import numpy as np

from ..design.certificate import certify, decay_bound
from ..design.convergence import convergence_time, slowest_mode_time
from ..design.device import Device
from ..design.noise import noise_figures
from ..design.synthesis import make_design
from ..progress import bar, emit
from .aliases import hidden_alias, spelled
from .device_options import device_from_args, device_help, set_help
from .output_options import add_force_argument, claim_outputs, write_claimed

__all__ = ["TuneRow", "parse_values", "sweep", "iter_sweep", "tracking_rms", "format_table",
           "format_header", "format_row", "format_footer", "plot"]

#: Oocyte stiffnesses of the tracking test [N/m]: the paper's measured range (Section II).
TRACKING_STIFFNESSES = (0.006, 0.02, 0.05)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", metavar="FILE", help=device_help())
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=set_help())
    parser.add_argument("--w0", default="80:300:20", metavar="SPEC",
                        help="w0 values [rad/s]: START:STOP:STEP (STOP included) or a "
                             "comma-separated list (default %(default)s)")
    parser.add_argument("--k-i", dest="K_i", default=None, metavar="LIST",
                        help="integral gains K_i [A/(m*s)], comma-separated (default: the "
                             "device's)")
    hidden_alias(parser, "--K_i", dest="K_i")
    parser.add_argument("--stiffness", action="append", default=None, metavar="K[,K...]",
                        help="oocyte stiffnesses K_Oo [N/m] of the tracking test, "
                             "comma-separated or repeated (default "
                             + ",".join(f"{k:g}" for k in TRACKING_STIFFNESSES) + ")")
    parser.add_argument("--no-tracking", action="store_true",
                        help="skip the load-unload simulations (the other columns are fast)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="also draw the trade-off curves into this PNG (needs matplotlib)")
    parser.add_argument("--json", metavar="FILE",
                        help="write every row as JSON (SI units; keys in docs/results.md)")
    add_force_argument(parser)


#: Most values one option of the sweep may give (each costs a certificate, ~0.1 s).
MAX_VALUES = 1000


def parse_values(text: str, name: str) -> list[float]:
    """``"80:300:20"`` (STOP included) or ``"100,140,2e2"`` -> floats, each finite and >= 0.

    Raises
    ------
    ValueError
        Naming the option and what it expects (the command line prints it as one line).
    """
    expected = f"{name} {text!r}: expected START:STOP:STEP or a comma-separated list of numbers"
    try:
        parts = [float(p) for p in text.replace(":", ",").split(",") if p.strip()]
    except ValueError:
        raise ValueError(expected) from None
    if ":" in text:
        if len(parts) != 3:
            raise ValueError(expected)
        start, stop, step = parts
        if not (step > 0 and stop >= start):
            raise ValueError(f"{name} {text!r}: need START <= STOP and STEP > 0")
        count = (stop - start) / step + 1
        if not count <= MAX_VALUES:
            raise ValueError(f"{name} {text!r}: {count:.3g} values; at most {MAX_VALUES}")
        # The 1e-9 keeps STOP in the sweep despite rounding in (stop - start) / step.
        parts = [start + k * step for k in range(int(math.floor((stop - start) / step + 1e-9)) + 1)]
    if not parts or not all(math.isfinite(v) and v >= 0 for v in parts):
        raise ValueError(f"{name} {text!r}: values must be finite and >= 0")
    if len(parts) > MAX_VALUES:
        raise ValueError(f"{name} {text!r}: {len(parts)} values; at most {MAX_VALUES}")
    return parts


@dataclasses.dataclass(frozen=True)
class TuneRow:
    """The figures of one (w0, K_i) of the sweep, SI units."""

    w0: float
    K_i: float
    observer_poles: np.ndarray
    convergence_time: float
    slowest_mode_time: float
    current_noise: float
    position_noise: float
    worst_rho: float
    bound: float
    refused: bool
    tracking_rms: float | None
    worst_case: dict

    def to_json(self) -> dict:
        """The row in SI units: noise gains per metre of camera noise (A/m, m/m)."""
        return {"w0": self.w0, "K_i": self.K_i,
                "observer_poles": [[p.real, p.imag] for p in self.observer_poles],
                "convergence_time": self.convergence_time,
                "slowest_mode_time": self.slowest_mode_time,
                "current_noise_A_per_m": self.current_noise * 1e6,
                "position_noise_m_per_m": self.position_noise,
                "worst_spectral_radius": self.worst_rho, "bound": self.bound,
                "refused": self.refused, "tracking_rms": self.tracking_rms,
                "worst_case": self.worst_case}


def tracking_rms(device: Device, stiffnesses=TRACKING_STIFFNESSES) -> float:
    """Worst RMS of ``x - x_ref`` [m] over the load-unload test at the given stiffnesses.

    The reference controller (:mod:`virco.harness.reference`, the firmware's semantics in
    float64) closes the loop on the simulated indenter with an ideal camera; the oocyte's
    surface is at ``x_u`` and the test starts 2 µm before it, out of contact.
    """
    from ..harness.experiments.closed_loop import load_unload_reference
    from ..harness.world.oocyte import ElasticOocyte
    from ..harness.world.plant import Indenter
    from ..harness.reference import ReferenceController

    worst = 0.0
    _, x_ref = load_unload_reference(device.x_u, device.Ts)
    Ts = float(device.Ts)
    for K_Oo in stiffnesses:
        plant = Indenter(device, ElasticOocyte(K_Oo, device.x_u), x0=x_ref[0])
        controller = ReferenceController(device)
        # run_closed_loop with an ideal camera (the reading is the true position), keeping
        # only the position: the accessors and records it would add are most of its time.
        x_true = np.empty(x_ref.size)
        controller.init(plant.x)
        for k, r in enumerate(x_ref.tolist()):
            x_true[k] = x = plant.x
            plant.step(controller.step(x, r), Ts)
        err = x_true - x_ref
        rms = float(np.sqrt(np.mean(err**2))) if np.all(np.isfinite(err)) else math.inf
        worst = max(worst, rms)
    return worst


def _row(device: Device, w0: float, K_i: float, tracking: bool, stiffnesses) -> TuneRow:
    dev = device.with_overrides(w0=float(w0), K_i=float(K_i))
    design = make_design(dev)
    cert = certify(design)
    noise = [noise_figures(design, k) for k in (dev.K_Oo_min, dev.K_Oo_max)]
    return TuneRow(
        w0=float(w0), K_i=float(K_i), observer_poles=design.observer_poles,
        convergence_time=convergence_time(design),
        slowest_mode_time=slowest_mode_time(design),
        current_noise=max(n.current for n in noise),
        position_noise=max(n.position for n in noise),
        worst_rho=cert.worst_rho, bound=cert.bound, refused=not cert.passed,
        tracking_rms=tracking_rms(dev, stiffnesses) if tracking else None,
        worst_case=cert.worst_case())


def _pooled_row(task) -> TuneRow:
    return _row(*task)


def iter_sweep(device: Device, w0s, K_is=None, tracking: bool = True,
               stiffnesses=TRACKING_STIFFNESSES, jobs: int | None = 1):
    """The rows of :func:`sweep`, in order (K_i outer, w0 inner), each as soon as it and those
    before it are computed.

    ``jobs``: processes computing rows at once (None: one per core). The tracking simulations
    are most of a row's time; every row depends on its own design alone, so the rows are the
    same whatever ``jobs`` is.
    """
    tasks = [(device, float(w0), float(K_i), tracking, tuple(stiffnesses))
             for K_i in (K_is if K_is else [device.K_i]) for w0 in w0s]
    jobs = min(jobs or os.cpu_count() or 1, len(tasks))
    if jobs <= 1 or not tracking:
        for task in tasks:
            yield _row(*task)
        return
    import multiprocessing

    # fork: the workers start at once with everything imported.
    with multiprocessing.get_context("fork").Pool(jobs) as pool:
        yield from pool.imap(_pooled_row, tasks)


def sweep(device: Device, w0s, K_is=None, tracking: bool = True,
          stiffnesses=TRACKING_STIFFNESSES) -> list[TuneRow]:
    """Evaluate every (w0, K_i) pair; ``K_is=None`` keeps the device's K_i."""
    return list(iter_sweep(device, w0s, K_is, tracking, stiffnesses))


def _poles(p: np.ndarray) -> str:
    """Conjugate pairs once: ``-231.1±129.8j -62.6±39.3j``."""
    out = []
    for c in p:
        if c.imag < 0:
            continue
        out.append(f"{c.real:.1f}" + (f"±{c.imag:.1f}j" if c.imag > 0 else ""))
    return " ".join(out)


def format_header() -> list[str]:
    """The table's two header lines: what every column is, and its unit."""
    head = (f"{'w0':>6} {'K_i':>8} {'observer poles [rad/s]':>28} {'I_hat 1%':>9} "
            f"{'slowest':>8} {'i noise':>8} {'x noise':>8} {'worst':>9} {'track':>7}  status")
    units = (f"{'rad/s':>6} {'A/(m s)':>8} {'':>28} {'[ms]':>9} {'[ms]':>8} "
             f"{'[mA/µm]':>8} {'[µm/µm]':>8} {'rho':>9} {'[µm]':>7}")
    return [head, units]


def format_row(r: TuneRow) -> str:
    """One row of the table."""
    track = "-" if r.tracking_rms is None else f"{r.tracking_rms * 1e6:.4f}"
    conv = "inf" if math.isinf(r.convergence_time) else f"{r.convergence_time * 1e3:.0f}"
    status = "REFUSED" if r.refused else "ok"
    return (f"{r.w0:>6.4g} {r.K_i:>8.3g} {_poles(r.observer_poles):>28} {conv:>9} "
            f"{r.slowest_mode_time * 1e3:>8.0f} {r.current_noise * 1e3:>8.1f} "
            f"{r.position_noise:>8.3f} {r.worst_rho:>9.6f} {track:>7}  {status}")


def format_table(rows: list[TuneRow], device: Device) -> str:
    """The sweep as an aligned text table with a header that says what every column is."""
    return "\n".join(format_header() + [format_row(r) for r in rows]
                     + [format_footer(rows, device)])


def format_footer(rows: list[TuneRow], device: Device) -> str:
    """The line under the table: the certificate's bound and box, the noise's scale."""
    bound = rows[0].bound if rows else decay_bound(device.Ts, device.tau_max)
    return (
        f"certificate: refused when worst rho > {bound:.6f} = exp(-Ts/tau_max), over K_Oo in "
        f"[{device.K_Oo_min:g}, {device.K_Oo_max:g}] N/m ({device.n_K_Oo} points), latency "
        f"0..{device.latency_max}, ±{device.uncertainty * 100:g} % on m, K_v, K_m, K_e. "
        f"Noise per µm RMS of camera noise (x0.05 for the paper's tracker), worst of K_Oo_min "
        f"and K_Oo_max.")


def plot(rows: list[TuneRow], path: str) -> None:
    """Trade-off curves against w0, one line per K_i; refused designs as red crosses."""
    from ..harness.experiments.plots import figure, save

    fig = figure((10, 7))
    axes = fig.subplots(2, 2, sharex=True)
    panels = [
        (axes[0, 0], lambda r: r.current_noise * 1e3, "coil current noise [mA RMS per µm]"),
        (axes[0, 1], lambda r: r.convergence_time * 1e3, "I_hat 1 % settling [ms]"),
        (axes[1, 0], lambda r: r.worst_rho, "certificate: worst spectral radius"),
        (axes[1, 1], lambda r: (r.tracking_rms or math.nan) * 1e6,
         "load-unload tracking RMS [µm]"),
    ]
    # Position noise shares the noise panel, on its own axis.
    twin = axes[0, 0].twinx()
    twin.set_ylabel("position noise [µm RMS per µm], dashed", fontsize=9)
    for K_i in sorted({r.K_i for r in rows}):
        sel = [r for r in rows if r.K_i == K_i]
        w = np.array([r.w0 for r in sel])
        bad = np.array([r.refused for r in sel])
        for ax, f, _ in panels:
            y = np.array([f(r) for r in sel], dtype=float)
            line, = ax.plot(w, y, "o-", ms=4, label=f"K_i = {K_i:.3g} A/(m s)")
            ax.plot(w[bad], y[bad], "x", color="red", ms=9, mew=2)
        twin.plot(w, [r.position_noise for r in sel], "s--", ms=3, color=line.get_color(),
                  alpha=0.6)
    axes[0, 1].plot([], [], "x", color="red", ms=9, mew=2, label="refused by the certificate")
    axes[1, 0].axhline(rows[0].bound, color="k", ls="--", lw=1, label="bound exp(-Ts/τ_max)")
    for ax, _, title in panels:
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("w0 [rad/s]")
    axes[0, 1].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle("virco tune: the w0 trade-off (convergence vs noise vs robustness)")
    save(fig, path)


#: Most load-unload tracking runs one tune may ask for (designs x stiffnesses): 1000 designs at
#: the three default stiffnesses.
MAX_TRACKING_RUNS = 3 * MAX_VALUES


def _check_grid(args: argparse.Namespace, device: Device, w0s, K_is, stiff) -> None:
    """Every value of the grid a design the device file's rules accept, and the grid within the
    work limit: refused before the first row, not after some."""
    from ..design.device import DeviceError

    for option, key, values in (("--w0", "w0", w0s), (spelled(args, "K_i", "--k-i"), "K_i",
                                                      K_is or [])):
        for v in values:
            try:
                device.with_overrides(**{key: float(v)})
            except DeviceError as exc:
                rest = str(exc).split(" (overridden): ", 1)[-1]
                raise ValueError(f"{option} {getattr(args, key)!r}: the value {float(v):g}: "
                                 f"{rest}") from None
    runs = len(w0s) * len(K_is or [None]) * len(stiff)
    if not args.no_tracking and runs > MAX_TRACKING_RUNS:
        shown = ",".join(args.stiffness) if isinstance(args.stiffness, list) else args.stiffness
        raise ValueError(f"--stiffness {shown}: {len(stiff)} stiffnesses x "
                         f"{len(w0s) * len(K_is or [None])} designs = {runs} tracking runs; at "
                         f"most {MAX_TRACKING_RUNS} (fewer values, or --no-tracking)")


def run(args: argparse.Namespace) -> int:
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    w0s = parse_values(args.w0, "--w0")
    k_i = spelled(args, "K_i", "--k-i")
    K_is = parse_values(args.K_i, k_i) if args.K_i else None
    stiffness = ",".join(args.stiffness) if args.stiffness else None
    stiff = parse_values(stiffness, "--stiffness") if stiffness else TRACKING_STIFFNESSES
    if any(w <= 0 for w in w0s):
        raise ValueError(f"--w0 {args.w0!r}: w0 must be > 0")
    if len(w0s) * len(K_is or [None]) > MAX_VALUES:
        raise ValueError(f"--w0 {args.w0!r} with {k_i} {args.K_i!r}: "
                         f"{len(w0s) * len(K_is or [None])} designs; at most {MAX_VALUES}")
    if any(k > 1.0 for k in stiff):
        raise ValueError(f"--stiffness {stiffness!r}: K_Oo must be <= 1 N/m (the paper's "
                         f"oocytes: 0.006-0.05 N/m)")
    # Options and the output paths first: never a refusal after the sweep.
    outputs = claim_outputs(stack, args, {"--plot": "plot", "--json": "json"}, plots=("--plot",))
    device = device_from_args(argparse.Namespace(device=args.device, set=args.set, w0=None))
    _check_grid(args, device, w0s, K_is, stiff)
    emit(f"virco tune: device {device.name}, {device.gains} gains, {device.method}, "
         f"Ts = {device.Ts:g} s")
    for line in format_header():
        emit(line)
    rows = []
    with bar(len(w0s) * len(K_is or [device.K_i]), "tune", unit="design") as progress:
        for row in iter_sweep(device, w0s, K_is, tracking=not args.no_tracking,
                              stiffnesses=stiff, jobs=None):
            rows.append(row)
            progress.update()
            emit(format_row(row))  # each row as it is computed
    emit(format_footer(rows, device))
    if args.plot:
        write_claimed(outputs["--plot"], lambda path: plot(rows, path))
        print(f"wrote {args.plot}")
    if args.json:
        from ..results import document, json_text
        outputs["--json"].write(json_text(document(
            "tune", device={"name": device.name, **device.sections()},
            tracking_stiffnesses=list(stiff), rows=[r.to_json() for r in rows])))
    return 0
