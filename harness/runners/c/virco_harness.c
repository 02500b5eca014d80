/*
 * Test-harness entry points compiled together with a generated firmware folder: whole
 * open-loop trajectories in one call, so that long comparisons with the Python reference do not
 * pay a ctypes call per sample. Not part of the firmware.
 */
#include <stddef.h>
#include "virco.h"

/* Initialise at x_meas[0]'s reading (x_init), then step n samples. Entry k of each estimate is
 * the accessor's value right after step k. */
void virco_harness_run(virco_t *c, size_t n, const virco_real_t *x_meas, const virco_real_t *x_ref,
                       virco_real_t *current, virco_real_t *virtual_input,
                       virco_real_t *position_estimate, virco_real_t *force_estimate,
                       virco_real_t *force_eslkf, uint32_t *status)
{
    size_t k;
    for (k = 0; k < n; ++k) {
        current[k] = virco_step(c, x_meas[k], x_ref[k]);
        virtual_input[k] = virco_virtual_input(c);
        position_estimate[k] = virco_position_estimate(c);
        force_estimate[k] = virco_force_estimate(c);
        force_eslkf[k] = virco_force_eslkf(c);
        status[k] = virco_status(c);
    }
}
