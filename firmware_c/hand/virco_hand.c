/*
 * virco_hand.c: the VIRCO controller written by hand, as short as the semantics allow.
 *
 * The yardstick of benchmarks/: what the generated firmware is measured against. It
 * implements exactly the semantics of design/control_law.py (validation, fault latch, clamp,
 * conditional integration, integrator bound, coasting observer) behind the same ABI and the same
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
    c->xs[6] = ok ? R(0.0) : H_MAX_REJECTED;
    c->xs[7] = ok ? R(0.0) : R(1.0);
    c->status = ok ? 0u : (VIRCO_STATUS_MEAS_REJECTED | VIRCO_STATUS_FAULT);
}

virco_real_t virco_step(virco_t *c, virco_real_t x_meas, virco_real_t x_ref)
{
    virco_real_t *s = c->xs;
    const virco_real_t z0 = s[0], z1 = s[1], z2 = s[2], z3 = s[3], q = s[4];
    const virco_real_t dmeas = x_meas * H_INV_X_SCALE;
    const virco_real_t innov = dmeas - z0;
    /* Every comparison with NaN is false: NaN and +-inf fail these range tests. */
    const int meas_ok = x_meas >= H_X_MIN && x_meas <= H_X_MAX
                        && innov <= H_MAX_JUMP_S && -innov <= H_MAX_JUMP_S;
    const int ref_ok = x_ref >= H_X_MIN && x_ref <= H_X_MAX;
    const virco_real_t n = meas_ok ? R(0.0)
                           : (s[6] >= H_MAX_REJECTED ? H_MAX_REJECTED : s[6] + R(1.0));
    uint32_t status = (meas_ok ? 0u : VIRCO_STATUS_MEAS_REJECTED)
                      | (ref_ok ? 0u : VIRCO_STATUS_REF_REJECTED);
    virco_real_t dref, u, i, e, qn, y;
    int saturated;

    s[6] = n;
    if (s[7] > R(0.5) || n >= H_MAX_REJECTED) {
        /* Latched: zero current, observer, integrator and reference frozen until init. */
        s[7] = R(1.0);
        c->status = status | VIRCO_STATUS_FAULT;
        return R(0.0);
    }
    dref = ref_ok ? x_ref * H_INV_X_SCALE : s[5];
    u = (H_KFF_S * dref + H_K_I_S * q) - (H_KFF_S * z0 + H_CI_02 * z2);
    saturated = 1;
    if (u > H_I_MAX) {
        i = H_I_MAX;
    } else if (u < -H_I_MAX) {
        i = -H_I_MAX;
    } else {
        i = u;
        saturated = 0;
    }
    e = dref - z0;
    if (saturated && e * u > R(0.0)) {
        qn = q; /* conditional integration: hold while pushing further into the limit */
    } else {
        qn = q + H_TS * e;
        qn = qn > H_QS_MAX ? H_QS_MAX : (qn < -H_QS_MAX ? -H_QS_MAX : qn);
    }
    y = meas_ok ? dmeas : z0; /* a rejected reading: the observer coasts on its prediction */
    s[0] = (((H_AD_00 * z0 + H_AD_01 * z1) + H_AD_02 * z2) + H_AD_03 * z3)
           + (H_BD_00 * i + H_BD_01 * y);
    s[1] = (((H_AD_10 * z0 + H_AD_11 * z1) + H_AD_12 * z2) + H_AD_13 * z3)
           + (H_BD_10 * i + H_BD_11 * y);
    s[2] = (((H_AD_20 * z0 + H_AD_21 * z1) + H_AD_22 * z2) + H_AD_23 * z3)
           + (H_BD_20 * i + H_BD_21 * y);
    s[3] = (((H_AD_30 * z0 + H_AD_31 * z1) + H_AD_32 * z2) + H_AD_33 * z3)
           + (H_BD_30 * i + H_BD_31 * y);
    s[4] = qn;
    s[5] = dref;
    s[7] = R(0.0);
    c->status = status | (saturated ? VIRCO_STATUS_SATURATED : 0u);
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

uint32_t virco_status(const virco_t *c)
{
    return c->status;
}
