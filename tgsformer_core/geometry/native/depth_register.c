/* Depth registration: reproject a depth image into another camera with a z-buffer (the rule of
 * tgsformer_core.geometry.depth_registration, whose brute-force reference the tests compare).
 *
 * Each valid depth pixel (z > 0, finite) is the surface patch at depth z seen through its pixel:
 * its centre ray and its four corner rays (precomputed, undistorted, normalised: z = 1) are
 * scaled by z, moved into the target camera (R, t) and projected (fx, s, cx, fy, cy). The target
 * pixels whose centres lie in [u0, u1) x [v0, v1), the box of the projected corners, plus the
 * pixel nearest the projected centre, take the centre's target depth unless a nearer one is
 * there already. A box wider / taller than max_fp pixels is cut to max_fp around the centre.
 * Target pixels nothing projects to stay 0. Plain C99, built and loaded like splat_grid.c. */
#include <math.h>
#include <stdint.h>

static void project(const double *R, const double *t, double x, double y, double z,
                    double fx, double s, double cx, double fy, double cy,
                    double *u, double *v, double *zc) {
    const double X = R[0] * x + R[1] * y + R[2] * z + t[0];
    const double Y = R[3] * x + R[4] * y + R[5] * z + t[1];
    const double Z = R[6] * x + R[7] * y + R[8] * z + t[2];
    *zc = Z;
    *u = (fx * X + s * Y) / Z + cx;
    *v = (fy * Y) / Z + cy;
}

static void span(double lo, double hi, double c, int64_t max_fp, int64_t n, int64_t *a, int64_t *b) {
    int64_t i0 = (int64_t)ceil(lo), i1 = (int64_t)ceil(hi) - 1;
    const int64_t ic = (int64_t)floor(c + 0.5);
    if (ic < i0) i0 = ic;
    if (ic > i1) i1 = ic;
    if (i1 - i0 + 1 > max_fp) {
        i0 = ic - max_fp / 2;
        i1 = i0 + max_fp - 1;
    }
    if (i0 < 0) i0 = 0;
    if (i1 > n - 1) i1 = n - 1;
    *a = i0;
    *b = i1;
}

int64_t tgs_depth_register(int64_t Hd, int64_t Wd, const float *depth, const double *rays,
                           const double *corners, const double *R, const double *t,
                           double fx, double s, double cx, double fy, double cy,
                           int64_t Hc, int64_t Wc, int64_t max_fp, double min_z, float *out) {
    const int64_t Nc = Hc * Wc;
    for (int64_t i = 0; i < Nc; ++i) out[i] = INFINITY;
    int64_t projected = 0;
    for (int64_t y = 0; y < Hd; ++y) {
        for (int64_t x = 0; x < Wd; ++x) {
            const double z = depth[y * Wd + x];
            if (!(z > 0.0) || !isfinite(z)) continue;
            const double *r = rays + 2 * (y * Wd + x);
            double uc, vc, zc;
            project(R, t, r[0] * z, r[1] * z, z, fx, s, cx, fy, cy, &uc, &vc, &zc);
            if (!(zc > min_z)) continue;
            double u0 = INFINITY, u1 = -INFINITY, v0 = INFINITY, v1 = -INFINITY;
            int ok = 1;
            for (int k = 0; k < 4 && ok; ++k) {
                const int64_t cy_ = y + (k >> 1), cx_ = x + (k & 1);
                const double *q = corners + 2 * (cy_ * (Wd + 1) + cx_);
                double u, v, zq;
                project(R, t, q[0] * z, q[1] * z, z, fx, s, cx, fy, cy, &u, &v, &zq);
                if (!(zq > min_z)) ok = 0;
                if (u < u0) u0 = u;
                if (u > u1) u1 = u;
                if (v < v0) v0 = v;
                if (v > v1) v1 = v;
            }
            if (!ok) continue;
            int64_t a, b, c, d;
            span(u0, u1, uc, max_fp, Wc, &a, &b);
            span(v0, v1, vc, max_fp, Hc, &c, &d);
            if (a > b || c > d) continue;
            const float zf = (float)zc;
            ++projected;
            for (int64_t j = c; j <= d; ++j) {
                float *row = out + j * Wc;
                for (int64_t i = a; i <= b; ++i)
                    if (zf < row[i]) row[i] = zf;
            }
        }
    }
    for (int64_t i = 0; i < Nc; ++i)
        if (isinf(out[i])) out[i] = 0.0f;
    return projected;
}
