/*
 * Processor-in-the-loop driver: runs the generated controller over a recorded trajectory.
 *
 * Usage (semihosting command line): pil IN OUT [nopaint]
 *   IN   n pairs (x_meas, x_ref) of virco_real_t, native byte order (little-endian), [m].
 *   OUT  written column by column: n currents, n virtual inputs, n position estimates,
 *        n force estimates (virco_real_t), then n status words (uint32_t); entry k of each
 *        estimate is the accessor's value right after step k (as virco_harness_run on the host).
 * The controller starts with virco_init(x_meas[0]). One line on stdout reports the step count,
 * sizeof(virco_t) and the deepest stack virco_step used (measured by painting the stack below
 * the caller before each step; "nopaint" skips that, and reports 0, for instruction counting).
 * Exit status 0 on success, 2 on an I/O error, 3 on too many steps.
 *
 * Everything is read before the first step and written after the last, so that between the
 * steps only the controller and pil_run execute (harness/runners/pil.py counts instructions there).
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "virco.h"

#ifndef PIL_MAX_STEPS
#define PIL_MAX_STEPS 16384u
#endif
/* Bytes of stack painted below the caller of virco_step: far more than the 100-byte budget. */
#define PIL_PAINT_BYTES 1024u
#define PIL_PAINT_WORD 0xC5A3C5A3u

static virco_real_t pil_in[2u * PIL_MAX_STEPS];
static virco_real_t pil_out[5u * PIL_MAX_STEPS];
static uint32_t pil_status[PIL_MAX_STEPS];
static virco_t pil_controller;

/* Step the controller over n samples; returns the deepest stack one virco_step used [bytes]
 * (0 unless paint). noinline: harness/runners/pil.py recognises the return from virco_step as the first
 * instruction back in this function. */
__attribute__((noinline)) static size_t pil_run(virco_t *c, size_t n, int paint_stack)
{
    size_t k;
    size_t deepest = 0u;
    for (k = 0u; k < n; ++k) {
        uintptr_t sp;
        volatile uint32_t *paint;
        size_t j;
        size_t used;
        /* Writing below the stack pointer is safe here: no interrupt is enabled, and this loop
         * calls nothing between the paint and the step. */
        __asm__ volatile("mov %0, sp" : "=r"(sp));
        paint = (volatile uint32_t *)(sp - PIL_PAINT_BYTES);
        for (j = 0u; paint_stack && j < PIL_PAINT_BYTES / 4u; ++j) {
            paint[j] = PIL_PAINT_WORD;
        }
        pil_out[k] = virco_step(c, pil_in[2u * k], pil_in[2u * k + 1u]);
        for (j = 0u; paint_stack && j < PIL_PAINT_BYTES / 4u && paint[j] == PIL_PAINT_WORD; ++j) {
        }
        used = paint_stack ? PIL_PAINT_BYTES - 4u * j : 0u;
        if (used > deepest) {
            deepest = used;
        }
        pil_out[n + k] = virco_virtual_input(c);
        pil_out[2u * n + k] = virco_position_estimate(c);
        pil_out[3u * n + k] = virco_force_estimate(c);
        pil_out[4u * n + k] = virco_force_eslkf(c);
        pil_status[k] = virco_status(c);
    }
    return deepest;
}

int main(int argc, char **argv)
{
    const char *in_name = argc > 1 ? argv[1] : "pil_in.bin";
    const char *out_name = argc > 2 ? argv[2] : "pil_out.bin";
    FILE *f;
    size_t got;
    size_t n;
    size_t stack;
    int ok;

    f = fopen(in_name, "rb");
    if (f == NULL) {
        printf("virco-pil: cannot open %s\n", in_name);
        return 2;
    }
    got = fread(pil_in, sizeof pil_in[0], 2u * PIL_MAX_STEPS + 1u, f);
    (void)fclose(f);
    if (got > 2u * PIL_MAX_STEPS) {
        printf("virco-pil: more than %lu steps\n", (unsigned long)PIL_MAX_STEPS);
        return 3;
    }
    n = got / 2u;
    if (n == 0u || got % 2u != 0u) {
        printf("virco-pil: %s holds %lu values, not a whole number of pairs\n", in_name,
               (unsigned long)got);
        return 2;
    }

    virco_init(&pil_controller, pil_in[0]);
    stack = pil_run(&pil_controller, n, !(argc > 3 && strcmp(argv[3], "nopaint") == 0));

    f = fopen(out_name, "wb");
    if (f == NULL) {
        printf("virco-pil: cannot create %s\n", out_name);
        return 2;
    }
    ok = fwrite(pil_out, sizeof pil_out[0], 5u * n, f) == 5u * n
         && fwrite(pil_status, sizeof pil_status[0], n, f) == n;
    ok = fclose(f) == 0 && ok;
    if (!ok) {
        printf("virco-pil: cannot write %s\n", out_name);
        return 2;
    }
    printf("virco-pil steps=%lu state_bytes=%lu step_stack_bytes=%lu\n", (unsigned long)n,
           (unsigned long)sizeof(virco_t), (unsigned long)stack);
    return 0;
}
