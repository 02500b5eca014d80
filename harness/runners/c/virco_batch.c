/*
 * virco_batch.c: closed-loop Monte Carlo trials in C, the generated controller against the
 * realistic plant of harness/world/plant.py, harness/world/oocyte.py and harness/world/camera.py.
 *
 * Compiled together with a generated firmware folder (harness/runners/batch.py); not part of the
 * firmware. One trial is harness/experiments/closed_loop.py's run_closed_loop with an ideal coil driver:
 * at sample k the camera reads the plant, virco_step computes the current, the plant advances
 * Ts under it. The plant is eq. (3) with an oocyte touching at x_c:
 *
 *   - elastic: exact, as harness/world/plant.py's 'exact' integrator: each region (free, contact) is
 *     linear and is advanced in closed form; a surface crossing inside a step is located on the
 *     analytic solution (safeguarded Newton) and the step continues in the other region;
 *   - Hertz (F = -k_H d^1.5) and viscoelastic (standard linear solid, internal state u): where
 *     the region is linear (the free indenter, the viscoelastic contact) and the sample cannot
 *     reach the surface, exactly (matrix exponential, once per trial); otherwise classical
 *     Runge-Kutta with `substeps` per sample, the region fixed within a substep and a crossing
 *     located by bisection on the substep length (the force is continuous there), as
 *     harness/world/plant.py's 'ivp' integrator does with its terminal contact event.
 *
 * The camera adds Gaussian noise, optional rounding to a quantum, and whole frames of latency,
 * exactly as harness/world/camera.py's Camera does. The Monte Carlo draws its noise from xoshiro256**
 * seeded per trial (ziggurat method): its random stream differs from numpy's. A scenario run
 * (virco_batch_scenario) takes the camera's own draws as an array instead, so that its
 * readings are those of the Python closed loop, and records the whole trajectory.
 *
 * A trial may carry one camera fault, injected as Camera.measure injects its faults (a freeze
 * repeats the reading last delivered, a dropout delivers NaN), an offset of every reading after
 * it, and a host that calls virco_init once the camera is back after a latched FAULT. Envelope
 * runs (virco_batch_envelope, traces, and any trial with a fault) add the figures of the
 * camera-fault envelope (harness/experiments/envelope.py), computed sample by sample; the
 * Monte Carlo's loop (virco_batch_run, no fault) compiles without them.
 *
 * Every exponential, logarithm and trigonometric function is virco_elementary.h's, not the C
 * library's, and the library is compiled with -ffp-contract=off: the same trial gives the same
 * bits on every machine.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "virco.h"
#include "virco_elementary.h"

enum { ELASTIC = 0, HERTZ = 1, VISCOELASTIC = 2 };
enum { FAULT_NONE = 0, FAULT_FREEZE = 1, FAULT_DROPOUT = 2 };
#define GRACE_TIME 0.5 /* [s] after a fault's end in which a status bit is no false alarm */

/* Status bits a law may lack (the PID baseline has neither detector nor limit): 0 then. */
#ifdef VIRCO_STATUS_FAULT
#define BIT_FAULT VIRCO_STATUS_FAULT
#else
#define BIT_FAULT 0u
#endif
#ifdef VIRCO_STATUS_FROZEN
#define BIT_FROZEN VIRCO_STATUS_FROZEN
#else
#define BIT_FROZEN 0u
#endif
#ifdef VIRCO_STATUS_LIMITED
#define BIT_LIMITED VIRCO_STATUS_LIMITED
#else
#define BIT_LIMITED 0u
#endif
enum { MAX_LATENCY = 16, RING = 32 }; /* RING: the camera's frames, a power of two > MAX_LATENCY */

/* A trial's sample is inlined into loops that know the trial's model, so that the model's
 * branches fold away there. */
#if defined(__GNUC__)
#define INLINE inline __attribute__((always_inline))
#else
#define INLINE inline
#endif

/* One trial's true plant, oocyte and camera (SI units). Mirrored by harness/runners/batch.py. */
typedef struct {
    double m, K_v, K_m, K_e, x_u;  /* the true indenter (perturbed device values) */
    int32_t model;                 /* ELASTIC, HERTZ, VISCOELASTIC */
    int32_t latency;               /* camera latency [frames], < MAX_LATENCY */
    double k;                      /* K_Oo [N/m], k_H [N/m^1.5] or k_inf [N/m] */
    double k1, tau;                /* viscoelastic: relaxing arm [N/m], relaxation time [s] */
    double x_c;                    /* oocyte surface [m] */
    double noise_rms, quantum;     /* camera noise [m], reading resolution [m] (0: none) */
    double x0;                     /* initial position [m] */
    uint64_t seed;                 /* camera noise */
    double v0;                     /* initial velocity [m/s] */
    double u0;                     /* viscoelastic: initial dashpot extension [m] */
    /* One camera fault (all 0: none). During samples [fault_start, fault_start + fault_length)
     * a freeze delivers the last reading delivered before it, a dropout NaN; from the fault's
     * end on every reading is offset by fault_offset (a bumped camera). */
    int32_t fault_kind;            /* FAULT_NONE, FAULT_FREEZE, FAULT_DROPOUT */
    int32_t reinit_after_latch;    /* the host calls virco_init at the first returned frame
                                    * (a sample from the fault's end on) after a latched FAULT */
    int64_t fault_start, fault_length; /* [samples] */
    double fault_offset;           /* [m] */
} virco_trial_t;

/* What a scenario run records, one entry per sample (virco_batch_scenario). */
typedef struct {
    const double *noise; /* the camera's standard normal draw of each exposure (NULL: rng_t) */
    const double *x_c;   /* the oocyte surface during each sample (NULL: the trial's x_c) */
    double x_min, x_max; /* the run ends after a chunk that leaves the indenter outside them */
    size_t chunk;
    double *x_true, *x_meas, *current, *force_true, *force_estimate, *position_estimate,
        *virtual_input, *force_eslkf;
    uint32_t *status;
    uint8_t *in_contact;
    double *end; /* the plant after the run: x, v, u */
} trace_t;

/* Figures of one trial, as harness/experiments/scenarios.py's tracking_figures computes them,
 * and (envelope runs, `envelope` = 1) those of the camera-fault envelope
 * (harness/experiments/envelope.py); x_true and the force are the plant's before each sample. */
typedef struct {
    double rms_error, max_error, peak_current;
    int64_t saturated, rejected, faulted, finite;
    int64_t envelope;            /* 1: the figures below were computed (else all 0) */
    double past_reference;       /* max of x_true - x_ref from the fault's start on [m] */
    double peak_force;           /* max of -F_Oo from the fault's start on [N] */
    double forward_after_latch;  /* max of x_true - x_true(latch) after the first FAULT, up to
                                  * the host's virco_init (0 without a latch) [m] */
    int64_t detection;           /* samples from the fault's start to the first FROZEN or FAULT
                                  * bit at or after it (-1: none) */
    int64_t latched;             /* the sample of the first FAULT bit (-1: none) */
    int64_t reinit;              /* the sample at which the host called virco_init (-1: none) */
    int64_t false_alarms;        /* OR of the status bits outside [fault start, fault end +
                                  * 0.5 s] (every sample without a fault) */
    int64_t limited_switches;    /* samples whose LIMITED bit is on after one with it off */
    int64_t accessors_finite;    /* the current and every accessor finite at every sample */
    int64_t status_or;           /* OR of every sample's status */
    int64_t bit_samples[8];      /* samples with status bit b (1 << b) set */
} virco_trial_result_t;

/* ---- random numbers ----------------------------------------------------------------------- */

typedef struct {
    uint64_t s[4];
} rng_t;

static uint64_t splitmix64(uint64_t *x)
{
    uint64_t z = (*x += 0x9e3779b97f4a7c15u);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9u;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebu;
    return z ^ (z >> 31);
}

static void rng_seed(rng_t *r, uint64_t seed)
{
    int k;
    for (k = 0; k < 4; ++k) {
        r->s[k] = splitmix64(&seed);
    }
}

static uint64_t rotl(uint64_t x, int k)
{
    return (x << k) | (x >> (64 - k));
}

static uint64_t rng_next(rng_t *r) /* xoshiro256** */
{
    uint64_t *s = r->s;
    const uint64_t out = rotl(s[1] * 5u, 7) * 9u;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return out;
}

static double to_open_unit(uint64_t bits) /* the top 53 bits as a double in (0, 1) */
{
    return ((double)(bits >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

static double rng_uniform(rng_t *r) /* (0, 1) */
{
    return to_open_unit(rng_next(r));
}

/* Standard normal draws by the ziggurat method of Marsaglia and Tsang (2000) in Doornik's
 * formulation (2005): 128 boxes of equal area, the box index from the low 7 bits of a draw and
 * the abscissa from its top 53 (disjoint bits of one xoshiro256** output, so independent); a
 * draw inside its box's rectangle (99 % of them) costs one output and a multiplication. */
enum { ZIG_BOXES = 128 };
#define ZIG_R 3.442619855899       /* start of the tail */
#define ZIG_V 9.91256303526217e-3  /* area of each box */
static double zig_x[ZIG_BOXES + 1], zig_ratio[ZIG_BOXES];
static int zig_ready;

static void zig_init(void)
{
    double f = ve_exp(-0.5 * ZIG_R * ZIG_R);
    int i;
    zig_x[0] = ZIG_V / f; /* the base box holds the tail beyond R */
    zig_x[1] = ZIG_R;
    zig_x[ZIG_BOXES] = 0.0;
    for (i = 2; i < ZIG_BOXES; ++i) {
        zig_x[i] = sqrt(-2.0 * ve_log(ZIG_V / zig_x[i - 1] + f));
        f = ve_exp(-0.5 * zig_x[i] * zig_x[i]);
    }
    for (i = 0; i < ZIG_BOXES; ++i) {
        zig_ratio[i] = zig_x[i + 1] / zig_x[i];
    }
    zig_ready = 1;
}

/* A draw `bits` outside its box's rectangle: the tail or the wedge, and new draws until one is
 * accepted. */
static double rng_normal_rest(rng_t *r, uint64_t bits)
{
    for (;; bits = rng_next(r)) {
        const int i = (int)(bits & 0x7Fu);
        const double u = 2.0 * to_open_unit(bits) - 1.0;
        double x, f0, f1;
        if (fabs(u) < zig_ratio[i]) {
            return u * zig_x[i];
        }
        if (i == 0) { /* the tail beyond R (Marsaglia, 1964) */
            double t, y;
            do {
                t = ve_log(rng_uniform(r)) / ZIG_R;
                y = ve_log(rng_uniform(r));
            } while (-2.0 * y < t * t);
            return u < 0.0 ? t - ZIG_R : ZIG_R - t;
        }
        x = u * zig_x[i]; /* in the wedge: accept under the density */
        f0 = ve_exp(-0.5 * (zig_x[i] * zig_x[i] - x * x));
        f1 = ve_exp(-0.5 * (zig_x[i + 1] * zig_x[i + 1] - x * x));
        if (f1 + rng_uniform(r) * (f0 - f1) < 1.0) {
            return x;
        }
    }
}

static INLINE double rng_normal(rng_t *r)
{
    const uint64_t bits = rng_next(r);
    const double u = 2.0 * to_open_unit(bits) - 1.0;
    if (fabs(u) < zig_ratio[bits & 0x7Fu]) { /* inside the rectangle of its box */
        return u * zig_x[bits & 0x7Fu];
    }
    return rng_normal_rest(r, bits);
}

/* ---- elastic oocyte: exact piecewise-linear flow (harness/world/plant.py, LinearRegion) ------------ */

typedef struct {
    double a0, a1, mu, delta2, root, max_step;
    double Ts, g_Ts, C_Ts, S_Ts; /* the transition over one sample, cached */
} region_t;

static void region_gcs(const region_t *r, double t, double *g, double *C, double *S)
{
    if (t == r->Ts) {
        *g = r->g_Ts;
        *C = r->C_Ts;
        *S = r->S_Ts;
        return;
    }
    if (r->delta2 > 0.0) {
        *C = ve_cosh(r->root * t);
        *S = ve_sinh(r->root * t) / r->root;
    } else if (r->delta2 < 0.0) {
        *C = ve_cos(r->root * t);
        *S = ve_sin(r->root * t) / r->root;
    } else {
        *C = 1.0;
        *S = t;
    }
    *g = ve_exp(r->mu * t);
}

static void region_init(region_t *r, double a0, double a1, double Ts)
{
    r->a0 = a0;
    r->a1 = a1;
    r->mu = -0.5 * a1;
    r->delta2 = r->mu * r->mu - a0;
    r->root = sqrt(fabs(r->delta2));
    r->max_step = r->delta2 < 0.0 ? 3.14159265358979323846 / r->root : INFINITY;
    r->Ts = -1.0;
    region_gcs(r, Ts, &r->g_Ts, &r->C_Ts, &r->S_Ts);
    r->Ts = Ts;
}

/* Deviation (x - x_eq, v) after time t from (e1, e2). */
static void region_flow(const region_t *r, double e1, double e2, double t, double *f1, double *f2)
{
    double g, C, S;
    const double h = 0.5 * r->a1;
    region_gcs(r, t, &g, &C, &S);
    *f1 = g * (C * e1 + S * (h * e1 + e2));
    *f2 = g * (C * e2 + S * (-r->a0 * e1 - h * e2));
}

/* First t > 0 where v(t) = 0, or INFINITY. */
static double region_extremum(const region_t *r, double e1, double e2)
{
    const double w = -r->a0 * e1 - 0.5 * r->a1 * e2;
    if (r->delta2 < 0.0) {
        const double om = r->root;
        const double pi = 3.14159265358979323846;
        double theta = fmod(ve_atan2(w / om, e2) + 0.5 * pi, pi);
        if (theta < 0.0) {
            theta += pi;
        }
        if (theta <= 0.0) {
            theta = pi;
        }
        return theta / om;
    }
    if (w == 0.0) {
        return INFINITY;
    }
    if (r->delta2 > 0.0) {
        const double q = -e2 * r->root / w;
        return (q > 0.0 && q < 1.0) ? ve_atanh(q) / r->root : INFINITY;
    }
    {
        const double t = -e2 / w;
        return t > 0.0 ? t : INFINITY;
    }
}

/* The root of x_eq + f1(t) = x_c in [a, b] (a sign change), safeguarded Newton. */
static double region_crossing(const region_t *r, double e1, double e2, double g0, double a,
                              double b)
{
    double fa, f1, f2, t = 0.5 * (a + b);
    int k;
    region_flow(r, e1, e2, a, &f1, &f2);
    fa = g0 + f1;
    for (k = 0; k < 200 && b - a > 1e-18; ++k) {
        double ft, step;
        region_flow(r, e1, e2, t, &f1, &f2);
        ft = g0 + f1;
        if (fabs(ft) < 1e-22) { /* converged (exactly 0 included): this t, not the next one */
            return t;
        }
        if ((ft < 0.0) == (fa < 0.0)) {
            a = t;
            fa = ft;
        } else {
            b = t;
        }
        step = f2 != 0.0 ? t - ft / f2 : 0.5 * (a + b);
        t = (step > a && step < b) ? step : 0.5 * (a + b);
    }
    return t;
}

/* A linear region of the 3-state plant y = (x, v, u): y' = A y + b0 + bi i, advanced over Ts
 * exactly: y+ = Phi y + g0 + gi i. */
typedef struct {
    double Phi[3][3], g0[3], gi[3];
    double R[3], r0; /* the gap rate in the region: R y + r0 */
    int valid;
} linear_t;

/* One region of the elastic plant over a whole sample, in the form the usual sample takes: the
 * equilibrium x_eq = ci i + c0 and the deviation (x - x_eq, v) times P (region_flow at Ts). */
typedef struct {
    double P[2][2], ci, c0;
    int usable; /* Ts is below half the region's max_step (one chunk holds the sample) */
} sample_t;

typedef struct {
    const virco_trial_t *p;
    double Ts;
    region_t free, contact;  /* elastic: the two regions in closed form */
    sample_t sample[2];      /* elastic: [free, contact] over Ts, for the surface now */
    linear_t lin[2];         /* Hertz (free only) and viscoelastic: [free, contact] over Ts */
    double inv_m, ke_m, kv_m, km_m, kh_m, share, inv_tau, relax; /* constants of the ODE */
    double x, v, u; /* indenter position and velocity, viscoelastic dashpot extension */
    int substeps;
} plant_t;

static int elastic_side(const plant_t *pl, double x, double v, double i)
{
    const virco_trial_t *p = pl->p;
    if (x != p->x_c) {
        return x > p->x_c;
    }
    if (v != 0.0) {
        return v > 0.0;
    }
    return p->K_e * i - p->K_m * (x - p->x_u) > 0.0;
}

/* The usual samples of both regions, for the surface where it is now. */
static void elastic_sample_init(plant_t *pl)
{
    const virco_trial_t *p = pl->p;
    int contact;
    for (contact = 0; contact < 2; ++contact) {
        const region_t *reg = contact ? &pl->contact : &pl->free;
        sample_t *S = &pl->sample[contact];
        const double K = p->K_m + (contact ? p->k : 0.0), h = 0.5 * reg->a1;
        S->P[0][0] = reg->g_Ts * (reg->C_Ts + reg->S_Ts * h);
        S->P[0][1] = reg->g_Ts * reg->S_Ts;
        S->P[1][0] = -reg->g_Ts * reg->S_Ts * reg->a0;
        S->P[1][1] = reg->g_Ts * (reg->C_Ts - reg->S_Ts * h);
        S->ci = p->K_e / K;
        S->c0 = (p->K_m * p->x_u + (contact ? p->k * p->x_c : 0.0)) / K;
        S->usable = reg->Ts < 0.5 * reg->max_step;
    }
}

/* Advance dt in chunks: each within one region and at most half an oscillation, a turning
 * point inside located, a crossing of the surface landed on exactly. */
static void elastic_advance(plant_t *pl, double i, double dt)
{
    const virco_trial_t *p = pl->p;
    double x = pl->x, v = pl->v, remaining = dt;
    const double F = p->K_e * i + p->K_m * p->x_u;
    int n;
    for (n = 0; n < 1000 && remaining > 0.0; ++n) {
        const int contact = elastic_side(pl, x, v, i);
        const region_t *reg = contact ? &pl->contact : &pl->free;
        const double sigma = contact ? 1.0 : -1.0;
        const double K = p->K_m + (contact ? p->k : 0.0);
        const double x_eq = (F + (contact ? p->k * p->x_c : 0.0)) / K;
        const double tau = remaining < 0.5 * reg->max_step ? remaining : 0.5 * reg->max_step;
        const double e1 = x - x_eq, e2 = v;
        double f1, f2, t_ext, lo = 0.0, hi = -1.0;
        region_flow(reg, e1, e2, tau, &f1, &f2);
        /* A chunk holds at most one turning point, so one inside needs v to change sign (the
         * atan2 of region_extremum is then worth computing). */
        t_ext = (e2 > 0.0 && f2 > 0.0) || (e2 < 0.0 && f2 < 0.0) ? INFINITY
                                                                  : region_extremum(reg, e1, e2);
        if (t_ext < tau) {
            double xe, ve;
            region_flow(reg, e1, e2, t_ext, &xe, &ve);
            if (sigma * (x_eq + xe - p->x_c) < 0.0) {
                hi = t_ext;
            } else if (sigma * (x_eq + f1 - p->x_c) < 0.0) {
                lo = t_ext;
                hi = tau;
            }
        } else if (sigma * (x_eq + f1 - p->x_c) < 0.0) {
            hi = tau;
        }
        if (hi < 0.0) {
            x = x_eq + f1;
            v = f2;
            remaining -= tau;
            continue;
        }
        {
            /* Land exactly on the surface; the force is continuous there. */
            const double tc = region_crossing(reg, e1, e2, x_eq - p->x_c, lo, hi);
            region_flow(reg, e1, e2, tc, &f1, &f2);
            x = p->x_c;
            v = f2;
            remaining -= tc;
        }
    }
    pl->x = x;
    pl->v = v;
}

static INLINE void elastic_step(plant_t *pl, double i, double dt)
{
    if (dt == pl->Ts) {
        /* The usual sample: one chunk in one region, no turning point, no crossing: the flow
         * of elastic_advance's first pass (which takes every other case) as one matrix. */
        const virco_trial_t *p = pl->p;
        const double x = pl->x, v = pl->v;
        const int contact = elastic_side(pl, x, v, i);
        const sample_t *S = &pl->sample[contact];
        if (S->usable) {
            const double sigma = contact ? 1.0 : -1.0;
            const double x_eq = S->ci * i + S->c0, e1 = x - x_eq;
            const double f1 = S->P[0][0] * e1 + S->P[0][1] * v;
            const double f2 = S->P[1][0] * e1 + S->P[1][1] * v;
            if (((v > 0.0 && f2 > 0.0) || (v < 0.0 && f2 < 0.0))
                && !(sigma * (x_eq + f1 - p->x_c) < 0.0)) {
                pl->x = x_eq + f1;
                pl->v = f2;
                return;
            }
        }
    }
    elastic_advance(pl, i, dt);
}

/* ---- Hertz and viscoelastic oocytes ------------------------------------------------------
 *
 * Where the dynamics are linear (the free indenter; the viscoelastic oocyte in contact) a sample
 * is advanced exactly, y+ = Phi y + g0 + gi i, when it cannot touch the surface; otherwise (the
 * Hertz contact, and any sample near the surface) by RK4 substeps, the region fixed within a
 * substep, and a crossing located by bisection on the substep length. */

static double gap(const plant_t *pl, double x, double u)
{
    return x - pl->p->x_c - pl->share * u; /* share = k_1/(k_inf + k_1), 0 for Hertz */
}

static inline void rhs(const plant_t *pl, int contact, double i, const double y[3],
                       double dy[3])
{
    const virco_trial_t *p = pl->p;
    const double x = y[0], v = y[1], u = y[2];
    double F = 0.0;
    if (p->model == HERTZ) {
        if (contact) {
            const double d = x - p->x_c > 0.0 ? x - p->x_c : 0.0;
            F = -p->k * d * sqrt(d);
        }
        dy[2] = 0.0;
    } else if (contact) {
        const double P = (p->k + p->k1) * (x - p->x_c) - p->k1 * u;
        F = P > 0.0 ? -P : 0.0;
        dy[2] = (x - p->x_c - u) * pl->inv_tau;
    } else {
        dy[2] = -pl->relax * u;
    }
    dy[0] = v;
    dy[1] = pl->ke_m * i - pl->kv_m * v - pl->km_m * (x - p->x_u) + F * pl->inv_m;
}

static void rk4(const plant_t *pl, int contact, double i, const double y[3], double h,
                double out[3])
{
    double k1[3], k2[3], k3[3], k4[3], t[3];
    const double hh = 0.5 * h, h6 = h / 6.0;
    rhs(pl, contact, i, y, k1);
    t[0] = y[0] + hh * k1[0];
    t[1] = y[1] + hh * k1[1];
    t[2] = y[2] + hh * k1[2];
    rhs(pl, contact, i, t, k2);
    t[0] = y[0] + hh * k2[0];
    t[1] = y[1] + hh * k2[1];
    t[2] = y[2] + hh * k2[2];
    rhs(pl, contact, i, t, k3);
    t[0] = y[0] + h * k3[0];
    t[1] = y[1] + h * k3[1];
    t[2] = y[2] + h * k3[2];
    rhs(pl, contact, i, t, k4);
    out[0] = y[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]);
    out[1] = y[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]);
    out[2] = y[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]);
}

/* rk4 for the Hertz oocyte in contact: the same steps with the constant u = 0 and the branches
 * taken out, the terms summed in another order (the Hertz contact is where a sweep spends most
 * of its plant time). */
static inline double hertz_accel(const plant_t *pl, double base, double x, double v)
{
    const double x_c = pl->p->x_c;
    const double d = x - x_c > 0.0 ? x - x_c : 0.0;
    return base - pl->kv_m * v - pl->km_m * x - pl->kh_m * (d * sqrt(d));
}

static INLINE void rk4_hertz_contact(const plant_t *pl, double i, const double y[3], double h,
                                     double out[3])
{
    const double hh = 0.5 * h, h6 = h * (1.0 / 6.0);
    const double base = pl->ke_m * i + pl->km_m * pl->p->x_u; /* the input and x_u's pull */
    const double x = y[0], v = y[1];
    const double a1 = hertz_accel(pl, base, x, v);
    const double x2 = x + hh * v, v2 = v + hh * a1;
    const double a2 = hertz_accel(pl, base, x2, v2);
    const double x3 = x + hh * v2, v3 = v + hh * a2;
    const double a3 = hertz_accel(pl, base, x3, v3);
    const double x4 = x + h * v3, v4 = v + h * a3;
    const double a4 = hertz_accel(pl, base, x4, v4);
    out[0] = x + h6 * (v + 2.0 * (v2 + v3) + v4);
    out[1] = v + h6 * (a1 + 2.0 * (a2 + a3) + a4);
    out[2] = y[2];
}

static void rk4_step(const plant_t *pl, int contact, double i, const double y[3], double h,
                     double out[3])
{
    if (contact && pl->p->model == HERTZ) {
        rk4_hertz_contact(pl, i, y, h, out);
    } else {
        rk4(pl, contact, i, y, h, out);
    }
}

/* expm of a 5x5 matrix: scaling and squaring of a degree-16 Taylor polynomial (|X|/2^s < 1/2,
 * truncation below 1e-20), enough for once per trial. */
static void expm5(double X[5][5], double E[5][5])
{
    double S[5][5], T[5][5], U[5][5], norm = 0.0;
    int s = 0, r, c, k, n;
    for (r = 0; r < 5; ++r) {
        double row = 0.0;
        for (c = 0; c < 5; ++c) row += fabs(X[r][c]);
        if (row > norm) norm = row;
    }
    while (norm > 0.5) {
        norm *= 0.5;
        s += 1;
    }
    for (r = 0; r < 5; ++r) {
        for (c = 0; c < 5; ++c) {
            S[r][c] = ldexp(X[r][c], -s);
            E[r][c] = (r == c) ? 1.0 : 0.0;
            T[r][c] = E[r][c];
        }
    }
    for (n = 1; n <= 16; ++n) { /* T <- T S / n, E += T */
        for (r = 0; r < 5; ++r) {
            for (c = 0; c < 5; ++c) {
                double acc = 0.0;
                for (k = 0; k < 5; ++k) acc += T[r][k] * S[k][c];
                U[r][c] = acc / (double)n;
            }
        }
        for (r = 0; r < 5; ++r) {
            for (c = 0; c < 5; ++c) {
                T[r][c] = U[r][c];
                E[r][c] += U[r][c];
            }
        }
    }
    for (; s > 0; --s) {
        for (r = 0; r < 5; ++r) {
            for (c = 0; c < 5; ++c) {
                double acc = 0.0;
                for (k = 0; k < 5; ++k) acc += E[r][k] * E[k][c];
                U[r][c] = acc;
            }
        }
        for (r = 0; r < 5; ++r) {
            for (c = 0; c < 5; ++c) E[r][c] = U[r][c];
        }
    }
}

static void linear_init(linear_t *L, double A[3][3], const double b0[3],
                        const double bi[3], double Ts)
{
    double X[5][5] = {{0.0}}, E[5][5];
    int r, c;
    for (r = 0; r < 3; ++r) {
        for (c = 0; c < 3; ++c) X[r][c] = A[r][c] * Ts;
        X[r][3] = b0[r] * Ts;
        X[r][4] = bi[r] * Ts;
    }
    expm5(X, E);
    for (r = 0; r < 3; ++r) {
        for (c = 0; c < 3; ++c) L->Phi[r][c] = E[r][c];
        L->g0[r] = E[r][3];
        L->gi[r] = E[r][4];
    }
    L->valid = 1;
}

/* The viscoelastic contact region over Ts, for the surface where it is now. */
static void ode_contact_init(plant_t *pl)
{
    const virco_trial_t *p = pl->p;
    const double inv_m = pl->inv_m;
    if (p->model == VISCOELASTIC) { /* in contact P > 0: F = -P, linear too */
        double A[3][3] = {{0.0, 1.0, 0.0},
                          {-(p->K_m + p->k + p->k1) * inv_m, -p->K_v * inv_m, p->k1 * inv_m},
                          {pl->inv_tau, 0.0, -pl->inv_tau}};
        const double b0[3] = {0.0, (p->K_m * p->x_u + (p->k + p->k1) * p->x_c) * inv_m,
                              -p->x_c * pl->inv_tau};
        const double bi[3] = {0.0, p->K_e * inv_m, 0.0};
        const double c = pl->share * pl->inv_tau; /* gap rate v - share (x - x_c - u)/tau */
        linear_init(&pl->lin[1], A, b0, bi, pl->Ts);
        pl->lin[1].R[0] = -c;
        pl->lin[1].R[1] = 1.0;
        pl->lin[1].R[2] = c;
        pl->lin[1].r0 = c * p->x_c;
    }
}

static void ode_init(plant_t *pl, double Ts)
{
    const virco_trial_t *p = pl->p;
    const double inv_m = 1.0 / p->m;
    double A[3][3] = {{0.0, 1.0, 0.0}, {-p->K_m * inv_m, -p->K_v * inv_m, 0.0}, {0.0, 0.0, 0.0}};
    const double b0[3] = {0.0, p->K_m * p->x_u * inv_m, 0.0};
    const double bi[3] = {0.0, p->K_e * inv_m, 0.0};
    pl->inv_m = inv_m;
    pl->ke_m = p->K_e * inv_m;
    pl->kv_m = p->K_v * inv_m;
    pl->km_m = p->K_m * inv_m;
    pl->kh_m = p->model == HERTZ ? p->k * inv_m : 0.0;
    pl->share = p->model == VISCOELASTIC ? p->k1 / (p->k + p->k1) : 0.0;
    pl->inv_tau = p->model == VISCOELASTIC ? 1.0 / p->tau : 0.0;
    pl->relax = p->model == VISCOELASTIC ? p->k / ((p->k + p->k1) * p->tau) : 0.0;
    pl->lin[0].valid = pl->lin[1].valid = 0;
    A[2][2] = -pl->relax;
    linear_init(&pl->lin[0], A, b0, bi, Ts);
    pl->lin[0].R[0] = 0.0; /* gap rate v + share relax u */
    pl->lin[0].R[1] = 1.0;
    pl->lin[0].R[2] = pl->share * pl->relax;
    pl->lin[0].r0 = 0.0;
    ode_contact_init(pl);
}

static int ode_side(const plant_t *pl, const double y[3], double i)
{
    const double g = gap(pl, y[0], y[2]);
    double dy[3], dg;
    if (g != 0.0) {
        return g > 0.0;
    }
    /* On the surface: contact if the gap opens under the free dynamics. */
    rhs(pl, 0, i, y, dy);
    dg = gap(pl, y[0] + 1e-6 * dy[0], y[2] + 1e-6 * dy[2]) - g;
    if (dg != 0.0) {
        return dg > 0.0;
    }
    return pl->p->K_e * i - pl->p->K_m * (y[0] - pl->p->x_u) > 0.0;
}

/* Advance dt by RK4 substeps, the region fixed within each, a crossing located by bisection. */
static void ode_advance(plant_t *pl, double i, double dt, int contact)
{
    double y[3] = {pl->x, pl->v, pl->u}, z[3];
    const double h = dt / (double)pl->substeps;
    int s;
    for (s = 0; s < pl->substeps; ++s) {
        double remaining = h;
        int n;
        for (n = 0; n < 100 && remaining > 0.0; ++n) {
            double a = 0.0, b = remaining;
            int k;
            rk4_step(pl, contact, i, y, remaining, z);
            if ((gap(pl, z[0], z[2]) > 0.0) == contact || gap(pl, z[0], z[2]) == 0.0) {
                y[0] = z[0];
                y[1] = z[1];
                y[2] = z[2];
                break;
            }
            for (k = 0; k < 60; ++k) { /* the region is left inside: bisect for the crossing */
                const double c = 0.5 * (a + b);
                rk4_step(pl, contact, i, y, c, z);
                if ((gap(pl, z[0], z[2]) > 0.0) == contact) {
                    a = c;
                } else {
                    b = c;
                }
            }
            rk4_step(pl, contact, i, y, b, z);
            y[0] = z[0];
            y[1] = z[1];
            y[2] = z[2];
            remaining -= b;
            contact = !contact;
        }
    }
    pl->x = y[0];
    pl->v = y[1];
    pl->u = pl->p->model == VISCOELASTIC ? y[2] : 0.0;
}

/* Advance one sample dt: the usual samples inline (a linear region far from the surface; a Hertz
 * contact that stays one), every other case by ode_advance. `model` is the trial's. */
static INLINE void ode_step(plant_t *pl, double i, double dt, int model)
{
    const double y[3] = {pl->x, pl->v, pl->u};
    const double g0 = gap(pl, y[0], y[2]);
    const int contact = g0 != 0.0 ? g0 > 0.0 : ode_side(pl, y, i);
    const linear_t *L = &pl->lin[contact];
    double z[3];
    if (L->valid && dt == pl->Ts) {
        double g1, reach;
        if (model == HERTZ) { /* free: u = 0, the gap x - x_c, its rate v */
            z[0] = L->Phi[0][0] * y[0] + L->Phi[0][1] * y[1] + L->g0[0] + L->gi[0] * i;
            z[1] = L->Phi[1][0] * y[0] + L->Phi[1][1] * y[1] + L->g0[1] + L->gi[1] * i;
            z[2] = 0.0;
            g1 = z[0] - pl->p->x_c;
            reach = (fabs(y[1]) + fabs(z[1])) * dt;
        } else {
            z[0] = L->Phi[0][0] * y[0] + L->Phi[0][1] * y[1] + L->Phi[0][2] * y[2]
                   + L->g0[0] + L->gi[0] * i;
            z[1] = L->Phi[1][0] * y[0] + L->Phi[1][1] * y[1] + L->Phi[1][2] * y[2]
                   + L->g0[1] + L->gi[1] * i;
            z[2] = L->Phi[2][0] * y[0] + L->Phi[2][1] * y[1] + L->Phi[2][2] * y[2]
                   + L->g0[2] + L->gi[2] * i;
            g1 = gap(pl, z[0], z[2]);
            reach = (fabs(L->R[0] * y[0] + L->R[1] * y[1] + L->R[2] * y[2] + L->r0)
                     + fabs(L->R[0] * z[0] + L->R[1] * z[1] + L->R[2] * z[2] + L->r0)) * dt;
        }
        /* Far from the surface at both ends, moving too slowly to touch it in between. */
        if ((g1 > 0.0) == contact && fabs(g0) > reach && fabs(g1) > reach) {
            pl->x = z[0];
            pl->v = z[1];
            pl->u = model == VISCOELASTIC ? z[2] : 0.0;
            return;
        }
    } else if (contact && model == HERTZ && pl->substeps == 1) {
        /* The usual Hertz sample: one RK4 step that stays in contact (the loop's first pass). */
        rk4_hertz_contact(pl, i, y, dt, z);
        if (z[0] - pl->p->x_c >= 0.0) {
            pl->x = z[0];
            pl->v = z[1];
            pl->u = 0.0;
            return;
        }
    }
    ode_advance(pl, i, dt, contact);
}

/* ---- one trial ----------------------------------------------------------------------------- */

static double camera_expose(const virco_trial_t *p, double normal, double x)
{
    if (p->noise_rms > 0.0) {
        x += p->noise_rms * normal;
    }
    if (p->quantum > 0.0) {
        x = p->quantum * floor(x / p->quantum + 0.5);
    }
    return x;
}

/* F_Oo now (harness/world/oocyte.py's force) and whether the tip is in contact (gap > 0). */
static double plant_force(const plant_t *pl, int *contact)
{
    const virco_trial_t *p = pl->p;
    const double d = pl->x - p->x_c;
    if (p->model == VISCOELASTIC) {
        const double P = (p->k + p->k1) * d - p->k1 * pl->u;
        *contact = gap(pl, pl->x, pl->u) > 0.0;
        return *contact && P > 0.0 ? -P : 0.0;
    }
    *contact = d > 0.0;
    if (!*contact) {
        return 0.0;
    }
    return p->model == HERTZ ? -p->k * d * sqrt(d) : -p->k * d;
}

/* Sample k into the trace's arrays (each may be NULL: not kept). */
static void record(const trace_t *tr, size_t k, const plant_t *pl, const virco_t *c,
                   double x_true, double x_meas, double i, uint32_t st)
{
    int contact;
    const double F = plant_force(pl, &contact);
    if (tr->x_true != NULL) tr->x_true[k] = x_true;
    if (tr->x_meas != NULL) tr->x_meas[k] = x_meas;
    if (tr->current != NULL) tr->current[k] = i;
    if (tr->force_true != NULL) tr->force_true[k] = F;
    if (tr->in_contact != NULL) tr->in_contact[k] = (uint8_t)contact;
    if (tr->force_estimate != NULL) tr->force_estimate[k] = (double)virco_force_estimate(c);
    if (tr->force_eslkf != NULL) tr->force_eslkf[k] = (double)virco_force_eslkf(c);
    if (tr->position_estimate != NULL) {
        tr->position_estimate[k] = (double)virco_position_estimate(c);
    }
    if (tr->virtual_input != NULL) tr->virtual_input[k] = (double)virco_virtual_input(c);
    if (tr->status != NULL) tr->status[k] = st;
}

/* One trial in progress: the controller, the true plant, the camera and the running figures. */
typedef struct {
    virco_t c;
    virco_trial_t q; /* the trial's copy: its surface may move (trace_t's x_c) */
    plant_t pl;      /* pl.p points at q */
    rng_t r;
    double frames[RING]; /* exposure k in frames[k % RING] */
    int L, noisy;
    double sum2, emax, imax; /* emax, imax: the largest |e|, |i| that are not NaN */
    int64_t sat, rej, flt;
    /* The camera fault and the envelope's figures (envelope runs only). */
    double last;            /* the reading last delivered (what a freeze repeats) */
    int64_t f0, f1, f2;     /* the fault's first sample, the first after it, the window's last */
    double past, peak, x_latch, forward;
    int64_t detect, latch, reinit, limited_on, bits[8];
    uint32_t prev_st, st_or, alarms;
    int finite;
} trial_state_t;

/* The surface has moved to the trial's x_c: the plant's constants that depend on it. */
static void plant_surface_moved(plant_t *pl)
{
    if (pl->p->model == ELASTIC) {
        elastic_sample_init(pl);
    } else {
        ode_contact_init(pl);
    }
}

/* Whether a trial carries a camera fault (or a host that re-initialises): it then runs as an
 * envelope run whatever the caller asked. */
static int has_fault(const virco_trial_t *p)
{
    return p->fault_kind != FAULT_NONE || p->reinit_after_latch != 0 || p->fault_offset != 0.0;
}

static void trial_begin(trial_state_t *s, const virco_trial_t *trial, double Ts, int substeps)
{
    const virco_trial_t *p = &s->q;
    int b;
    s->q = *trial;
    s->L = p->latency < 0 ? 0 : (p->latency > MAX_LATENCY ? MAX_LATENCY : p->latency);
    s->noisy = p->noise_rms > 0.0;
    s->sum2 = s->emax = s->imax = 0.0;
    s->sat = s->rej = s->flt = 0;
    s->pl.p = p;
    s->pl.Ts = Ts;
    s->pl.substeps = substeps < 1 ? 1 : substeps;
    s->pl.x = p->x0;
    s->pl.v = p->v0;
    s->pl.u = p->model == VISCOELASTIC ? p->u0 : 0.0;
    if (p->model == ELASTIC) {
        region_init(&s->pl.free, p->K_m / p->m, p->K_v / p->m, Ts);
        region_init(&s->pl.contact, (p->K_m + p->k) / p->m, p->K_v / p->m, Ts);
        elastic_sample_init(&s->pl);
    } else {
        ode_init(&s->pl, Ts);
    }
    rng_seed(&s->r, p->seed);
    if (!zig_ready) {
        zig_init();
    }
    s->last = NAN; /* nothing delivered yet */
    s->f0 = p->fault_start > 0 ? p->fault_start : 0;
    s->f1 = s->f0 + (p->fault_length > 0 ? p->fault_length : 0);
    /* The window in which status bits are expected: none without a fault. */
    s->f2 = p->fault_kind != FAULT_NONE ? s->f1 + (int64_t)floor(GRACE_TIME / Ts + 0.5)
                                        : s->f0 - 1;
    s->past = s->peak = -INFINITY;
    s->x_latch = s->forward = 0.0;
    s->detect = s->latch = s->reinit = -1;
    s->limited_on = 0;
    for (b = 0; b < 8; ++b) {
        s->bits[b] = 0;
    }
    s->prev_st = s->st_or = s->alarms = 0u;
    s->finite = 1;
}

/* The larger of a and b, NaN once either is NaN (a running worst that a NaN cannot hide in). */
static INLINE double worst(double a, double b)
{
    if (a != a) {
        return a;
    }
    return b > a || b != b ? b : a;
}

/* The envelope's figures of sample k (status st, current i; x_true and F before the sample). */
static INLINE void envelope_sample(trial_state_t *s, int64_t k, double x_true, double x_ref,
                                   double i, uint32_t st)
{
    int contact, b;
    const double F = plant_force(&s->pl, &contact);
    if (k >= s->f0) {
        s->past = worst(s->past, x_true - x_ref);
        s->peak = worst(s->peak, -F);
        if (s->detect < 0 && (st & (BIT_FROZEN | BIT_FAULT)) != 0u) {
            s->detect = k - s->f0;
        }
    }
    if (s->latch >= 0 && (s->reinit < 0 || k <= s->reinit)) {
        /* after the latch, up to the sample the host re-initialised at (its position is still
         * the safe state's doing) */
        const double d = x_true - s->x_latch;
        s->forward = worst(s->forward, d);
    }
    if (s->latch < 0 && (st & BIT_FAULT) != 0u) {
        s->latch = k;
        s->x_latch = x_true;
    }
    if (k < s->f0 || k > s->f2) {
        s->alarms |= st;
    }
    s->limited_on += (st & BIT_LIMITED) != 0u && (s->prev_st & BIT_LIMITED) == 0u;
    for (b = 0; b < 8; ++b) {
        s->bits[b] += (st >> b) & 1u;
    }
    s->st_or |= st;
    s->finite &= isfinite(i) && isfinite((double)virco_virtual_input(&s->c))
                 && isfinite((double)virco_position_estimate(&s->c))
                 && isfinite((double)virco_force_estimate(&s->c))
                 && isfinite((double)virco_force_eslkf(&s->c));
    s->prev_st = st;
}

/* Sample k: the camera reads the plant, the controller steps, the plant advances Ts. `model`
 * is the trial's (a constant where the caller knows it); `env`: an envelope run (the camera's
 * fault, the host's re-initialisation and the envelope's figures; a constant there too). */
static INLINE void trial_step(trial_state_t *s, size_t k, const double *x_ref, double Ts,
                              const trace_t *tr, int model, int env)
{
    const virco_trial_t *p = &s->q;
    double x_true, x_exposed, x_meas, i, e, normal = 0.0;
    uint32_t st;
    if (tr != NULL && tr->x_c != NULL && tr->x_c[k] != s->q.x_c) {
        s->q.x_c = tr->x_c[k];
        plant_surface_moved(&s->pl);
    }
    x_true = s->pl.x;
    if (s->noisy) {
        normal = tr != NULL && tr->noise != NULL ? tr->noise[k] : rng_normal(&s->r);
    }
    /* The camera: the reading of frame k is the exposure of frame k - L, the first L frames
     * repeat the first exposure (the ring starts full of it). */
    x_exposed = camera_expose(p, normal, x_true);
    if (k == 0) {
        int j;
        for (j = 0; j < RING; ++j) {
            s->frames[j] = x_exposed;
        }
    }
    s->frames[k & (RING - 1)] = x_exposed;
    x_meas = s->frames[(k - (size_t)s->L) & (RING - 1)];
    if (env) { /* as harness/world/camera.py's Camera.measure injects a fault */
        const int64_t kk = (int64_t)k;
        if (kk >= s->f0 && kk < s->f1 && p->fault_kind != FAULT_NONE) {
            x_meas = p->fault_kind == FAULT_FREEZE ? s->last : NAN;
        } else if (kk >= s->f1 && p->fault_offset != 0.0) {
            x_meas += p->fault_offset;
        }
        s->last = x_meas;
    }
    if (k == 0) {
        virco_init(&s->c, (virco_real_t)x_meas);
    } else if (env && p->reinit_after_latch != 0 && s->reinit < 0 && (int64_t)k >= s->f1
               && (s->prev_st & BIT_FAULT) != 0u) {
        virco_init(&s->c, (virco_real_t)x_meas); /* the host clears the latch */
        s->reinit = (int64_t)k;
    }
    i = (double)virco_step(&s->c, (virco_real_t)x_meas, (virco_real_t)x_ref[k]);
    st = virco_status(&s->c);
    e = x_true - x_ref[k];
    s->sum2 += e * e; /* NaN from the first NaN error on (trial_end) */
    s->emax = fabs(e) > s->emax ? fabs(e) : s->emax;
    s->imax = fabs(i) > s->imax ? fabs(i) : s->imax;
    s->sat += (st & VIRCO_STATUS_SATURATED) != 0;
    s->rej += (st & VIRCO_STATUS_MEAS_REJECTED) != 0;
    s->flt += (st & BIT_FAULT) != 0u;
    if (env) {
        envelope_sample(s, (int64_t)k, x_true, x_ref[k], i, st);
    }
    if (tr != NULL) {
        record(tr, k, &s->pl, &s->c, x_true, x_meas, i, st);
    }
    if (model == ELASTIC) {
        elastic_step(&s->pl, i, Ts);
    } else {
        ode_step(&s->pl, i, Ts, model);
    }
}

/* The figures after k samples. */
static void trial_end(const trial_state_t *s, size_t k, int env, virco_trial_result_t *out)
{
    /* A sum of squares is NaN exactly when one of its terms is: an error was NaN. */
    const int nan = s->sum2 != s->sum2;
    int b;
    out->rms_error = k ? sqrt(s->sum2 / (double)k) : 0.0;
    out->max_error = nan ? INFINITY : s->emax;
    out->peak_current = s->imax;
    out->saturated = s->sat;
    out->rejected = s->rej;
    out->faulted = s->flt;
    out->finite = !nan && isfinite(s->emax);
    out->envelope = env != 0;
    out->past_reference = env ? s->past : 0.0;
    out->peak_force = env ? s->peak : 0.0;
    out->forward_after_latch = env ? s->forward : 0.0;
    out->detection = env ? s->detect : 0;
    out->latched = env ? s->latch : 0;
    out->reinit = env ? s->reinit : 0;
    out->false_alarms = env ? (int64_t)s->alarms : 0;
    out->limited_switches = env ? s->limited_on : 0;
    out->accessors_finite = env ? s->finite : 0;
    out->status_or = env ? (int64_t)s->st_or : 0;
    for (b = 0; b < 8; ++b) {
        out->bit_samples[b] = env ? s->bits[b] : 0;
    }
}

/* Samples run: n, or fewer when a trace's chunk ended with the indenter out of view. `env`: an
 * envelope run (a trial with a fault is one anyway). */
static size_t run_trial(const virco_trial_t *trial, size_t n, const double *x_ref, double Ts,
                        int substeps, virco_trial_result_t *out, const trace_t *tr, int env)
{
    trial_state_t s;
    size_t k, to_check = tr != NULL ? tr->chunk : 0; /* samples left in the chunk (0: none) */
    env = env || has_fault(trial);
    trial_begin(&s, trial, Ts, substeps);
    for (k = 0; k < n; ++k) {
        trial_step(&s, k, x_ref, Ts, tr, s.q.model, env);
        if (to_check > 0 && (--to_check == 0 || k + 1 == n)) {
            if (!(s.pl.x >= tr->x_min && s.pl.x <= tr->x_max)) {
                ++k;
                break;
            }
            to_check = tr->chunk;
        }
    }
    if (tr != NULL && tr->end != NULL) {
        tr->end[0] = s.pl.x;
        tr->end[1] = s.pl.v;
        tr->end[2] = s.pl.u;
    }
    trial_end(&s, k, env, out);
    return k;
}

/* Two trials of one model in lockstep, sample by sample: each one's step is a chain of dependent
 * operations (camera, controller, plant, and round again), and two independent chains keep the
 * processor busy while either waits. */
static INLINE void run_pair(const virco_trial_t *ta, const virco_trial_t *tb, size_t n,
                            const double *x_ref, double Ts, int substeps,
                            virco_trial_result_t *oa, virco_trial_result_t *ob, int model,
                            int env, int requested)
{
    trial_state_t a, b;
    size_t k;
    trial_begin(&a, ta, Ts, substeps);
    trial_begin(&b, tb, Ts, substeps);
    for (k = 0; k < n; ++k) {
        trial_step(&a, k, x_ref, Ts, NULL, model, env);
        trial_step(&b, k, x_ref, Ts, NULL, model, env);
    }
    /* Each trial's figures are its own: the envelope's only where asked for or faulted, as if
     * it had run alone (its partner's fault changes nothing of it). */
    trial_end(&a, n, env && (requested || has_fault(ta)), oa);
    trial_end(&b, n, env && (requested || has_fault(tb)), ob);
}

/* A pair's loop specialised for its model and for envelope runs or not (`env`; `requested`:
 * the caller asked for the envelope's figures of every trial). */
#define PAIR_RUNNER(name, model)                                                                \
    static void name(const virco_trial_t *ta, const virco_trial_t *tb, size_t n,               \
                     const double *x_ref, double Ts, int substeps, virco_trial_result_t *oa,   \
                     virco_trial_result_t *ob, int env, int requested)                         \
    {                                                                                          \
        if (env) {                                                                             \
            run_pair(ta, tb, n, x_ref, Ts, substeps, oa, ob, model, 1, requested);             \
        } else {                                                                               \
            run_pair(ta, tb, n, x_ref, Ts, substeps, oa, ob, model, 0, requested);             \
        }                                                                                      \
    }
PAIR_RUNNER(run_pair_elastic, ELASTIC)
PAIR_RUNNER(run_pair_hertz, HERTZ)
PAIR_RUNNER(run_pair_viscoelastic, VISCOELASTIC)

/* Run n_trials trials of n samples each on the reference x_ref (figures only): the trials of
 * each model in pairs (run_pair, in the order they come), a model's odd one out alone. Every
 * trial's arithmetic is its own, so the results are those of one trial at a time, in any order
 * and whatever the trials beside it. `env`: envelope runs (a trial with a fault is one anyway;
 * a pair's loop is one when either of its trials is, which changes neither's trajectory nor,
 * run_pair, its figures). */
static void batch_run(size_t n_trials, const virco_trial_t *trials, size_t n,
                      const double *x_ref, double Ts, int substeps, virco_trial_result_t *out,
                      int env)
{
    int model;
    size_t t;
    for (model = ELASTIC; model <= VISCOELASTIC; ++model) {
        size_t waiting = n_trials; /* a trial of this model without a partner yet */
        for (t = 0; t < n_trials; ++t) {
            int pair_env;
            if (trials[t].model != model) {
                continue;
            }
            if (waiting == n_trials) {
                waiting = t;
                continue;
            }
            pair_env = env || has_fault(&trials[waiting]) || has_fault(&trials[t]);
            if (model == ELASTIC) {
                run_pair_elastic(&trials[waiting], &trials[t], n, x_ref, Ts, substeps,
                                 &out[waiting], &out[t], pair_env, env);
            } else if (model == HERTZ) {
                run_pair_hertz(&trials[waiting], &trials[t], n, x_ref, Ts, substeps,
                               &out[waiting], &out[t], pair_env, env);
            } else {
                run_pair_viscoelastic(&trials[waiting], &trials[t], n, x_ref, Ts, substeps,
                                      &out[waiting], &out[t], pair_env, env);
            }
            waiting = n_trials;
        }
        if (waiting < n_trials) {
            (void)run_trial(&trials[waiting], n, x_ref, Ts, substeps, &out[waiting], NULL, env);
        }
    }
    for (t = 0; t < n_trials; ++t) { /* a model number the C does not know: as run_trial does */
        if (trials[t].model < ELASTIC || trials[t].model > VISCOELASTIC) {
            (void)run_trial(&trials[t], n, x_ref, Ts, substeps, &out[t], NULL, env);
        }
    }
}

/* The trials' figures (the Monte Carlo of virco sweep): the envelope's only for trials with a
 * camera fault. */
void virco_batch_run(size_t n_trials, const virco_trial_t *trials, size_t n, const double *x_ref,
                     double Ts, int substeps, virco_trial_result_t *out)
{
    batch_run(n_trials, trials, n, x_ref, Ts, substeps, out, 0);
}

/* The trials' figures with the envelope's for every trial (a trial without a fault: the
 * status bits of a false-alarm run). */
void virco_batch_envelope(size_t n_trials, const virco_trial_t *trials, size_t n,
                          const double *x_ref, double Ts, int substeps,
                          virco_trial_result_t *out)
{
    batch_run(n_trials, trials, n, x_ref, Ts, substeps, out, 1);
}

/* One trial with its trajectory: the true position before each sample and the current (the
 * envelope's figures as virco_batch_run computes them: for a trial with a fault). */
void virco_batch_trace(const virco_trial_t *trial, size_t n, const double *x_ref, double Ts,
                       int substeps, virco_trial_result_t *out, double *x_true,
                       double *current)
{
    trace_t tr = {0};
    tr.x_true = x_true;
    tr.current = current;
    (void)run_trial(trial, n, x_ref, Ts, substeps, out, &tr, 0);
}

/* A scenario run (harness/experiments/scenarios.py): the camera's draws `noise` (NULL without noise) and
 * the surface of each sample `x_c` (NULL: fixed) in; every record of the closed loop out, one
 * per sample, as harness/experiments/closed_loop.py's run_closed_loop returns them. The run ends early, as
 * the Python loop run in chunks does, after a chunk of `chunk` samples that leaves the indenter
 * outside [x_min, x_max]. Returns the number of samples run; `end` receives the plant's final
 * position, velocity and dashpot extension. `envelope`: an envelope run (a trial with a fault
 * is one anyway). */
size_t virco_batch_scenario(const virco_trial_t *trial, size_t n, const double *x_ref, double Ts,
                            int substeps, const double *noise, const double *x_c, double x_min,
                            double x_max, size_t chunk, virco_trial_result_t *out,
                            double *x_true, double *x_meas, double *current,
                            double *force_true, double *force_estimate,
                            double *position_estimate, double *virtual_input,
                            double *force_eslkf, uint32_t *status, uint8_t *in_contact,
                            double *end, int envelope)
{
    trace_t tr;
    tr.noise = noise;
    tr.x_c = x_c;
    tr.x_min = x_min;
    tr.x_max = x_max;
    tr.chunk = chunk;
    tr.x_true = x_true;
    tr.x_meas = x_meas;
    tr.current = current;
    tr.force_true = force_true;
    tr.force_estimate = force_estimate;
    tr.position_estimate = position_estimate;
    tr.virtual_input = virtual_input;
    tr.force_eslkf = force_eslkf;
    tr.status = status;
    tr.in_contact = in_contact;
    tr.end = end;
    return run_trial(trial, n, x_ref, Ts, substeps, out, &tr, envelope);
}
