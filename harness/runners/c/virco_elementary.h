/* Elementary functions of the simulated world, the same bits on every machine.
 *
 * The same operations in the same order as harness/world/elementary.py (its notes give the
 * methods): IEEE 754 sums, products and quotients of doubles, ldexp, frexp, floor, fabs and
 * copysign, nothing of the C library's exp, log, sin or cos, whose last bits depend on the
 * processor's instructions. Compile with -ffp-contract=off, so that no product and sum are fused:
 * tests/test_elementary.py checks these against the Python functions bit for bit, and both
 * against mpmath.
 */
#ifndef VIRCO_ELEMENTARY_H
#define VIRCO_ELEMENTARY_H

#include <math.h>

#define VE_LN2_HI 6.93147180369123816490e-01
#define VE_LN2_LO 1.90821492927058770002e-10
#define VE_INV_LN2 1.44269504088896338700e+00
#define VE_PIO2_1 1.57079632673412561417e+00
#define VE_PIO2_2 6.07710050630396597660e-11
#define VE_PIO2_3 2.02226624871116645580e-21
#define VE_INV_PIO2 6.36619772367581382433e-01
#define VE_SQRT_HALF 0.7071067811865476
#define VE_SQRT3 1.7320508075688772
#define VE_TAN_PI12 0.2679491924311227
#define VE_PI_6 0.5235987755982989
#define VE_PI_2 1.5707963267948966
#define VE_PI 3.141592653589793

/* 1/k!, k = 0..18, correctly rounded: k! is exact in a double up to 18!. */
static double ve_inv_fact(int k)
{
    double f = 1.0;
    int j;
    for (j = 2; j <= k; ++j) {
        f *= (double)j;
    }
    return 1.0 / f;
}

/* Horner's rule over c[0..n-1], from the highest degree down. */
static double ve_poly(const double *c, int n, double x)
{
    double acc = c[n - 1];
    int i;
    for (i = n - 2; i >= 0; --i) {
        acc = acc * x + c[i];
    }
    return acc;
}

static double ve_exp_c[15], ve_log_c[12], ve_sin_c[9], ve_cos_c[10], ve_sinh_c[8], ve_atan_c[15],
    ve_atanh_c[29];
static int ve_ready;

static void ve_init(void)
{
    int k;
    if (ve_ready) {
        return;
    }
    for (k = 0; k < 15; ++k) {
        ve_exp_c[k] = ve_inv_fact(k);
        ve_atan_c[k] = (k % 2 ? -1.0 : 1.0) / (double)(2 * k + 1);
    }
    for (k = 0; k < 12; ++k) {
        ve_log_c[k] = 2.0 / (double)(2 * k + 1);
    }
    for (k = 0; k < 9; ++k) {
        ve_sin_c[k] = (k % 2 ? -1.0 : 1.0) * ve_inv_fact(2 * k + 1);
    }
    for (k = 0; k < 10; ++k) {
        ve_cos_c[k] = (k % 2 ? -1.0 : 1.0) * ve_inv_fact(2 * k);
    }
    for (k = 0; k < 8; ++k) {
        ve_sinh_c[k] = ve_inv_fact(2 * k + 1);
    }
    for (k = 0; k < 29; ++k) {
        ve_atanh_c[k] = 1.0 / (double)(2 * k + 1);
    }
    ve_ready = 1;
}

static double ve_exp(double x)
{
    double c, k, r;
    ve_init();
    if (x != x) {
        return x;
    }
    if (x > 720.0) {
        return INFINITY;
    }
    if (x < -760.0) {
        return 0.0;
    }
    c = x;
    k = floor(c * VE_INV_LN2 + 0.5);
    r = (c - k * VE_LN2_HI) - k * VE_LN2_LO;
    return ldexp(ve_poly(ve_exp_c, 15, r), (int)k);
}

static double ve_log(double x)
{
    double m, e, f, s, z;
    int ei;
    ve_init();
    if (x != x || x < 0.0) {
        return NAN;
    }
    if (x == 0.0) {
        return -INFINITY;
    }
    if (x == INFINITY) {
        return INFINITY;
    }
    m = frexp(x, &ei);
    if (m < VE_SQRT_HALF) {
        m = m * 2.0;
        ei -= 1;
    }
    e = (double)ei;
    f = m - 1.0;
    s = f / (m + 1.0);
    z = s * s;
    return e * VE_LN2_HI + (s * ve_poly(ve_log_c, 12, z) + e * VE_LN2_LO);
}

/* sin and cos of x together (accurate for |x| < 1e6). */
static void ve_sin_cos(double x, double *sin_x, double *cos_x)
{
    double k, r, z, s, c, q4;
    int q;
    ve_init();
    if (!isfinite(x)) {
        *sin_x = NAN;
        *cos_x = NAN;
        return;
    }
    k = floor(x * VE_INV_PIO2 + 0.5);
    r = ((x - k * VE_PIO2_1) - k * VE_PIO2_2) - k * VE_PIO2_3;
    q4 = k - 4.0 * floor(k / 4.0);
    q = (int)q4;
    z = r * r;
    s = r * ve_poly(ve_sin_c, 9, z);
    c = ve_poly(ve_cos_c, 10, z);
    switch (q) {
    case 0: *sin_x = s; *cos_x = c; break;
    case 1: *sin_x = c; *cos_x = -s; break;
    case 2: *sin_x = -s; *cos_x = -c; break;
    default: *sin_x = -c; *cos_x = s; break;
    }
}

static double ve_sin(double x)
{
    double s, c;
    ve_sin_cos(x, &s, &c);
    return s;
}

static double ve_cos(double x)
{
    double s, c;
    ve_sin_cos(x, &s, &c);
    return c;
}

static double ve_sinh(double x)
{
    double e;
    ve_init();
    if (fabs(x) < 0.5) {
        return x * ve_poly(ve_sinh_c, 8, x * x);
    }
    e = ve_exp(fabs(x));
    return copysign(0.5 * (e - 1.0 / e), x);
}

static double ve_cosh(double x)
{
    const double e = ve_exp(fabs(x));
    return 0.5 * (e + 1.0 / e);
}

static double ve_atan(double x)
{
    double t = fabs(x), out;
    int inverted = 0, shifted = 0;
    ve_init();
    if (x != x) {
        return x;
    }
    if (t > 1.0) {
        t = 1.0 / t;
        inverted = 1;
    }
    if (t > VE_TAN_PI12) {
        t = (t * VE_SQRT3 - 1.0) / (t + VE_SQRT3);
        shifted = 1;
    }
    out = t * ve_poly(ve_atan_c, 15, t * t);
    if (shifted) {
        out = out + VE_PI_6;
    }
    if (inverted) {
        out = VE_PI_2 - out;
    }
    return copysign(out, x);
}

static double ve_atan2(double y, double x)
{
    if (x != x || y != y) {
        return NAN;
    }
    if (x > 0.0) {
        return ve_atan(y / x);
    }
    if (x < 0.0) {
        return y >= 0.0 ? ve_atan(y / x) + VE_PI : ve_atan(y / x) - VE_PI;
    }
    return y > 0.0 ? VE_PI_2 : (y < 0.0 ? -VE_PI_2 : 0.0);
}

static double ve_atanh(double x)
{
    ve_init();
    if (fabs(x) < 0.5) {
        return x * ve_poly(ve_atanh_c, 29, x * x);
    }
    return 0.5 * ve_log((1.0 + x) / (1.0 - x));
}

#endif
