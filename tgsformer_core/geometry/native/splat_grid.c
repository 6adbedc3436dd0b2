/* Decoupled Gaussian-to-voxel splatting on a regular grid (TGSFormer eqs. 2-5), inference only.
 *
 * The same sums as tgsformer_core/geometry/splat.py's torch path, evaluated in one pass without
 * autograd and without (Gaussian, voxel) pair tensors: for each Gaussian (in the caller's order,
 * which fixes the summation order of every voxel), the rows ix inside its x extent, per row the
 * iy interval of the (x, y) marginal ellipse, per column the z run of the ellipsoid, all solved in
 * closed form in double precision and widened by SLACK voxels; each voxel of a run then gets the
 * exact test m^2 <= r^2 and
 *
 *     empty[v]      *= 1 - min(a g, 1 - AG_CLAMP_EPS),   g = exp(-m^2 / 2)
 *     out[v, 1 + c] += g * inv_norm * probs[c]
 *
 * (the torch path sums log1p(-a g) and takes exp: the same product; here it is kept in double,
 * which is exact to float precision, and costs no transcendental per pair; g follows a two-term
 * recurrence along each z run, see below) and tgs_splat_finish turns the sums into
 * probabilities in place: out[v] = [1 - alpha, alpha e] with 1 - alpha = empty[v] and e = out[v, 1:] / sum(out[v, 1:]) ([1, 0, ...] where no
 * Gaussian reached the voxel).
 *
 * Plain C99, no Python or torch headers: built by tgsformer_core/geometry/native.py with the
 * system C compiler (-O3, -ffp-contract=off: the same results on every x86_64 / aarch64 host)
 * and called through ctypes on contiguous CPU buffers.
 */
#include <math.h>
#include <stdint.h>

#define AG_CLAMP_EPS 1e-6f
#define SLACK 1e-3

/* Gaussian table row: mx my mz | sxx sxy syy | lxx lxy lxz lyy lyz lzz | a inv_norm (14 doubles). */
#define ROW 14

static int64_t clampi(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* [first, last] voxel indices along an axis whose centres c_i = o + v (i + 0.5) satisfy
 * |c_i - centre| <= half, clipped to [0, n - 1]; returns 0 when the interval is empty. */
static int axis_range(double centre, double half, double o, double v, int64_t n, int64_t *first, int64_t *last) {
    double lo = ceil((centre - half - o) / v - 0.5 - SLACK);
    double hi = floor((centre + half - o) / v - 0.5 + SLACK);
    if (!(lo <= hi) || hi < 0 || lo > (double)(n - 1)) return 0;
    *first = clampi((int64_t)lo, 0, n - 1);
    *last = clampi((int64_t)hi, 0, n - 1);
    return *first <= *last;
}

int64_t tgs_splat_grid(
    int64_t n_order, const int64_t *order,      /* Gaussians to visit, in this order */
    const double *table,                          /* [N, ROW] see above */
    const float *probs, int64_t c1,               /* [N, c1] softmax of the class logits */
    double ox, double oy, double oz, double v,    /* grid corner (metres) and voxel edge */
    int64_t X, int64_t Y, int64_t Z, double r2,   /* grid dims, squared Mahalanobis radius */
    double *empty,                                /* [X * Y * Z] product of (1 - a g), starts at 1 */
    float *out)                                   /* [X * Y * Z, 1 + c1]: columns 1.. accumulated in place */
{
    int64_t pairs = 0;
    const float clamp = 1.0f - AG_CLAMP_EPS;
    for (int64_t k = 0; k < n_order; ++k) {
        const int64_t i = order[k];
        const double *t = table + i * ROW;
        const double mx = t[0], my = t[1], mz = t[2];
        const double sxx = t[3], sxy = t[4], syy = t[5];
        const double lxx = t[6], lxy = t[7], lxz = t[8], lyy = t[9], lyz = t[10], lzz = t[11];
        const float a = (float)t[12], inv_norm = (float)t[13];
        const float *pr = probs + i * c1;
        const double det2 = sxx * syy - sxy * sxy;
        if (!(sxx > 0) || !(det2 > 0) || !(lzz > 0)) continue;
        int64_t x0, x1;
        if (!axis_range(mx, sqrt(r2 * sxx), ox, v, X, &x0, &x1)) continue;
        for (int64_t ix = x0; ix <= x1; ++ix) {
            const double dx = ox + v * ((double)ix + 0.5) - mx;
            const double rest_x = r2 - dx * dx / sxx;   /* budget left for (dy, dz) */
            if (rest_x < 0) continue;
            int64_t y0, y1;   /* marginal (x, y) ellipse: dy about sxy / sxx dx, curvature sxx / det2 */
            if (!axis_range(my + sxy / sxx * dx, sqrt(rest_x * det2 / sxx), oy, v, Y, &y0, &y1)) continue;
            for (int64_t iy = y0; iy <= y1; ++iy) {
                const double dy = oy + v * ((double)iy + 0.5) - my;
                const double lin = lxz * dx + lyz * dy;                       /* m^2 = lzz dz^2 + 2 lin dz + q */
                const double q = lxx * dx * dx + 2.0 * lxy * dx * dy + lyy * dy * dy;
                const double base = q - lin * lin / lzz;                       /* minimum over dz */
                if (base > r2) continue;
                const double zc = mz - lin / lzz;                              /* world z of that minimum */
                int64_t z0, z1;
                if (!axis_range(zc, sqrt((r2 - base) / lzz), oz, v, Z, &z0, &z1)) continue;
                const int64_t col = (ix * Y + iy) * Z;
                /* along the run, g = exp(-m^2 / 2) follows g_{k+1} = g_k s_k, s_{k+1} = s_k w with
                 * s_k = exp(-lzz (2 t_k v + v^2) / 2), w = exp(-lzz v^2): two exp per run, not per voxel */
                double tz = oz + v * ((double)z0 + 0.5) - zc;
                double m2 = base + lzz * tz * tz;
                double gk = exp(-0.5 * m2);
                double sk = exp(-0.5 * lzz * (2.0 * tz * v + v * v));
                const double w = exp(-lzz * v * v);
                for (int64_t iz = z0; iz <= z1; ++iz, tz += v, gk *= sk, sk *= w) {
                    if (base + lzz * tz * tz > r2) continue;
                    const float g = (float)gk;
                    float ag = a * g;
                    if (ag > clamp) ag = clamp;
                    const int64_t vox = col + iz;
                    empty[vox] *= 1.0 - (double)ag;
                    const float p = g * inv_norm;
                    float *row = out + vox * (c1 + 1) + 1;
                    for (int64_t c = 0; c < c1; ++c) row[c] += p * pr[c];
                    ++pairs;
                }
            }
        }
    }
    return pairs;
}

/* out: [V, C] with out[:, 1:] the class sums of tgs_splat_grid; empty_prod: [V]. In place. */
void tgs_splat_finish(int64_t V, int64_t C, const double *empty_prod, float *out) {
    for (int64_t v = 0; v < V; ++v) {
        float *row = out + v * C;
        const float empty = (float)empty_prod[v];
        float den = 0.0f;
        for (int64_t c = 1; c < C; ++c) den += row[c];
        const float scale = den > 0.0f ? (1.0f - empty) / (den > 1e-30f ? den : 1e-30f) : 0.0f;
        row[0] = empty;
        for (int64_t c = 1; c < C; ++c) row[c] *= scale;
    }
}
