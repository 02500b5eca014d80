"""The hand-written minimal controller of ``firmware_c/hand/`` as a folder the harness can build.

``firmware_c/hand/virco_hand.c`` is the benchmarks' yardstick: the VIRCO semantics written by
hand behind the same ABI, with every constant an inline literal. The literals come from the
generated folder's ``design.json`` (its parameter table), written as ``virco_hand_constants.h``
next to a copy of the C file, so the hand code always computes with the device the generated
code was made for. The hand code leaves out what is zero for the default device (``x_u`` and the
zero entries of the estimate rows); :func:`hand_folder` refuses a device where they are not.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from ... import firmware_c

__all__ = ["HAND_C", "HandMismatch", "hand_folder", "constants_header"]

#: The hand-written controller.
HAND_C = firmware_c.path("hand", "virco_hand.c")  # package data of virco.firmware_c

#: Parameter-table entries the hand code uses (every other entry must be absent: it is zero).
EXPECTED = frozenset(
    [f"Ad_{r}{c}" for r in range(4) for c in range(4)]
    + [f"Bd_{r}{c}" for r in range(4) for c in range(2)]
    + ["x_u", "inv_x_scale", "x_scale", "Kff_s", "K_i_s", "i_max", "Ts", "cI_02", "cF_00",
       "cF_01", "cF_02", "x_min", "x_max", "max_jump_s", "qs_max", "freeze_min_n",
       "freeze_factor", "freeze_mean_max_n", "freeze_alpha", "freeze_mean_start_n",
       "freeze_push_i", "reseed_z3",
       # The force limit and the ES-LKF with one frame of latency (its structural zeros).
       "cap_a", "cap_b", "brake_s", "dx_min", "arm_s", "F_scale_e",
       # The safe state's ramp.
       "inv_retract_ramp_n", "i_retract_end", "hold_beta", "hold_n", "free_s",
       # The frozen-camera detector's reference move, the limit's hysteresis, re-acquisition.
       "freeze_ref_move_s", "freeze_quiet_n", "reseed_jump_s", "limit_hyst_s", "release_s",
       "reacquire_step_s", "reacquire_rate", "reacquire_lead_s", "freeze_probe_step_s",
       "freeze_probe_n",
       # The state bounds.
       "view_lo_s", "view_hi_s", "view_width_s", "run_mean_max", "zs_bound_1", "zs_bound_2",
       "zs_bound_3", "es_bound_1", "es_bound_2", "es_bound_3"]
    + [f"Ae_{r}{c}" for r, c in ((0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 0), (1, 1), (1, 2),
                                 (1, 3), (1, 4), (2, 2), (2, 3), (2, 4), (3, 3), (3, 4), (4, 0),
                                 (4, 4))]
    + ["Be_00", "Be_01", "Be_10", "Be_11", "Be_21", "Be_31", "Be_41"])
#: Integer-table entries the hand code uses.
EXPECTED_INT = frozenset(["max_dropout_n", "reseed_frames", "reseed_frames_1", "max_rejected_1",
                          "run_max", "run_max_1", "run_start", "retract_ramp_n", "latch_n",
                          "max_coast_n", "acquire_n1"])


class HandMismatch(ValueError):
    """The generated folder's device or control law is not the one the hand code was written for."""


def constants_header(design: dict) -> str:
    """``virco_hand_constants.h``: one ``#define H_<NAME> R(<value>)`` per table entry."""
    if design.get("controller", "virco") != "virco":
        raise HandMismatch(f"the hand code implements the 'virco' law, not "
                           f"{design['controller']!r}")
    table = {c["name"]: float(c["value"]) for c in design["parameter_table"]}
    if set(table) != EXPECTED:
        missing, extra = sorted(EXPECTED - set(table)), sorted(set(table) - EXPECTED)
        raise HandMismatch(f"parameter table differs from the one firmware_c/hand/virco_hand.c "
                           f"was written for (missing {missing}, extra {extra}): a structurally "
                           f"zero entry is nonzero for this device, or the law changed")
    if table["x_u"] != 0.0:
        raise HandMismatch(f"x_u = {table['x_u']!r}: the hand code assumes x_u = 0")
    lines = ["/* Written by harness/runners/hand.py from design.json's parameter table. */"]
    # repr is the shortest decimal of the double; R() rounds it once to virco_real_t, which is
    # exactly the value the generated table holds in float too (codegen/numbers.py).
    lines += [f"#define H_{name.upper()} R({value!r})" for name, value in table.items()]
    ints = {c["name"]: int(c["value"]) for c in design.get("int_table", [])}
    if set(ints) != EXPECTED_INT:
        raise HandMismatch(f"integer table {sorted(ints)} differs from the one "
                           f"firmware_c/hand/virco_hand.c was written for")
    lines += [f"#define H_{name.upper()} ((int32_t){value})" for name, value in ints.items()]
    return "\n".join(lines) + "\n"


def hand_folder(generated: str | Path, dest: str | Path) -> Path:
    """A buildable folder with the hand code behind ``generated``'s ``virco.h``.

    Parameters
    ----------
    generated : path
        A folder written by ``virco generate`` (for its ``virco.h`` and ``design.json``).
    dest : path
        Created if needed; gets ``virco.h``, ``design.json``, ``virco_hand.c`` and
        ``virco_hand_constants.h``. :class:`virco.harness.runners.firmware.Firmware` loads it.
    """
    generated, dest = Path(generated), Path(dest)
    design = json.loads((generated / "design.json").read_text())
    header = constants_header(design)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("virco.h", "design.json"):
        shutil.copyfile(generated / name, dest / name)
    shutil.copyfile(HAND_C, dest / HAND_C.name)
    (dest / "virco_hand_constants.h").write_text(header)
    return dest
