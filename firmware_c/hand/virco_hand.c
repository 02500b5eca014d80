/*
 * virco_hand.c: the VIRCO controller written by hand, as short as the semantics allow.
 *
 * The yardstick of benchmarks/: what the generated firmware is measured against. It
 * implements exactly the semantics of design/control_law.py (validation, frozen-camera detector,
 * dropout coasting, re-seeding, fault latch, the safe state's retract ramp, re-acquisition on a
 * governed reference, force limit with its hysteresis, clamp, conditional integration,
 * integrator bound, state bounds, the ES-LKF beside the observer) behind the same ABI and the same
 * struct virco (the generated virco.h is included; harness/runners/hand.py assembles a buildable folder
 * from a generated one, double or float), for devices shaped like the default one:
 *
 *   - every constant is an inline literal (no table): virco_hand_constants.h, written from
 *     design.json by harness/runners/hand.py, which also refuses a device this code does not fit;
 *   - terms that are zero for this device are left out (x_u = 0, the zero entries of the
 *     estimate rows);
 *   - plain branches and selects instead of arithmetic on truth values.
 *
 * Every floating-point operation is the generated one in the same order, so the outputs agree
 * with the generated code exactly (to the sign of a zero), and so the benchmark compares the
 * cost of the same arithmetic. Not shipped; not generated.
 */
#include "virco.h"

/* A literal in the controller's real type: the double literal rounded once to virco_real_t at
 * compile time, which is exactly the value virco generate prints for float (codegen/numbers.py). */
#define R(x) ((virco_real_t)(x))

/* x within [lo, hi], as the generated code selects it (NaN passes: none reaches it). */
#define CLAMP(x, lo, hi) clamp_real((x), (lo), (hi))

static virco_real_t clamp_real(virco_real_t x, virco_real_t lo, virco_real_t hi)
{
    return hi < x ? hi : (x < lo ? lo : x);
}

/* H_<NAME>: the parameter table entry <name> of design.json as an inline literal, written by
 * harness/runners/hand.py next to this file when it builds it (so the constants always match the device
 * the generated code was made for; the hand-written part is everything else). */
#include "virco_hand_constants.h"

size_t virco_size(void)
{
    return sizeof(virco_t);
}

void virco_init(virco_t *c, virco_real_t x_meas)
{
    /* x_u = 0: x_meas - x_u is x_meas exactly. */
    const int ok = x_meas >= H_X_MIN && x_meas <= H_X_MAX;
    const virco_real_t start = ok ? x_meas * H_INV_X_SCALE : R(0.0);
    c->xs[0] = start;
    c->xs[1] = R(0.0);
    c->xs[2] = R(0.0);
    c->xs[3] = R(0.0);
    c->xs[4] = R(0.0);
    c->xs[5] = start;
    c->xs[6] = start;
    c->xs[7] = H_FREEZE_MEAN_START_N;
    c->xs[8] = R(0.0); /* no hold current learnt yet */
    c->xs[9] = R(0.0); /* the current at the last change: the bumpless start's */
    c->xs[10] = R(0.0); /* the governed reference's offset: it starts where the indenter is */
    c->xs[11] = start; /* the reference when the reading last changed */
    c->xs[12] = start; /* the ES-LKF: at rest, no force, one frame of latency */
    c->xs[13] = R(0.0);
    c->xs[14] = R(0.0);
    c->xs[15] = R(0.0);
    c->xs[16] = start;
    c->ns[0] = H_RUN_START; /* not frozen before the reading first changed */
    c->ns[1] = 0;
    c->ns[2] = 0;
    c->ns[3] = 0;
    c->ns[4] = ok ? 0 : 1;
    c->ns[5] = 0;
    c->ns[6] = H_ACQUIRE_N1; /* the acquisition window; its first step anchors the offset */
    c->ns[7] = 0;
    c->status = ok ? 0u : (VIRCO_STATUS_MEAS_REJECTED | VIRCO_STATUS_FAULT);
}

virco_real_t virco_step(virco_t *c, virco_real_t x_meas, virco_real_t x_ref)
{
    virco_real_t *s = c->xs;
    int32_t *n = c->ns;
    const virco_real_t z0 = s[0], z1 = s[1], z2 = s[2], z3 = s[3], q = s[4];
    const virco_real_t ys = s[6], mean = s[7], hold = s[8], chg = s[9], gref = s[10];
    const virco_real_t rchg = s[11];
    const virco_real_t e0 = s[12], e1 = s[13], e2 = s[14], e3 = s[15], e4 = s[16];
    /* Every comparison with NaN is false: NaN and +-inf fail these range tests. */
    const int valid = x_meas >= H_X_MIN && x_meas <= H_X_MAX;
    const virco_real_t dmeas = x_meas * H_INV_X_SCALE;
    const int coasting = n[1] > 0;
    /* The law's demand first: the state held and the reference are all it needs, and the
     * frozen-camera detector reads it. Blind in the previous sample (or an impossible
     * reference): hold the reference. */
    const int ref_ok = x_ref >= H_X_MIN && x_ref <= H_X_MAX;
    const virco_real_t dref = (ref_ok && !coasting) ? x_ref * H_INV_X_SCALE : s[5];
    /* Re-acquiring: the law follows the governed reference. */
    const int gov = n[6] > 0;
    /* The acquisition window after init (governing counts acquire_n + 1 down to 2): every
     * fresh reading corrects the observer; its first step anchors the offset. */
    const int acquiring = n[6] > 1;
    const int anchor = n[6] >= H_ACQUIRE_N1;
    const virco_real_t gb = anchor ? z0 - dref : gref;
    const virco_real_t r = anchor ? z0 : (gov ? dref + gref : dref);
    /* Force limit: armed at F_max/2 on the oocyte, the reference held at the position plus
     * the force headroom over K_limit less the brake (and kept in the field of view); LIMITED
     * once the reference reaches the cap itself, held within the hysteresis. */
    const int armed = e2 <= H_ARM_S;
    const virco_real_t cap = (z0 + H_CAP_A) + H_CAP_B * e2;
    const virco_real_t brake = cap - H_BRAKE_S * z1;
    const int braking = armed && brake < r;
    const int capping = armed && cap < r;
    const int limited = capping || (n[7] > 0 && e2 <= H_RELEASE_S && cap - H_LIMIT_HYST_S < r);
    const virco_real_t deff = braking ? (brake < H_DX_MIN ? H_DX_MIN : brake) : r;
    /* The frozen-camera detector compares the reference capped at the cap alone: the brake
     * carries the speed estimate's noise. */
    const virco_real_t dcap = capping ? (cap < H_DX_MIN ? H_DX_MIN : cap) : r;
    const virco_real_t moved = dcap - rchg;
    const int unheld = e2 > H_FREE_S; /* no oocyte held back: its force below F_free */
    const virco_real_t u = (H_KFF_S * deff + H_K_I_S * q) - (H_KFF_S * z0 + H_CI_02 * z2);
    const virco_real_t lim = u > H_I_MAX ? H_I_MAX : (u < -H_I_MAX ? -H_I_MAX : u);
    const int same = valid && dmeas == ys;
    const virco_real_t run = (virco_real_t)n[0] + R(1.0);
    /* The law's reference's move with the probe's steps too (one per sample from
     * freeze_min_run on). */
    const virco_real_t moved_all = moved - H_FREEZE_PROBE_STEP_S
                                           * ((unheld && run > H_FREEZE_MIN_N)
                                              ? run - H_FREEZE_MIN_N : R(0.0));
    /* Frozen: a noisy camera's run far longer than the recent intervals; once it is
     * freeze_min_run long, one along which the law's reference moved (the probe aside), or the
     * law's current
     * grew more than a still indenter allows; or one probed to its end with no oocyte held
     * back. */
    const virco_real_t threshold = H_FREEZE_MIN_N + H_FREEZE_FACTOR
                                   * (mean < H_FREEZE_MEAN_MAX_N ? mean : H_FREEZE_MEAN_MAX_N);
    const int frozen = same && (n[0] >= H_RUN_MAX
                                || (threshold <= run && mean < H_FREEZE_QUIET_N)
                                || (H_FREEZE_MIN_N <= run
                                    && (H_FREEZE_REF_MOVE_S < moved || H_FREEZE_REF_MOVE_S < -moved)
                                    && (H_FREEZE_REF_MOVE_S < moved_all
                                        || H_FREEZE_REF_MOVE_S < -moved_all))
                                || (H_FREEZE_PROBE_N <= run && unheld)
                                || (H_FREEZE_MIN_N <= run && lim - chg > H_FREEZE_PUSH_I));
    /* Frozen in the previous sample: the safe state (the observer was misled by the run). */
    const int off_frozen = n[0] >= H_RUN_MAX;
    const int fresh = valid && !frozen;
    const virco_real_t dy = dmeas - ys;
    const int consistent = acquiring || (valid && dy <= H_MAX_JUMP_S && -dy <= H_MAX_JUMP_S);
    const virco_real_t innov = dmeas - z0;
    /* Near the prediction: corrects the observer; returning after coasting: re-seeds it. */
    const int close = fresh && innov <= H_MAX_JUMP_S && -innov <= H_MAX_JUMP_S;
    const int big = H_RESEED_JUMP_S < innov || H_RESEED_JUMP_S < -innov;
    const int near = fresh && (acquiring || (close && !coasting && !big));
    const int confirmed = consistent ? n[2] >= H_RESEED_FRAMES_1 : H_RESEED_FRAMES_1 <= 0;
    const int reseed = !acquiring && ((coasting && fresh && (close || confirmed)) || (close && big));
    const int use = near || reseed;
    const int bad_limit = valid && !consistent && n[3] >= H_MAX_REJECTED_1;
    const int fault = n[4] > 0
                      || (!use && ((n[1] >= H_MAX_DROPOUT_N && !fresh) || n[1] >= H_LATCH_N))
                      || bad_limit;
    /* The safe state: latched, frozen in the previous sample, or blind beyond max_coast. */
    const int off = fault || off_frozen || (!use && n[1] >= H_MAX_COAST_N);
    virco_real_t i, e, qn, y, ye, p0, pn, p2, g, step, here;
    int saturated, probing, gn;

    saturated = !off;
    if (off) {
        /* The safe state: from the hold current to -i_retract; the observer keeps estimating. */
        i = CLAMP(hold + (H_I_RETRACT_END - hold)
                         * ((virco_real_t)(n[5] >= H_RETRACT_RAMP_N ? H_RETRACT_RAMP_N : n[5])
                            * H_INV_RETRACT_RAMP_N), -H_I_MAX, H_I_MAX);
    } else if (u > H_I_MAX) {
        i = H_I_MAX;
    } else if (u < -H_I_MAX) {
        i = -H_I_MAX;
    } else {
        i = u;
        saturated = 0;
    }
    e = deff - z0;
    if (off || (saturated && e * u > R(0.0))) {
        qn = q; /* the safe state, or conditional integration into the limit: hold */
    } else {
        qn = q + H_TS * e;
        qn = qn > H_QS_MAX ? H_QS_MAX : (qn < -H_QS_MAX ? -H_QS_MAX : qn);
    }
    /* Not a near reading: the observer coasts on its prediction, z4 set to 0. Every state
     * within its bound. */
    y = near ? dmeas : z0;
    p0 = (((H_AD_00 * z0 + H_AD_01 * z1) + H_AD_02 * z2) + H_AD_03 * z3)
         + (H_BD_00 * i + H_BD_01 * y);
    s[1] = CLAMP((((H_AD_10 * z0 + H_AD_11 * z1) + H_AD_12 * z2) + H_AD_13 * z3)
                 + (H_BD_10 * i + H_BD_11 * y), -H_ZS_BOUND_1, H_ZS_BOUND_1);
    p2 = (((H_AD_20 * z0 + H_AD_21 * z1) + H_AD_22 * z2) + H_AD_23 * z3)
         + (H_BD_20 * i + H_BD_21 * y);
    s[3] = CLAMP(near ? (((H_AD_30 * z0 + H_AD_31 * z1) + H_AD_32 * z2) + H_AD_33 * z3)
                        + (H_BD_30 * i + H_BD_31 * y)
                      : R(0.0), -H_ZS_BOUND_3, H_ZS_BOUND_3);
    /* Re-seed at the returning reading, keeping I_hat: the current does not jump. */
    pn = reseed ? dmeas : p0;
    s[0] = CLAMP(pn, H_VIEW_LO_S, H_VIEW_HI_S);
    s[2] = CLAMP(reseed ? p2 + H_RESEED_Z3 * (dmeas - p0) : p2, -H_ZS_BOUND_2, H_ZS_BOUND_2);
    s[4] = qn;
    s[5] = dref;
    /* The governed reference: the first used reading after coasting, the estimate in the
     * safe state, else on its way to the host's reference (it has arrived within one step). */
    step = CLAMP(gb * H_REACQUIRE_RATE, -H_REACQUIRE_STEP_S, H_REACQUIRE_STEP_S);
    /* The probe: a long run with no oocyte held back moves it away from the oocyte, from the
     * estimate at the run's freeze_min_run-th sample. */
    probing = H_FREEZE_PROBE_STEP_S > R(0.0) && same && H_FREEZE_MIN_N <= run && !off && unheld;
    g = reseed ? dmeas - dref
               : (off ? pn - dref
                      : (probing ? ((run - R(1.0) < H_FREEZE_MIN_N || !gov) ? pn - dref : gb)
                                       - H_FREEZE_PROBE_STEP_S
                                 : gb - step));
    gn = (reseed || off || probing) ? 1
         : (n[6] > 2 ? n[6] - 1
                     : ((gov && !(gb <= H_REACQUIRE_STEP_S && -gb <= H_REACQUIRE_STEP_S))
                        ? 1 : 0));
    /* Re-acquiring: within reacquire_lead of the (bounded) estimate. */
    here = s[0] - dref;
    if (gn > 0) {
        g = CLAMP(g, here - H_REACQUIRE_LEAD_S, here + H_REACQUIRE_LEAD_S);
    }
    s[10] = CLAMP(g, -H_VIEW_WIDTH_S, H_VIEW_WIDTH_S);
    n[6] = gn;
    n[7] = limited ? 1 : 0;
    /* The ES-LKF: corrected by a near reading, coasting otherwise; a re-seed moves its
     * positions to the reading. */
    ye = near ? dmeas : e4;
    s[12] = CLAMP(reseed ? dmeas
                         : ((((H_AE_00 * e0 + H_AE_01 * e1) + H_AE_02 * e2) + H_AE_03 * e3)
                            + H_AE_04 * e4) + (H_BE_00 * i + H_BE_01 * ye),
                  H_VIEW_LO_S, H_VIEW_HI_S);
    s[13] = CLAMP(((((H_AE_10 * e0 + H_AE_11 * e1) + H_AE_12 * e2) + H_AE_13 * e3) + H_AE_14 * e4)
                  + (H_BE_10 * i + H_BE_11 * ye), -H_ES_BOUND_1, H_ES_BOUND_1);
    s[14] = CLAMP(((H_AE_22 * e2 + H_AE_23 * e3) + H_AE_24 * e4) + H_BE_21 * ye,
                  -H_ES_BOUND_2, H_ES_BOUND_2);
    s[15] = CLAMP((H_AE_33 * e3 + H_AE_34 * e4) + H_BE_31 * ye, -H_ES_BOUND_3, H_ES_BOUND_3);
    s[16] = CLAMP(reseed ? dmeas : (H_AE_40 * e0 + H_AE_44 * e4) + H_BE_41 * ye,
                  H_VIEW_LO_S, H_VIEW_HI_S);
    if (valid && !same && n[0] >= 0 && !off) {
        /* learnt where the reading changed, over time: weighted by the run it ended */
        s[8] = CLAMP(hold + (H_HOLD_BETA * (run < H_HOLD_N ? run : H_HOLD_N)) * (i - hold),
                     -H_I_MAX, H_I_MAX);
    }
    if (valid && !same) {
        s[9] = i;
        s[11] = dcap;
    } else if (probing && !reseed) {
        /* The probe's own move is not counted; within the view's width, as gref. */
        s[11] = CLAMP(rchg + (g - (gov ? gb : R(0.0))), -H_VIEW_WIDTH_S, H_VIEW_WIDTH_S);
    }
    if (valid) {
        s[6] = dmeas;
        s[7] = CLAMP((same || n[0] < 0) ? mean : mean + H_FREEZE_ALPHA * (run - mean),
                     -H_RUN_MEAN_MAX, H_RUN_MEAN_MAX);
        /* A frozen run counts the most (past every threshold) until the reading changes; one
         * that is not frozen counts up to run_max - 1. */
        n[0] = same ? (frozen ? H_RUN_MAX : (n[0] >= H_RUN_MAX_1 ? H_RUN_MAX_1 : n[0] + 1)) : 0;
        n[3] = consistent ? 0 : (n[3] >= H_MAX_REJECTED_1 ? n[3] : n[3] + 1);
    }
    n[1] = use ? 0 : (n[1] > H_LATCH_N ? H_LATCH_N : n[1]) + 1;
    n[2] = fresh ? (consistent ? (n[2] >= H_RESEED_FRAMES ? H_RESEED_FRAMES : n[2] + 1) : 1)
                 : 0;
    n[4] = fault ? 1 : 0;
    /* No oocyte held back (ES-LKF force below F_free): the ramp ends after its first sample. */
    n[5] = off ? ((e2 > H_FREE_S || n[5] >= H_RETRACT_RAMP_N) ? H_RETRACT_RAMP_N : n[5] + 1) : 0;
    c->status = (saturated ? VIRCO_STATUS_SATURATED : 0u)
                | (use ? 0u : VIRCO_STATUS_MEAS_REJECTED)
                | (ref_ok ? 0u : VIRCO_STATUS_REF_REJECTED)
                | (fault ? VIRCO_STATUS_FAULT : 0u)
                | (frozen ? VIRCO_STATUS_FROZEN : 0u)
                | (reseed ? VIRCO_STATUS_RESEEDED : 0u)
                | ((limited && !off) ? VIRCO_STATUS_LIMITED : 0u);
    return i;
}

virco_real_t virco_virtual_input(const virco_t *c)
{
    return H_KFF_S * c->xs[0] + H_CI_02 * c->xs[2];
}

virco_real_t virco_position_estimate(const virco_t *c)
{
    return H_X_SCALE * c->xs[0]; /* + x_u = 0 */
}

virco_real_t virco_force_estimate(const virco_t *c)
{
    return (H_CF_00 * c->xs[0] + H_CF_01 * c->xs[1]) + H_CF_02 * c->xs[2];
}

virco_real_t virco_force_eslkf(const virco_t *c)
{
    return H_F_SCALE_E * c->xs[14];
}

uint32_t virco_status(const virco_t *c)
{
    return c->status;
}
