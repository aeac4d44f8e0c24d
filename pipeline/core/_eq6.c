/* The compiled kernels of Eq. 6 (pipeline/core/eq6.py explains the method), called
 * through ctypes by every thread of a pool at once, each claiming chunks of the pixels
 * (pipeline/core/kernels.py).
 *
 * Strict IEEE arithmetic (no -ffast-math, no contraction into FMA: pyproject.toml
 * passes -ffp-contract=off): every sum accumulates in the order written here (the
 * passes' in four SIMD lanes, frame j in lane j mod 4, the lanes added in a fixed order
 * at the end; the screen's per candidate, frame after frame). The AVX2 and the generic
 * builds of a function (target_clones) do the same operations lane by lane, so a fit
 * gives the same maps on every x86-64 machine and every thread count.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Columns of the per-pixel output (eq6.py: _A ... _VAR_O). */
enum { OUT_A, OUT_D, OUT_LOGR, OUT_O, OUT_COST, OUT_COST_CONST, OUT_NOBS, OUT_VAR_LOGR,
       OUT_VAR_O, N_OUT };

/* Entries of the per-point sums of projection_sums. */
enum { SG, SGG, SGP, SE1, SE2, SGE1, SGE2, S11, S12, S22, SPE1, SPE2, N_SUMS };

/* Python's max(a, b) and min(a, b): the first argument unless the second is strictly
 * larger (smaller), NaN included, as the numba kernels these replaced computed. */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

/* The pixels of a kernel call are shared by the threads that run it (one call each,
 * pipeline/core/kernels.py): each claims the next chunk of [*next, n_pix) until none is
 * left, so threads that draw slow pixels take fewer chunks. Returns the chunk's first
 * pixel, and its end in *end; n_pix when none is left. */
static inline int64_t claim(int64_t *next, int64_t n_pix, int64_t chunk, int64_t *end)
{
    int64_t first = __atomic_fetch_add(next, chunk, __ATOMIC_RELAXED);
    *end = first + chunk < n_pix ? first + chunk : n_pix;
    return first < n_pix ? first : n_pix;
}

/* phi sampled at last + 1 points over J = [j0, j0 + last / inv_step], linear between, as
 * segments: segments[2k] = samples[k] and segments[2k + 1] = samples[k + 1] - samples[k]
 * for k < last, and (samples[last], 0) at k = last (the clamped end). */
typedef struct {
    const double *samples;
    double j0;
    double inv_step;
    int64_t last;
    const double *segments;
} Phi;

/* phi->segments from phi->samples into segments (2 (last + 1),). */
static void phi_segments(const Phi *phi, double *segments)
{
    for (int64_t k = 0; k < phi->last; k++) {
        segments[2 * k] = phi->samples[k];
        segments[2 * k + 1] = phi->samples[k + 1] - phi->samples[k];
    }
    segments[2 * phi->last] = phi->samples[phi->last];
    segments[2 * phi->last + 1] = 0.0;
}

/* One pixel's frames and the sums of its observations alone. The passes read lanes:
 * times, values and weights, each n_lanes long (n_frames rounded up to a multiple of 4;
 * the frames past the last, and those of weight 0, count as weight 0 and value 0). */
typedef struct {
    const double *t;
    const double *p;
    const float *w;
    int64_t n_frames;
    double sw, sp, spp;
    double *lanes;
    int64_t n_lanes;
} Pixel;

/* Four frames in SIMD lanes (GCC vector extensions: AVX2 where the CPU has it, two
 * SSE2 halves otherwise, the same IEEE operations lane by lane either way). */
typedef double v4d __attribute__((vector_size(32)));
typedef int64_t v4l __attribute__((vector_size(32)));
typedef int32_t v4i __attribute__((vector_size(16)));
typedef double v2d __attribute__((vector_size(16)));

static inline __attribute__((always_inline)) v4d select4(v4l mask, v4d a, v4d b)
{
    return (v4d)((mask & (v4l)a) | (~mask & (v4l)b));
}

static inline __attribute__((always_inline)) double sum4(v4d v)
{
    return (v[0] + v[1]) + (v[2] + v[3]);
}

/* Frames j..j+3 of a pixel's lanes: times, values and weights. */
static inline __attribute__((always_inline)) void load4(const Pixel *px, int64_t j, v4d *t,
                                                        v4d *p, v4d *w)
{
    memcpy(t, px->lanes + j, sizeof *t);
    memcpy(p, px->lanes + px->n_lanes + j, sizeof *p);
    memcpy(w, px->lanes + 2 * px->n_lanes + j, sizeof *w);
}

/* phi and dphi/dt' of the clamped linear interpolant at four effective times. */
static inline __attribute__((always_inline)) void phi_eval4(const Phi *phi, v4d s, v4d *g,
                                                            v4d *dg)
{
    const v4d zero = {0.0, 0.0, 0.0, 0.0};
    v4d x = (s - phi->j0) * phi->inv_step;
    /* Clamped to [0, last], NaN to 0: at either end, f = 0 and the segment's start is
     * phi's end value. Past the last sample the segment is flat (dphi = 0); before the
     * first, dphi is masked to 0. */
    v4l inside = x > 0.0;
    x = select4(inside, x, zero);
    x = select4(x < (double)phi->last, x, zero + (double)phi->last);
    v4i k = __builtin_convertvector(x, v4i);
    v2d s0, s1, s2, s3;
    memcpy(&s0, phi->segments + 2 * k[0], sizeof s0);
    memcpy(&s1, phi->segments + 2 * k[1], sizeof s1);
    memcpy(&s2, phi->segments + 2 * k[2], sizeof s2);
    memcpy(&s3, phi->segments + 2 * k[3], sizeof s3);
    v4d a = __builtin_shufflevector(s0, s2, 0, 1, 2, 3);
    v4d b = __builtin_shufflevector(s1, s3, 0, 1, 2, 3);
    v4d lo = __builtin_shufflevector(a, b, 0, 4, 2, 6);
    v4d rise = __builtin_shufflevector(a, b, 1, 5, 3, 7);
    v4d f = x - __builtin_convertvector(k, v4d);
    *g = lo + f * rise;
    *dg = select4(inside, rise * phi->inv_step, zero);
}

/* One pass over the frames at (log R, O): every sum the projected residual and its
 * Gauss-Newton system are formed from. An accepted Levenberg-Marquardt step needs
 * both at its new point: one pass instead of two. Frames j = l mod 4 accumulate in
 * lane l, and the lanes are summed in a fixed order at the end. */
__attribute__((target_clones("avx2", "default"))) static void
projection_sums(const Pixel *px, const Phi *phi, double u, double off, double *s)
{
    double rate = exp(u);
    const v4d zero = {0.0, 0.0, 0.0, 0.0};
    v4d sg = zero, sgg = zero, sgp = zero, se1 = zero, se2 = zero, sge1 = zero;
    v4d sge2 = zero, s11 = zero, s12 = zero, s22 = zero, spe1 = zero, spe2 = zero;
    for (int64_t j = 0; j < px->n_lanes; j += 4) {
        v4d t, p, w, g, dg;
        load4(px, j, &t, &p, &w);
        phi_eval4(phi, rate * t - off, &g, &dg);
        v4d e1 = dg * rate * t;
        v4d e2 = -dg;
        v4d wg = w * g, we1 = w * e1, we2 = w * e2, wp = w * p;
        sg += wg;
        sgg += wg * g;
        sgp += wg * p;
        se1 += we1;
        se2 += we2;
        sge1 += wg * e1;
        sge2 += wg * e2;
        s11 += we1 * e1;
        s12 += we1 * e2;
        s22 += we2 * e2;
        spe1 += wp * e1;
        spe2 += wp * e2;
    }
    s[SG] = sum4(sg);
    s[SGG] = sum4(sgg);
    s[SGP] = sum4(sgp);
    s[SE1] = sum4(se1);
    s[SE2] = sum4(se2);
    s[SGE1] = sum4(sge1);
    s[SGE2] = sum4(sge2);
    s[S11] = sum4(s11);
    s[S12] = sum4(s12);
    s[S22] = sum4(s22);
    s[SPE1] = sum4(spe1);
    s[SPE2] = sum4(spe2);
}

/* The residual of the best (A, D) for fixed (log R, O) (variable projection) and that
 * (A, D), from the sums of projection_sums (or of varpro_cost: SG, SGG, SGP). */
static inline double cost_from_sums(const double *s, const Pixel *px, double *a_out,
                                    double *d_out)
{
    double sw = px->sw, sp = px->sp, spp = px->spp;
    double sg = s[SG], sgg = s[SGG], sgp = s[SGP];
    double det = sw * sgg - sg * sg;
    if (det <= 1e-12 * (sw * sgg + 1e-300)) {
        *a_out = 0.0;
        *d_out = sp / sw;
        return py_max(spp - sp * sp / sw, 0.0);
    }
    double a = (sw * sgp - sg * sp) / det;
    double d = (sp - a * sg) / sw;
    *a_out = a;
    *d_out = d;
    return py_max(spp - a * sgp - d * sp, 0.0);
}

/* The residual of the best (A, D) for fixed (log R, O), with A: the one pass a start
 * is ranked by needs three of projection_sums' sums. */
__attribute__((target_clones("avx2", "default"))) static double
varpro_cost(const Pixel *px, const Phi *phi, double u, double off, double *a_out)
{
    double rate = exp(u);
    v4d sg = {0.0, 0.0, 0.0, 0.0}, sgg = sg, sgp = sg;
    for (int64_t j = 0; j < px->n_lanes; j += 4) {
        v4d t, p, w, g, dg;
        load4(px, j, &t, &p, &w);
        phi_eval4(phi, rate * t - off, &g, &dg);
        v4d wg = w * g;
        sg += wg;
        sgg += wg * g;
        sgp += wg * p;
    }
    double s[3] = {sum4(sg), sum4(sgg), sum4(sgp)};
    double d;
    return cost_from_sums(s, px, a_out, &d);
}

/* Gauss-Newton system of the projected problem in (log R, O) (Kaufman's variable
 * projection: the Jacobian columns A phi' R t and -A phi' projected onto the
 * complement of span{phi, 1}), as (h11, h12, h22, b1, b2); 0 when phi is constant
 * over the frames. */
static int normal_from_sums(const double *s, double a, double d, double sw, double *out)
{
    double sg = s[SG], sgg = s[SGG], se1 = s[SE1], se2 = s[SE2];
    double sge1 = s[SGE1], sge2 = s[SGE2];
    double det = sgg * sw - sg * sg;
    if (det <= 1e-12 * (sw * sgg + 1e-300))
        return 0;
    /* q_a^T M^-1 q_b with q_a = (sum g e_a, sum e_a), M = [[sgg, sg], [sg, sw]]. */
    double q11 = (sge1 * (sw * sge1 - sg * se1) + se1 * (sgg * se1 - sg * sge1)) / det;
    double q12 = (sge1 * (sw * sge2 - sg * se2) + se1 * (sgg * se2 - sg * sge2)) / det;
    double q22 = (sge2 * (sw * sge2 - sg * se2) + se2 * (sgg * se2 - sg * sge2)) / det;
    double a2 = a * a;
    out[0] = py_max(a2 * (s[S11] - q11), 0.0);
    out[1] = a2 * (s[S12] - q12);
    out[2] = py_max(a2 * (s[S22] - q22), 0.0);
    out[3] = a * (s[SPE1] - a * sge1 - d * se1);
    out[4] = a * (s[SPE2] - a * sge2 - d * se2);
    return 1;
}

/* The spatial prior's term wu (log R - ru)^2 + wo (O - ro)^2; prior = (ru, ro, wu, wo). */
static inline double prior_cost(double u, double off, const double *prior)
{
    double du = u - prior[0];
    double d_o = off - prior[1];
    return prior[2] * du * du + prior[3] * d_o * d_o;
}

typedef struct {
    int64_t max_iter;
    double rel_tol;
    double a_max;
    double good_fit;
} Settings;

typedef struct {
    double total, cost, a, d, u, off;
    const double *sums; /* projection_sums at (u, off): one of the two work rows */
} Solution;

/* Minimize the projected Eq. 6 residual plus the prior's term over (log R, O) from one
 * start. here, trial: N_SUMS work rows. */
static Solution levenberg_marquardt(const Pixel *px, const Phi *phi, double u, double off,
                                    const Settings *set, const double *prior, double *here,
                                    double *trial)
{
    double sys[5];
    double a, d;
    projection_sums(px, phi, u, off, here);
    double cost = cost_from_sums(here, px, &a, &d);
    double total = cost + prior_cost(u, off, prior);
    double lam = 1e-3;
    for (int64_t it = 0; it < set->max_iter; it++) {
        if (!normal_from_sums(here, a, d, px->sw, sys))
            break;
        /* The prior's Gauss-Newton terms: its curvature and its pull towards (ru, ro). */
        double h11 = sys[0] + prior[2];
        double h12 = sys[1];
        double h22 = sys[2] + prior[3];
        double b1 = sys[3] + prior[2] * (prior[0] - u);
        double b2 = sys[4] + prior[3] * (prior[1] - off);
        double eps = 1e-12 * py_max(h11, h22) + 1e-300;
        int accepted = 0;
        double nu = 0.0, no = 0.0, c = 0.0, na = 0.0, nd = 0.0, ct = 0.0;
        for (int tries = 0; tries < 10; tries++) {
            double m11 = h11 * (1.0 + lam) + eps;
            double m22 = h22 * (1.0 + lam) + eps;
            double det = m11 * m22 - h12 * h12;
            if (det <= 0.0) {
                lam *= 10.0;
                continue;
            }
            nu = u + (m22 * b1 - h12 * b2) / det;
            /* Beyond e^+-12 the pixel is a step (or flat) and log R only drifts. */
            nu = py_min(py_max(nu, -12.0), 12.0);
            no = off + (m11 * b2 - h12 * b1) / det;
            projection_sums(px, phi, nu, no, trial);
            c = cost_from_sums(trial, px, &na, &nd);
            ct = c + prior_cost(nu, no, prior);
            if (ct <= total && fabs(na) <= set->a_max) {
                accepted = 1;
                break;
            }
            lam *= 10.0;
        }
        if (!accepted)
            break;
        double improvement = total - ct;
        u = nu;
        off = no;
        cost = c;
        total = ct;
        a = na;
        d = nd;
        double *swap = here;
        here = trial;
        trial = swap;
        lam = py_max(lam * 0.3, 1e-12);
        if (improvement <= set->rel_tol * total + 1e-300)
            break;
    }
    Solution sol = {total, cost, a, d, u, off, here};
    return sol;
}

/* Insert a start into the sorted list of the best few. */
static void keep_best(double ssr, double u, double off, int64_t n_starts, double *best_cost,
                      double *best_u, double *best_o)
{
    if (!(ssr < best_cost[n_starts - 1]))
        return;
    int64_t k = n_starts - 1;
    while (k > 0 && best_cost[k - 1] > ssr) {
        best_cost[k] = best_cost[k - 1];
        best_u[k] = best_u[k - 1];
        best_o[k] = best_o[k - 1];
        k--;
    }
    best_cost[k] = ssr;
    best_u[k] = u;
    best_o[k] = off;
}

/* The starts shared by all pixels: the candidate grid and its screen. */
typedef struct {
    const double *logr, *off, *g; /* (C,), (C,), (C, F) */
    int64_t n_cand;
    const int64_t *top_idx; /* (P, K): the screened candidates of fully observed pixels */
    const double *top_ssr;
    int64_t k_top;
    const double *init_logr, *init_o; /* (P, I): warm starts */
    int64_t n_init;
    const double *prior; /* (P, 4) */
} Starts;

static void solve_pixel(int64_t i, const Pixel *px, const Phi *phi, const Starts *st,
                        const Settings *set, int64_t n_starts, double *o, double *best_cost,
                        double *best_u, double *best_o, double *here, double *trial)
{
    const int64_t n_frames = px->n_frames;
    const float *w = px->w;
    const double *p = px->p;
    const double *prior = st->prior + 4 * i;
    const double *init_u = st->init_logr + st->n_init * i;
    const double *init_o = st->init_o + st->n_init * i;
    Pixel pix = *px;
    double sw = 0.0, sp = 0.0, spp = 0.0;
    int64_t n = 0;
    for (int64_t j = 0; j < n_frames; j++) {
        if (w[j] > 0.0f) {
            sw += w[j];
            sp += w[j] * p[j];
            spp += w[j] * p[j] * p[j];
            n++;
        }
    }
    pix.sw = sw;
    pix.sp = sp;
    pix.spp = spp;
    for (int64_t j = 0; j < n_frames; j++) {
        px->lanes[px->n_lanes + j] = w[j] > 0.0f ? p[j] : 0.0; /* 0 x NaN would be NaN */
        px->lanes[2 * px->n_lanes + j] = w[j];
    }
    o[OUT_NOBS] = (double)n;
    o[OUT_VAR_LOGR] = INFINITY;
    o[OUT_VAR_O] = INFINITY;
    o[OUT_LOGR] = 0.0;
    o[OUT_O] = 0.0;
    o[OUT_A] = 0.0;
    if (n == 0) {
        o[OUT_D] = 0.0;
        o[OUT_COST] = 0.0;
        o[OUT_COST_CONST] = 0.0;
        return;
    }
    int full = n == n_frames && sw == (double)n_frames;
    double mean = sp / sw;
    double cost_const = py_max(spp - sp * mean, 0.0);
    o[OUT_COST_CONST] = cost_const;
    o[OUT_D] = mean;
    o[OUT_COST] = cost_const;
    for (int64_t k = 0; k < n_starts; k++)
        best_cost[k] = INFINITY;
    if (full) {
        /* Fully observed pixels were screened for all pixels at once (staf_eq6_screen). */
        const int64_t *top_idx = st->top_idx + st->k_top * i;
        const double *top_ssr = st->top_ssr + st->k_top * i;
        for (int64_t k = 0; k < st->k_top; k++) {
            int64_t c = top_idx[k];
            if (c >= 0)
                keep_best(top_ssr[k] + prior_cost(st->logr[c], st->off[c], prior), st->logr[c],
                          st->off[c], n_starts, best_cost, best_u, best_o);
        }
    } else {
        /* Variable projection over the candidate grid with this pixel's weights. */
        for (int64_t c = 0; c < st->n_cand; c++) {
            const double *gc = st->g + c * n_frames;
            double sg = 0.0, sgg = 0.0, sgp = 0.0;
            for (int64_t j = 0; j < n_frames; j++) {
                double g = gc[j];
                sg += w[j] * g;
                sgg += w[j] * g * g;
                sgp += w[j] * g * p[j];
            }
            double det = sw * sgg - sg * sg;
            if (det <= 1e-12 * (sw * sgg + 1e-300))
                continue;
            double a = (sw * sgp - sg * sp) / det;
            if (fabs(a) <= set->a_max)
                keep_best(spp - a * sgp - (sp - a * sg) / sw * sp
                              + prior_cost(st->logr[c], st->off[c], prior),
                          st->logr[c], st->off[c], n_starts, best_cost, best_u, best_o);
        }
    }
    /* Warm starts (a previous stage, the neighbours' solution), ranked with the prior. */
    for (int64_t s = 0; s < st->n_init; s++) {
        double a;
        double ssr = varpro_cost(&pix, phi, init_u[s], init_o[s], &a);
        if (fabs(a) <= set->a_max)
            keep_best(ssr + prior_cost(init_u[s], init_o[s], prior), init_u[s], init_o[s],
                      n_starts, best_cost, best_u, best_o);
    }
    if (n < 2)
        return;
    /* Levenberg-Marquardt from each start; the lowest residual (with the prior) wins. Its
     * sums are kept: the covariance below needs them, and the next start's run reuses
     * the work rows. */
    double final = INFINITY;
    double best_sums[N_SUMS];
    for (int64_t k = 0; k < n_starts; k++) {
        if (!(best_cost[k] < INFINITY))
            break;
        Solution sol = levenberg_marquardt(&pix, phi, best_u[k], best_o[k], set, prior, here,
                                           trial);
        if (sol.total < final) {
            final = sol.total;
            o[OUT_A] = sol.a;
            o[OUT_D] = sol.d;
            o[OUT_LOGR] = sol.u;
            o[OUT_O] = sol.off;
            o[OUT_COST] = sol.cost;
            memcpy(best_sums, sol.sums, sizeof best_sums);
        }
        if (final <= set->good_fit * (double)n)
            break; /* consistent with the noise: no other start can do much better */
    }
    if (!(final < INFINITY))
        return;
    /* Covariance of (log R, O) with A, D profiled out: the inverse reduced Hessian. */
    double sys[5];
    if (normal_from_sums(best_sums, o[OUT_A], o[OUT_D], sw, sys)) {
        double h11 = sys[0], h12 = sys[1], h22 = sys[2];
        double det = h11 * h22 - h12 * h12;
        if (det > 1e-12 * (h11 * h22 + 1e-300)) {
            o[OUT_VAR_LOGR] = h22 / det;
            o[OUT_VAR_O] = h11 / det;
        }
    }
}

/* Eq. 6 for the pixels this thread claims of [0, n_pix) (claim): out (P, N_OUT). Returns 0,
 * or -1 when out of memory. */
int staf_eq6_solve(int64_t *next, int64_t n_pix, int64_t chunk, const double *t,
                   int64_t n_frames, const double *values, const float *weights, const double *samples,
                   int64_t n_samples, double j0, double step, const double *cand_logr,
                   const double *cand_o, const double *cand_g, int64_t n_cand,
                   const int64_t *top_idx, const double *top_ssr, int64_t k_top,
                   const double *init_logr, const double *init_o, int64_t n_init,
                   const double *prior, int64_t n_starts, int64_t max_iter, double rel_tol,
                   double a_max, double good_fit, double *out)
{
    int64_t n_lanes = (n_frames + 3) / 4 * 4;
    double *work = calloc((size_t)(3 * n_starts + 2 * N_SUMS + 3 * n_lanes + 2 * n_samples),
                          sizeof(double));
    if (!work)
        return -1;
    double *lanes = work + 3 * n_starts + 2 * N_SUMS;
    memcpy(lanes, t, sizeof(double) * (size_t)n_frames);
    double *best_cost = work, *best_u = work + n_starts, *best_o = work + 2 * n_starts;
    double *here = work + 3 * n_starts, *trial = here + N_SUMS;
    double *segments = lanes + 3 * n_lanes;
    Phi phi = {samples, j0, 1.0 / step, n_samples - 1, segments};
    phi_segments(&phi, segments);
    Starts st = {cand_logr, cand_o, cand_g, n_cand, top_idx, top_ssr, k_top,
                 init_logr, init_o, n_init, prior};
    Settings set = {max_iter, rel_tol, a_max, good_fit};
    int64_t end;
    for (int64_t first; (first = claim(next, n_pix, chunk, &end)) < n_pix;)
        for (int64_t i = first; i < end; i++) {
            Pixel px = {t, values + n_frames * i, weights + n_frames * i, n_frames,
                        0.0, 0.0, 0.0, lanes, n_lanes};
            solve_pixel(i, &px, &phi, &st, &set, n_starts, out + N_OUT * i, best_cost,
                        best_u, best_o, here, trial);
        }
    free(work);
    return 0;
}

/* Candidates per block of the projections: two SIMD vectors of each of four pixels'
 * projections stay in registers over all the frames. */
enum { BLOCK = 8, PIXELS = 4 };

/* The projections p . u_c of four pixels' centred values (p: PIXELS rows of n_frames) on
 * every candidate c, into proj (PIXELS rows of n_pad): blocks (n_pad / BLOCK, F, BLOCK)
 * holds the unit candidate curves block by block, each block's frames in a row, padded
 * with zeros to a multiple of BLOCK candidates. Each candidate's sum runs in frame order,
 * in its SIMD lane. */
static inline __attribute__((always_inline)) void
project_four(const double *restrict p, const double *restrict blocks, int64_t n_frames,
             int64_t n_pad, double *restrict proj)
{
    const double *restrict p0 = p, *restrict p1 = p + n_frames;
    const double *restrict p2 = p1 + n_frames, *restrict p3 = p2 + n_frames;
    const double *restrict u = blocks;
    for (int64_t c = 0; c < n_pad; c += BLOCK) {
        const v4d zero = {0.0, 0.0, 0.0, 0.0};
        v4d a0 = zero, a1 = zero, b0 = zero, b1 = zero;
        v4d c0 = zero, c1 = zero, d0 = zero, d1 = zero;
        for (int64_t j = 0; j < n_frames; j++, u += BLOCK) {
            v4d lo, hi;
            memcpy(&lo, u, sizeof lo);
            memcpy(&hi, u + 4, sizeof hi);
            a0 += p0[j] * lo;
            a1 += p0[j] * hi;
            b0 += p1[j] * lo;
            b1 += p1[j] * hi;
            c0 += p2[j] * lo;
            c1 += p2[j] * hi;
            d0 += p3[j] * lo;
            d1 += p3[j] * hi;
        }
        memcpy(proj + c, &a0, sizeof a0);
        memcpy(proj + c + 4, &a1, sizeof a1);
        memcpy(proj + n_pad + c, &b0, sizeof b0);
        memcpy(proj + n_pad + c + 4, &b1, sizeof b1);
        memcpy(proj + 2 * n_pad + c, &c0, sizeof c0);
        memcpy(proj + 2 * n_pad + c + 4, &c1, sizeof c1);
        memcpy(proj + 3 * n_pad + c, &d0, sizeof d0);
        memcpy(proj + 3 * n_pad + c + 4, &d1, sizeof d1);
    }
}

/* A pixel's frames p minus their mean into out (F,), and their sum of squares. */
static inline __attribute__((always_inline)) double centred(const double *p, int64_t n_frames,
                                                            double *out)
{
    double mean = 0.0;
    for (int64_t j = 0; j < n_frames; j++)
        mean += p[j];
    mean /= (double)n_frames;
    double sum = 0.0;
    for (int64_t j = 0; j < n_frames; j++) {
        out[j] = p[j] - mean;
        sum += out[j] * out[j];
    }
    return sum;
}

/* Candidate c into the sorted best few when its projection^2 beats the last of them and
 * |projection| <= amp_limit (NaN gets in, as in the loop this replaced). */
static inline __attribute__((always_inline)) void
consider(const double *proj, const double *amp_limit, int64_t c, int64_t k_best, int64_t *idx,
         double *gains)
{
    double v = proj[c];
    double gain = v * v;
    if (gain <= gains[k_best - 1] || fabs(v) > amp_limit[c])
        return;
    int64_t k = k_best - 1;
    while (k > 0 && gains[k - 1] < gain) {
        gains[k] = gains[k - 1];
        idx[k] = idx[k - 1];
        k--;
    }
    gains[k] = gain;
    idx[k] = c;
}

/* The k_best candidates of largest projection^2 with |projection| <= amp_limit, as
 * residuals total - projection^2 (idx -1 and residual inf where fewer qualify). Four
 * candidates at a time are tested against the last of the best few, and only where
 * one may get in are they considered one by one, in order (the last of the best only
 * rises, so the others would not have got in either). */
static inline __attribute__((always_inline)) void
pick_best(const double *proj, int64_t n_cand, const double *amp_limit, double total,
          int64_t k_best, int64_t *idx, double *gains)
{
    for (int64_t k = 0; k < k_best; k++) {
        gains[k] = -1.0;
        idx[k] = -1;
    }
    const v4l magnitude = {INT64_MAX, INT64_MAX, INT64_MAX, INT64_MAX};
    int64_t c = 0;
    for (; c + 4 <= n_cand; c += 4) {
        v4d v, limit;
        memcpy(&v, proj + c, sizeof v);
        memcpy(&limit, amp_limit + c, sizeof limit);
        v4l out = (v * v <= gains[k_best - 1]) | ((v4d)((v4l)v & magnitude) > limit);
        v4l all = out & __builtin_shufflevector(out, out, 2, 3, 0, 1);
        if ((all & __builtin_shufflevector(all, all, 1, 0, 3, 2))[0])
            continue;
        for (int64_t l = 0; l < 4; l++)
            consider(proj, amp_limit, c + l, k_best, idx, gains);
    }
    for (; c < n_cand; c++)
        consider(proj, amp_limit, c, k_best, idx, gains);
    for (int64_t k = 0; k < k_best; k++)
        gains[k] = idx[k] >= 0 ? py_max(total - gains[k], 0.0) : INFINITY;
}

/* Per pixel this thread claims of [0, n_pix) (claim), the k_best candidates of largest projection^2 with
 * |projection| <= amp_limit, as residuals (eq6.screen_candidates): the candidates are
 * centred, so p . u_c = (p - mean p) . u_c, and the centred values keep the small
 * projections' digits. values (P, F), unit_t (F, C): the unit candidate curves.
 * Compiled for AVX2 too (picked at load time where the CPU has it). Returns 0, or -1
 * when out of memory. */
__attribute__((target_clones("avx2", "default"))) int
staf_eq6_screen(int64_t *next, int64_t n_pix, int64_t chunk, const double *values,
                int64_t n_frames, const double *unit_t, int64_t n_cand, const double *amp_limit,
                int64_t k_best, int64_t *top_idx, double *top_ssr)
{
    int64_t n_pad = (n_cand + BLOCK - 1) / BLOCK * BLOCK;
    double *work = calloc((size_t)((n_frames + PIXELS) * (n_pad > 0 ? n_pad : 1)
                                   + PIXELS * n_frames), sizeof(double));
    if (!work)
        return -1;
    double *blocks = work, *proj = blocks + n_frames * n_pad;
    double *centred_p = proj + PIXELS * n_pad;
    for (int64_t j = 0; j < n_frames; j++)
        for (int64_t c = 0; c < n_cand; c++)
            blocks[(c / BLOCK * n_frames + j) * BLOCK + c % BLOCK] = unit_t[n_cand * j + c];
    int64_t end;
    for (int64_t first; (first = claim(next, n_pix, chunk, &end)) < n_pix;)
        for (int64_t i = first; i < end; i += PIXELS) {
            /* A chunk's last pixels short of four are projected as copies of its last. */
            double total[PIXELS];
            for (int64_t l = 0; l < PIXELS; l++) {
                int64_t il = i + l < end ? i + l : end - 1;
                total[l] = centred(values + n_frames * il, n_frames, centred_p + n_frames * l);
            }
            project_four(centred_p, blocks, n_frames, n_pad, proj);
            for (int64_t l = 0; l < PIXELS && i + l < end; l++)
                pick_best(proj + n_pad * l, n_cand, amp_limit, total[l], k_best,
                          top_idx + k_best * (i + l), top_ssr + k_best * (i + l));
        }
    free(work);
    return 0;
}

/* One parameter of a STAF model at global time t, A phi(R t - O) + D, not clamped, for
 * the pixels this thread claims of [0, n_pix) (claim), in the operations of
 * StafModel.evaluate and PhiCurve.__call__ (pipeline/core/staf.py, phi.py), so the
 * value is theirs bit for bit: the effective time in float32, the curve's clamped
 * linear interpolant and A phi + D in double. The factors are float32 rows of `stride`
 * values, the parameter's first: pixel i's at [i * stride]; out (P,) double. NumPy's
 * passes over the maps were most of a 4096^2 MIP fit's time outside the solves. */
int staf_evaluate(int64_t *next, int64_t n_pix, int64_t chunk, const float *A, const float *D,
                  const float *R, const float *O, int64_t stride, float t,
                  const double *samples, int64_t n_samples, double j0, double step,
                  double *out)
{
    const double last = (double)(n_samples - 1);
    int64_t end;
    for (int64_t first; (first = claim(next, n_pix, chunk, &end)) < n_pix;)
        for (int64_t i = first; i < end; i++) {
            const int64_t at = i * stride;
            const float effective = R[at] * t - O[at];
            double x = ((double)effective - j0) / step;
            if (isnan(x)) {
                out[i] = NAN;
                continue;
            }
            x = py_min(py_max(x, 0.0), last); /* np.clip */
            int64_t k = (int64_t)x;
            if (k > n_samples - 2)
                k = n_samples - 2;
            const double frac = x - (double)k;
            out[i] = (double)A[at] * (samples[k] + frac * (samples[k + 1] - samples[k]))
                     + (double)D[at];
        }
    return 0;
}
