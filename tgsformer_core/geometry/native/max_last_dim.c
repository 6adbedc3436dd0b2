/* Max and argmax over the last axis of a contiguous float32 [V, C] array, as torch.max(x, -1):
 * the first index of the maximum wins ties, and a NaN in a row is its maximum (first NaN).
 * torch's CPU reduction over a short innermost axis (C = 12 classes) is ~20x slower than this
 * loop. Plain C99, built and loaded like splat_grid.c. */
#include <stdint.h>

void tgs_max_last_dim(int64_t V, int64_t C, const float *x, float *max_out, int64_t *arg_out) {
    for (int64_t v = 0; v < V; ++v) {
        const float *row = x + v * C;
        float best = row[0];
        int64_t arg = 0;
        if (best == best) {
            for (int64_t c = 1; c < C; ++c) {
                const float r = row[c];
                if (r != r) { best = r; arg = c; break; }
                if (r > best) { best = r; arg = c; }
            }
        }
        max_out[v] = best;
        arg_out[v] = arg;
    }
}
