"""MC/DC coverage of the generated step, driven back to back with the reference.

:func:`measure` builds a folder with clang's MC/DC instrumentation
(:mod:`virco.harness.runners.mcdc`) and runs :data:`VECTORS` on it in a child process (the
counters are written when it exits). Every set runs the firmware and the independent reference
(:class:`~virco.harness.reference.ReferenceController`) in lock step on the same inputs, open
loop or in the closed loop of the simulated indenter, and records how far the two ever differ;
the white-box sets (:data:`STATE_SETS`) then start the firmware from states beyond its bounds,
where the reference cannot follow, to reach the clamps that keep every state bounded.

The gaps that remain are justified, one per line, in ``firmware_c/coverage/justifications.md``
(:func:`justifications`): an MC/DC pair that is infeasible or masked, a branch that cannot go
one way. docs/firmware.md, "MC/DC coverage", gives the figures.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..reference import ReferenceController
from ..runners.firmware import Firmware
from ..world.camera import Camera
from ..runners.mcdc import Coverage, find_tools, instrumented_library, read_coverage

__all__ = ["VECTORS", "STATE_SETS", "Twin", "judge", "justifications", "measure",
           "open_loop_inputs"]

#: Relative deviation of the firmware from the reference allowed on any set
#: (``max |c - r| / max |r|`` of each output; docs/firmware.md: rounding only).
REL_TOL = 1e-9
_OUTPUTS = ("virtual_input", "position_estimate", "force_estimate", "force_eslkf")
#: The scale below which an output's deviation is taken relative to this instead [SI]: 1 mA,
#: 1 µm, 1 nN (the resolution of what the instrument reports).
FLOORS = {"i": 1e-3, "virtual_input": 1e-3, "position_estimate": 1e-6, "force_estimate": 1e-9,
          "force_eslkf": 1e-9}


class Twin:
    """The firmware and the reference stepped together on the same inputs; the firmware's
    current drives the loop. ``deviation`` holds, per output, the largest ``|c - r|`` and
    ``|r|`` seen; ``status_differs`` counts the samples whose status words differ."""

    def __init__(self, fw: Firmware, ref: ReferenceController):
        self.fw, self.ref = fw, ref
        self.deviation = {k: [0.0, 0.0] for k in ("i", *_OUTPUTS)}
        self.status_differs = 0
        self.steps = 0

    def init(self, x_meas: float) -> None:
        self.fw.init(x_meas)
        self.ref.init(x_meas)
        self.status_differs += self.fw.status() != self.ref.status()  # an impossible init's

    def _compare(self, key: str, c: float, r: float) -> None:
        d = self.deviation[key]
        d[0] = max(d[0], abs(c - r))
        d[1] = max(d[1], abs(r))

    def step(self, x_meas: float, x_ref: float) -> float:
        i = self.fw.step(x_meas, x_ref)
        self._compare("i", i, self.ref.step(x_meas, x_ref))
        for key in _OUTPUTS:
            self._compare(key, getattr(self.fw, key)(), getattr(self.ref, key)())
        self.status_differs += self.fw.status() != self.ref.status()
        self.steps += 1
        return i

    def virtual_input(self) -> float:
        return self.fw.virtual_input()

    def position_estimate(self) -> float:
        return self.fw.position_estimate()

    def force_estimate(self) -> float:
        return self.fw.force_estimate()

    def force_eslkf(self) -> float:
        return self.fw.force_eslkf()

    def status(self) -> int:
        return self.fw.status()

    def worst(self) -> float:
        """The largest relative deviation over the outputs: each output's largest difference
        over its largest magnitude, or over :data:`FLOORS` where that is smaller (a set in which
        an output stays near 0 compares roundings of roundings there). The current is the
        difference of terms as large as the virtual input, and is taken relative to it too."""
        scale = {k: max(r, FLOORS[k]) for k, (_, r) in self.deviation.items()}
        scale["i"] = max(scale["i"], self.deviation["virtual_input"][1])
        return max(c / scale[k] for k, (c, _) in self.deviation.items())


def open_loop_inputs(x_u: float, n: int = 3000, seed: int = 7):
    """Readings that wander over +-20 µm with bursts of NaN and +-inf, a 30 µm jump that is
    rejected and then re-seeds, a frozen stretch, references that step, saturate the current and
    are rejected, and a final dropout that latches the fault."""
    rng = np.random.default_rng(seed)
    x_meas = x_u + np.cumsum(rng.normal(0.0, 0.4e-6, n)) + 5e-6 * np.sin(np.arange(n) / 50)
    x_meas[600:640] += 30e-6
    x_meas[700:703] = np.nan
    x_meas[800] = np.inf
    x_meas[801] = -np.inf
    x_meas[1000:1100] = x_meas[1000]
    x_ref = x_u + np.repeat(rng.uniform(-15e-6, 15e-6, n // 100), 100)
    x_ref[1200:1300] = x_u + 400e-6
    x_ref[1400:1403] = np.nan
    x_ref[1500:1505] = x_u + 5e-3
    x_meas[n - 300:] = np.nan
    return x_meas, x_ref


def _camera(n: int, period: int, x: float = 0.0, amp: float = 1e-9) -> np.ndarray:
    """A live camera at rest at ``x`` whose reading changes every ``period`` frames."""
    return x + amp * ((np.arange(n) // period) % 2)


def _frozen(period: int, k0: int, n: int, x_ref=None, nan_at=()):
    x_meas = _camera(n, period)
    x_meas[k0:] = x_meas[k0]
    for k in nan_at:
        x_meas[k] = np.nan
    return x_meas, np.zeros(n) if x_ref is None else x_ref


def _ref_moved(dx: float, at: int):
    x_ref = np.zeros(700)
    x_ref[320 + at:] = dx
    return _frozen(8, 320, 700, x_ref)


def _edges(x_lo: float, x_hi: float):
    """Readings that walk out of the field of view at either edge, then references at the
    other edge while acquiring."""
    out = []
    for edge, sign in ((x_hi, 1), (x_lo, -1)):
        k = np.arange(300)
        x_meas = edge - sign * 60e-6 + sign * np.minimum(k, 120) * 0.5e-6
        x_meas[121:126] = np.nan
        out.append((x_meas[0], x_meas, x_meas.copy()))
        x_meas = np.full(300, edge * 0.9999) + _camera(300, 1)
        out.append((x_meas[0], x_meas, np.full(300, x_lo if sign > 0 else x_hi)))
    return out


def _open_loop_sets(device) -> dict:
    """name -> list of (reading at init, readings, references)."""
    x_u = device.x_u

    def one(x_meas, x_ref, x0=None):
        return [(x_meas[0] if x0 is None else x0, x_meas, x_ref)]

    def bad(n=300):
        x_meas = _camera(n, 1)
        x_meas[100:] = np.where(np.arange(100, n) % 2, 10e-6, -10e-6)
        return one(x_meas, np.zeros(n))

    def dropout_then_bad(n=400):
        x_meas = _camera(n, 1)
        x_meas[100:300] = np.nan
        x_meas[300:] = np.where(np.arange(300, n) % 2, 8e-6, -8e-6)
        return one(x_meas, np.zeros(n))

    def far_references(refs, n, reverse=False):
        out = []
        for r in refs:
            x_ref = np.zeros(n)
            x_ref[40:] = r
            if reverse:
                x_ref[500:] = -r
            out.append((0.0, _camera(n, 1), x_ref))
        return out

    sets = {
        "the back-to-back inputs": one(*open_loop_inputs(x_u)),
        # Started 0.05 µm from the reference: the re-acquisition's offset is still there, and
        # within one step of its end, when the acquisition window closes.
        "init near the reference": one(_camera(200, 3, x=0.05e-6), np.zeros(200)),
        "frozen, quiet camera": one(*_frozen(1, 100, 400)),
        "frozen, mean interval 2": one(*_frozen(2, 200, 500)),
        "frozen, judged by the probe": one(*_frozen(8, 320, 700)),
        "frozen, a NaN while probing": one(*_frozen(8, 320, 700, nan_at=(380,))),
        "bad readings latch": bad(),
        "a dropout of max_dropout, then bad readings": dropout_then_bad(),
        "far first references": [(0.0, _camera(200, 1), np.full(200, r))
                                 for r in (50e-6, -50e-6)],
        "references outside the view": [(0.0, _camera(200, 1), np.full(200, r))
                                        for r in (2 * device.x_min, 2 * device.x_max)],
        "far references": far_references((60e-6, -60e-6, 150e-6, -150e-6), 1500),
        "far references, reversed": far_references((150e-6, -150e-6), 2500, reverse=True),
        "the field of view's edges": _edges(device.x_min, device.x_max),
        "virco_init outside the view": [(x0, _camera(20, 1), np.zeros(20))
                                        for x0 in (math.nan, 2 * device.x_max,
                                                   2 * device.x_min)],
        # Exactly at either edge: still in the view.
        "virco_init at the view's edges": [(x0, _camera(20, 1, x=x0), np.full(20, x0))
                                           for x0 in (device.x_min, device.x_max)],
    }
    x_ref = np.zeros(600)
    x_ref[320:] = 5e-6
    sets["frozen, the current grows"] = one(*_frozen(8, 320, 600, x_ref))
    for dx, at in ((1e-6, 60), (-1e-6, 60), (0.5e-6, 100), (0.45e-6, 95), (-0.5e-6, 100)):
        sets[f"frozen, the reference moves {dx * 1e6:+.2f} µm"] = one(*_ref_moved(dx, at))
    # Moved before the run is freeze_min_run long: judged frozen as the run reaches it.
    sets["frozen, the reference moves before the run is long"] = one(*_ref_moved(1e-6, 10))
    return sets


def _closed_loop_sets() -> dict:
    """name -> (scenario function name, options): the paper's tests in the Python loop."""
    return {
        "camera faults": ("camera_faults", {}),
        "load/unload at 0.2 N/m (force limit)": ("load_unload_test", {"K_Oo": 0.2}),
        "contact loss": ("contact_loss", {}),
        "contact loss at 0.2 N/m, 30 µm asked": ("contact_loss", {"K_Oo": 0.2, "depth": 30e-6}),
        "a dropout while limited": ("camera_faults", {"K_Oo": 0.2,
                                                      "faults": (("dropout", 3.0, 0.1),)}),
        # A quiet camera on an indenter held still at depth: runs of identical readings far
        # longer than the longest counted, never judged frozen (an oocyte held back).
        "a still hold at depth, a quiet camera": ("load_unload_test", {
            "hold": 1.5, "camera": Camera(noise_rms=0.0, quantum=0.2e-6, latency=1)}),
    }


#: What the open-loop and closed-loop sets are (built for a device by :func:`_run_all`).
VECTORS = ("open loop: the back-to-back inputs, frozen cameras (quiet, noisy, judged by the "
           "probe, by the current's growth, by the reference's move), bad readings, dropouts, "
           "far and reversed references, references outside the view, the field of view's "
           "edges, impossible inits; closed "
           "loop: camera faults, the force limit, contact loss")

#: White-box sets: one step from a state beyond each bound, from a run of identical readings as
#: long as the probe's with an oocyte held back or not, and from a held LIMITED bit whose force
#: falls below its release (the reference has no such states).
STATE_SETS = ("one step from each real state at 10 times its bound, of either sign, re-acquiring "
              "or not, in the safe state or not, the reference at, above and below the indenter")


def _settle(fw: Firmware, steps: int) -> int:
    """Init at x_u's reading and 40 samples of a live camera at rest, past the acquisition
    window (the reading alternates with the running count ``steps``); the new count."""
    fw.init(0.0)
    for k in range(steps, steps + 40):
        fw.step(1e-9 * (k % 2), 0.0)
    return steps + 40


def _state_sets(fw: Firmware, design: dict) -> int:
    """Step once from every real state set beyond its bound, either sign, re-acquiring or not,
    in the safe state (the fault latched) or not, with a reference at, above and below the
    indenter; the steps taken."""
    names = [n.split(":")[0] for n in design["state"]]
    ints = [n.split(":")[0] for n in design["int_state"]]
    bounds = {b["state"]: b for b in design["state_bounds"] if not b["integer"]}
    steps = 0
    for j, name in enumerate(names):
        b = bounds[name]
        for value in (10 * b["hi"], 10 * b["lo"] if b["lo"] < 0 else -10 * b["hi"]):
            for governing, faulted, x_ref in itertools.product((0, 1), (0, 1),
                                                               (0.0, 50e-6, -50e-6)):
                steps = _settle(fw, steps)
                xs = fw.state()
                xs[j] = value
                fw.set_state(xs)
                ns = fw.int_state()
                ns[ints.index("governing")] = governing
                ns[ints.index("faulted")] = faulted
                fw.set_int_state(ns)
                fw.step(1e-9, x_ref)
                steps += 1
    return steps


def _long_run_held(fw: Firmware, design: dict) -> int:
    """A run of identical readings as long as the probe's, not judged frozen otherwise (a
    noisy camera's mean interval, the reference where the reading last changed, the current no
    higher than there), once with an oocyte held back and once with none: one step each, from
    the state set so; the steps taken."""
    names = [n.split(":")[0] for n in design["state"]]
    ints = [n.split(":")[0] for n in design["int_state"]]
    table = {c["name"]: c["value"] for c in design["parameter_table"]}
    itable = {c["name"]: c["value"] for c in design["int_table"]}
    steps = 0
    for es3 in (4 * table["free_s"], 0.0):
        steps = _settle(fw, steps)
        fw.step(0.0, 0.0)
        steps += 1
        xs, ns = fw.state(), fw.int_state()
        xs[names.index("es3")] = es3
        xs[names.index("run_mean")] = table["freeze_mean_max_n"]
        xs[names.index("i_change")] = table["i_max"]
        ns[ints.index("n_same")] = int(table["freeze_probe_n"])
        ns[ints.index("n_coast")] = 0
        assert ns[ints.index("n_same")] < itable["run_max"]
        fw.set_state(xs)
        fw.set_int_state(ns)
        fw.step(0.0, 0.0)
        steps += 1
    return steps


def _limit_released(fw: Firmware, design: dict) -> int:
    """LIMITED held by its hysteresis, the reference 30 µm beyond the indenter, the force on the
    oocyte just above and just below where the bit is released (the limit not armed): one step
    each, from the state set so; the steps taken."""
    names = [n.split(":")[0] for n in design["state"]]
    ints = [n.split(":")[0] for n in design["int_state"]]
    table = {c["name"]: c["value"] for c in design["parameter_table"]}
    release = table["release_s"]  # es3 at (1/2 - limit_hysteresis) F_max
    steps = 0
    for share in (1.1, 0.8):
        steps = _settle(fw, steps)
        xs = fw.state()
        xs[names.index("es3")] = share * release
        fw.set_state(xs)
        ns = fw.int_state()
        ns[ints.index("limited")] = 1
        fw.set_int_state(ns)
        fw.step(1e-9, 30e-6)
        steps += 1
    return steps


def back_to_back(fw: Firmware, device) -> dict:
    """The open-loop and closed-loop sets on ``fw`` and the independent reference of ``device``
    stepped together: set name -> steps, the largest relative deviation (:meth:`Twin.worst`)
    and the samples whose status words differ."""
    from . import scenarios

    rows = {}
    for name, segments in _open_loop_sets(device).items():
        twin = Twin(fw, ReferenceController(device))
        for x0, x_meas, x_ref in segments:
            twin.init(float(x0))
            for xm, xr in zip(x_meas, x_ref):
                twin.step(float(xm), float(xr))
        rows[name] = {"steps": twin.steps, "worst": twin.worst(),
                      "status_differs": twin.status_differs}
    compiled, scenarios.COMPILED = scenarios.COMPILED, False  # the Python loop steps fw
    try:
        for name, (scenario, options) in _closed_loop_sets().items():
            twin = Twin(fw, ReferenceController(device))
            getattr(scenarios, scenario)(twin, device, **options)
            rows[name] = {"steps": twin.steps, "worst": twin.worst(),
                          "status_differs": twin.status_differs}
    finally:
        scenarios.COMPILED = compiled
    return rows


def _run_all(library: str, folder: str) -> dict:
    """Every set on the instrumented library (in this process); what the twins measured."""
    from ...design.device import device_from_mapping

    fw = Firmware(folder, library)
    sections = dict(fw.design["device"])
    device = device_from_mapping(sections, name=sections.pop("name"), source="design.json")
    rows = back_to_back(fw, device)
    rows["states beyond their bounds"] = {"steps": _state_sets(fw, fw.design), "worst": None,
                                          "status_differs": None}
    rows["a long run, an oocyte held back or not"] = {
        "steps": _long_run_held(fw, fw.design), "worst": None, "status_differs": None}
    rows["the force limit released by the force"] = {
        "steps": _limit_released(fw, fw.design), "worst": None, "status_differs": None}
    return rows


def measure(folder: str | Path) -> tuple[Coverage, dict]:
    """The coverage of a folder's step under every set, and each set's back-to-back figures.

    Raises
    ------
    virco.harness.runners.mcdc.ToolsMissing
        Without clang >= 18 and its llvm-profdata and llvm-cov.
    """
    tools = find_tools()
    with tempfile.TemporaryDirectory(prefix="virco-mcdc-") as tmp:
        work = Path(tmp)
        library = instrumented_library(folder, work, tools)
        profile = work / "vectors.profraw"
        out = work / "rows.json"
        env = dict(os.environ, LLVM_PROFILE_FILE=str(profile))
        proc = subprocess.run([sys.executable, "-m", __name__, str(library), str(work),
                               str(out)], env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"the vectors failed:\n{proc.stderr[-2000:]}")
        rows = json.loads(out.read_text(encoding="utf-8"))
        return read_coverage(library, [profile], work, tools), rows


def justifications(path: str | Path) -> dict[str, str]:
    """The justified gaps of a justifications file: gap key -> reason.

    Each gap is a table row ``| function | decision | condition | C<k> | kind | reason |``
    (:attr:`virco.harness.runners.mcdc.Gap.key`); every other line is prose.
    """
    out = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[3].startswith("C") and cells[3][1:].isdigit():
            function, decision, condition, index, kind, reason = cells
            condition = condition.strip("`").replace("\\|", "|")
            out[f"{function} {decision} {index} {condition} {kind}"] = reason
    return out


def judge(cov: Coverage, rows: dict, justified: dict, against_reference: bool) -> list[str]:
    """What keeps a folder's coverage from passing: a decision or a condition outcome not
    covered, a gap that is not justified, a justified gap that is now covered, and (with
    ``against_reference``, for double) a set where the firmware left the reference."""
    problems = []
    for name, f in cov.functions.items():
        for key in ("decisions", "outcomes"):
            if f[key + "_covered"] < f[key]:
                problems.append(f"{name}: {f[key + '_covered']} of {f[key]} {key} covered")
    gaps = {g.key for g in cov.gaps}
    problems += [f"not covered, not justified: {k}" for k in sorted(gaps - set(justified))]
    problems += [f"justified, but covered now: {k}" for k in sorted(set(justified) - gaps)]
    if against_reference:
        for name, row in rows.items():
            if row["worst"] is not None and not (row["worst"] <= REL_TOL
                                                 and row["status_differs"] == 0):
                problems.append(f"{name}: {row['worst']:.3g} from the reference, "
                                f"{row['status_differs']} status words differ")
    return problems


if __name__ == "__main__":
    library, folder, out = sys.argv[1:4]
    Path(out).write_text(json.dumps(_run_all(library, folder)), encoding="utf-8")
