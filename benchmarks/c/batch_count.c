/*
 * batch_count.c: one call of virco_batch_run on a table of trials, to be counted under callgrind
 * (benchmarks/harness_throughput.py: --toggle-collect=virco_batch_run).
 *
 *   batch_count TRIALS N_TRIALS TRIAL_BYTES RESULT_BYTES X_REF N TS SUBSTEPS
 *
 * TRIALS holds N_TRIALS rows of harness/runners/batch.py's TRIAL_DTYPE (TRIAL_BYTES each), X_REF
 * the N samples of the reference as doubles; TS is the sample period [s]. Linked against the
 * batch library of a generated folder (batch.library_path); the rows are passed through as bytes.
 */
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>

void virco_batch_run(size_t n_trials, const void *trials, size_t n, const double *x_ref,
                     double Ts, int substeps, void *out);

static void *read_file(const char *path, size_t bytes)
{
    FILE *f = fopen(path, "rb");
    void *data = malloc(bytes ? bytes : 1);
    if (f == NULL || data == NULL || fread(data, 1, bytes, f) != bytes) {
        fprintf(stderr, "batch_count: cannot read %lu bytes of %s\n", (unsigned long)bytes, path);
        exit(2);
    }
    fclose(f);
    return data;
}

int main(int argc, char **argv)
{
    size_t n_trials, trial_bytes, result_bytes, n;
    void *trials, *out;
    double *x_ref;
    if (argc != 9) {
        fprintf(stderr, "usage: %s TRIALS N_TRIALS TRIAL_BYTES RESULT_BYTES X_REF N TS SUBSTEPS\n",
                argv[0]);
        return 2;
    }
    n_trials = strtoul(argv[2], NULL, 10);
    trial_bytes = strtoul(argv[3], NULL, 10);
    result_bytes = strtoul(argv[4], NULL, 10);
    n = strtoul(argv[6], NULL, 10);
    trials = read_file(argv[1], n_trials * trial_bytes);
    x_ref = read_file(argv[5], n * sizeof *x_ref);
    out = calloc(n_trials ? n_trials : 1, result_bytes);
    if (out == NULL) {
        return 2;
    }
    virco_batch_run(n_trials, trials, n, x_ref, atof(argv[7]), atoi(argv[8]), out);
    free(out);
    free(x_ref);
    free(trials);
    return 0;
}
