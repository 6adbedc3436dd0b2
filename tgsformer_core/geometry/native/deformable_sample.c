/* Deformable image aggregation of the GSE block (models/encoder_block.py: deformable_sample),
 * inference only:
 *
 *     out[n, e] = sum_{l, p} weights[n, g(e), l, p] * bilinear(feats_l[:, :, e], grid[n, p])
 *
 * with g(e) = e / (E / G) the channel group of channel e and bilinear() F.grid_sample's
 * (mode bilinear, padding zeros, align_corners False): pixel x = ((gx + 1) W - 1) / 2, corners
 * outside the image read 0. Feature maps are channels-last ([h_l, w_l, E], contiguous), so each
 * corner is one contiguous E-vector. Plain C99, built and loaded like splat_grid.c.
 *
 * Vectorised over the E channels: per point the group weights are spread to one weight per
 * channel (ws[e] = w[g(e)]), so each corner is one multiply-add over a contiguous E-vector,
 *     o[e] += (cw * ws[e]) * v[e],
 * the same operations in the same order per channel as a scalar loop over groups, hence the same
 * bits whatever the vector width. The AVX2 clone is picked at load time on CPUs that have it
 * (GCC / Clang target_clones); no fused multiply-add (-ffp-contract=off), so every x86_64 host
 * computes the same floats.
 */
#include <math.h>
#include <stdint.h>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define TGS_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define TGS_CLONES
#endif

#define TGS_MAX_E 1024

TGS_CLONES
void tgs_deformable_sample(
    int64_t N, int64_t P, int64_t L, int64_t G, int64_t E,
    const int64_t *feat_ptrs,    /* [L] addresses of float [h_l, w_l, E] */
    const int64_t *hw,           /* [L, 2] h_l, w_l */
    const float *grid,           /* [N, P, 2] normalised x, y */
    const float *weights,        /* [N, G, L, P] */
    float *out)                  /* [N, E], overwritten; E <= TGS_MAX_E */
{
    const int64_t Eg = E / G;
    float ws[TGS_MAX_E];
    for (int64_t n = 0; n < N; ++n) {
        float *restrict o = out + n * E;
        for (int64_t e = 0; e < E; ++e) o[e] = 0.0f;
        for (int64_t l = 0; l < L; ++l) {
            const float *f = (const float *)(intptr_t)feat_ptrs[l];
            const int64_t H = hw[2 * l], W = hw[2 * l + 1];
            for (int64_t p = 0; p < P; ++p) {
                const float gx = grid[(n * P + p) * 2], gy = grid[(n * P + p) * 2 + 1];
                const float x = ((gx + 1.0f) * (float)W - 1.0f) * 0.5f;
                const float y = ((gy + 1.0f) * (float)H - 1.0f) * 0.5f;
                if (!(x > -1.0f && x < (float)W && y > -1.0f && y < (float)H)) continue;  /* every corner outside (or NaN) */
                const float xf = floorf(x), yf = floorf(y);
                const int64_t x0 = (int64_t)xf, y0 = (int64_t)yf;
                const float fx = x - xf, fy = y - yf;
                const float cw[4] = {(1.0f - fx) * (1.0f - fy), fx * (1.0f - fy), (1.0f - fx) * fy, fx * fy};
                const int64_t cx[4] = {x0, x0 + 1, x0, x0 + 1}, cy[4] = {y0, y0, y0 + 1, y0 + 1};
                for (int64_t g = 0; g < G; ++g) {
                    const float w = weights[((n * G + g) * L + l) * P + p];
                    for (int64_t e = g * Eg; e < (g + 1) * Eg; ++e) ws[e] = w;
                }
                for (int64_t k = 0; k < 4; ++k) {
                    if (cx[k] < 0 || cx[k] >= W || cy[k] < 0 || cy[k] >= H) continue;
                    const float *restrict v = f + (cy[k] * W + cx[k]) * E;
                    const float c = cw[k];
                    for (int64_t e = 0; e < E; ++e) o[e] += (c * ws[e]) * v[e];
                }
            }
        }
    }
}
