/* ddnd_control.c: obstacle map, behaviour arbitration and the flying law in fixed point. See ddnd_control.h. */
#include "ddnd_control.h"

#include <stddef.h>

#include "ddnd_arith.h"

#define DDND_ONE_Q30 ((int64_t)1 << 30)
#define DDND_LN2_Q30 ((int64_t)744261118) /* round(ln 2 * 2^30) */

#if defined(__GNUC__)
__attribute__((noinline))   /* one copy for the arbitration's two calls a bin (L2 holds the code) */
#endif
int32_t ddnd_exp_neg_q30(int64_t x_q16)
{
    /* x = k ln2 + r with r in [0, ln2): exp(-x) = 2^-k exp(-r). exp(-r) by its Taylor series
     * to degree 8 in Horner form, t_n = 1 - r t_{n+1} / n: each |t| <= 1, so r * t < 2^60
     * fits int64; the remainder term r^9 / 9! < 1.1e-7 for r < ln2. */
    int64_t x_q30, k, r, t;
    int n;
    if (x_q16 <= 0) {
        return (int32_t)DDND_ONE_Q30;
    }
    if (x_q16 >= ((int64_t)32 << 16)) {
        return 0; /* exp(-32) * 2^30 < 1e-4: rounds to 0 */
    }
    x_q30 = x_q16 << 14;
    k = x_q30 / DDND_LN2_Q30;
    r = x_q30 - k * DDND_LN2_Q30;
    t = DDND_ONE_Q30;
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC unroll 1   /* a loop, not 8 copies of the int64 step (L2 holds the code) */
#endif
    for (n = 8; n >= 1; --n) {
        t = DDND_ONE_Q30 - ((r * t) >> 30) / n;
    }
    return (int32_t)(k == 0 ? t : ddnd_round_shift(t, (int32_t)k));
}

/* not inlined: one copy for the map's loops (the GAP8 image's L2 holds the code) */
#if defined(__GNUC__)
__attribute__((noinline))
#endif
int32_t ddnd_depth_q16(int32_t q, const ddnd_control_params *p)
{
    /* scaled disparity sd = min_disp + (max_disp - min_disp) * scale * (q - zp), clipped to
     * [min_disp, max_disp] (the sigmoid's (0, 1)), in Q24: |q - zp| < 2^17 and
     * disp_mult < 2^31 keep the product below 2^48. sd >= 1/max_depth > 2^-24 is nonzero. */
    const int64_t level = (int64_t)q - p->zero_point;
    int64_t sd = p->min_disp_q24 + ddnd_round_shift(level * p->disp_mult, p->disp_shift - 24);
    sd = ddnd_sat(sd, p->min_disp_q24, p->max_disp_q24);
    /* depth = 1 / sd: 2^40 / sd_q24 is Q16; depth <= max_depth keeps it below 2^31 for
     * max_depth < 32768 m. */
    return (int32_t)ddnd_reciprocal(sd, 40);
}

#if defined(__GNUC__)
__attribute__((noinline))
#endif
static int32_t disp_at(const void *disp, int32_t dtype, int32_t index)
{
    if (dtype == DDND_DISP_INT16) {
        return ((const int16_t *)disp)[index];
    }
    if (dtype == DDND_DISP_UINT8) {
        return ((const uint8_t *)disp)[index];
    }
    return ((const int8_t *)disp)[index];
}

int ddnd_obstacle_check(const ddnd_control_params *p)
{
    return p->n_bins < 1 || p->n_bins > DDND_CONTROL_MAX_BINS || p->window < 1 || p->row0 < 0 ||
                   p->row0 + p->window > p->height || p->col0 < 0 ||
                   p->col0 + p->n_bins * p->window > p->width || p->disp_shift < 25 ||
                   p->disp_shift > 62
               ? -1
               : 0;
}

int ddnd_obstacle_map(const void *disp, const ddnd_control_params *p, int32_t *omap_q16)
{
    int32_t b, y, x;
    if (ddnd_obstacle_check(p) != 0) {
        return -1;
    }
    for (b = 0; b < p->n_bins; ++b) {
        /* sum of window^2 depths, each < 2^31: below 2^31 * 2^16 for windows up to 256 */
        int64_t sum = 0;
        const int64_t count = (int64_t)p->window * p->window;
        for (y = p->row0; y < p->row0 + p->window; ++y) {
            const int32_t x0 = p->col0 + b * p->window;
            for (x = x0; x < x0 + p->window; ++x) {
                sum += ddnd_depth_q16(disp_at(disp, p->dtype, y * p->width + x), p);
            }
        }
        omap_q16[b] = (int32_t)ddnd_floordiv(sum + count / 2, count);
    }
    return 0;
}

/* [n * core / n_cores, n * (core + 1) / n_cores): core's share of n items (n * n_cores < 2^31) */
static void share(int32_t n, int32_t core, int32_t n_cores, int32_t *lo, int32_t *hi)
{
    *lo = n * core / n_cores;
    *hi = n * (core + 1) / n_cores;
}

void ddnd_obstacle_levels(const ddnd_control_params *p, int32_t core, int32_t n_cores,
                          int32_t *depth_q16)
{
    const int32_t base = p->dtype == DDND_DISP_INT8 ? -128 : 0;
    int32_t lo, hi, k;
    share(DDND_CONTROL_LEVELS, core, n_cores, &lo, &hi);
    for (k = lo; k < hi; ++k) {
        depth_q16[k] = ddnd_depth_q16(base + k, p);
    }
}

void ddnd_obstacle_part(const void *disp, const ddnd_control_params *p, const int32_t *depth_q16,
                        int32_t core, int32_t n_cores, int64_t *sums)
{
    /* the band's pixels in row-major order, window rows of n_bins * window columns */
    const int32_t band_w = p->n_bins * p->window;
    const int32_t base = p->dtype == DDND_DISP_INT8 ? -128 : 0;
    int32_t lo, hi, i, y, x, b, left;
    share(p->window * band_w, core, n_cores, &lo, &hi);
    for (b = 0; b < p->n_bins; ++b) {
        sums[b] = 0;
    }
    if (lo >= hi) {
        return;
    }
    y = lo / band_w;
    x = lo - y * band_w;
    b = x / p->window;
    left = p->window - (x - b * p->window);      /* pixels of bin b left on this row */
    for (i = lo; i < hi; ++i) {
        const int32_t index = (p->row0 + y) * p->width + p->col0 + x;
        const int32_t q = disp_at(disp, p->dtype, index);
        /* each sum as in ddnd_obstacle_map: at most window^2 depths below 2^31 */
        sums[b] += depth_q16 != NULL ? depth_q16[q - base] : ddnd_depth_q16(q, p);
        ++x;
        if (--left == 0) {
            left = p->window;
            if (++b == p->n_bins) {
                b = 0;
                x = 0;
                ++y;
            }
        }
    }
}

void ddnd_obstacle_reduce(const int64_t *sums, int32_t n_cores, const ddnd_control_params *p,
                          int32_t *omap_q16)
{
    const int64_t count = (int64_t)p->window * p->window;
    int32_t b, k;
    for (b = 0; b < p->n_bins; ++b) {
        int64_t sum = 0;
        for (k = 0; k < n_cores; ++k) {
            sum += sums[k * p->n_bins + b];
        }
        omap_q16[b] = (int32_t)ddnd_floordiv(sum + count / 2, count);
    }
}

int32_t ddnd_arbitrate(const int32_t *omap_q16, const ddnd_control_params *p)
{
    int64_t sum_q16 = 0;
    int32_t b;
    for (b = 0; b < p->n_bins; ++b) {
        /* |dphi| < 2 pi (< 2^19 in Q16); dphi^2 < 2^38; times 1/(2 sigma^2) < 2^31 (Q16)
         * after the >> 16 stays below 2^53. c_avoid * d < 2^31 * 2^31 fits int64. */
        const int64_t dphi = (int64_t)p->phi_q16 - p->psi_q16[b];
        const int64_t gauss_arg = (((dphi * dphi) >> 16) * p->inv_two_sigma2_q16) >> 16;
        const int64_t depth_arg = ((int64_t)p->c_avoid_q16 * omap_q16[b]) >> 16;
        const int64_t e_depth = ddnd_exp_neg_q30(depth_arg);
        const int64_t e_gauss = ddnd_exp_neg_q30(gauss_arg);
        /* dphi (Q16, < 2^19) * e (Q30, <= 2^30) < 2^49; >> 30 leaves Q16 */
        sum_q16 += ddnd_round_shift(ddnd_round_shift(dphi * e_depth, 30) * e_gauss, 30);
    }
    /* lambda (Q16) * sum (Q16, |sum| < 64 bins * 2^19): < 2^56 */
    return (int32_t)ddnd_sat(ddnd_round_shift((int64_t)p->lambda_q16 * sum_q16, 16),
                             INT32_MIN, INT32_MAX);
}

/* Rounded quotient of num / den for den > 0 (not inlined: one copy of the int64 division). */
#if defined(__GNUC__)
__attribute__((noinline))
#endif
static int64_t div_round(int64_t num, int64_t den)
{
    return ddnd_floordiv(num + den / 2, den);
}

/* clip((num_q16 << 16) / den_q16, 0, 1) in Q16 (den > 0): the speed ramp and tie weight.
 * |num| < 2^32 (two Q16 depths below 2^31 apart) so num << 16 < 2^48 fits int64. */
static int64_t ramp_q16(int64_t num_q16, int64_t den_q16)
{
    return ddnd_sat(div_round(num_q16 * 65536, den_q16), 0, 65536);
}

void ddnd_control_command(const int32_t *omap_q16, const ddnd_control_params *p,
                          ddnd_control_state *s, int32_t *phi_dot_q16, int32_t *speed_q16,
                          int32_t *d_near_q16)
{
    int64_t raw = ddnd_arbitrate(omap_q16, p);
    int64_t d_near = INT32_MAX;
    int64_t speed = 65536;
    int32_t b, side = 0;
    for (b = p->center_lo; b < p->center_hi; ++b) {
        d_near = omap_q16[b] < d_near ? omap_q16[b] : d_near;
    }
    if (p->options & DDND_CONTROL_TIE) {
        /* L, R: sums of at most 32 Q16 depths each < 2^31: below 2^36. sharpness (Q16, <= 2^22)
         * times L - R < 2^58 fits int64; divided by L + R (Q16) that leaves s in Q16. */
        const int32_t half = p->n_bins / 2;
        int64_t left = 0, right = 0, side, w, gap;
        for (b = 0; b < half; ++b) {
            left += omap_q16[b];
            right += omap_q16[p->n_bins - 1 - b];
        }
        side = left == right ? 65536
                             : ddnd_sat(div_round((int64_t)p->tie_sharpness_q16 * (left - right),
                                                  left + right), -65536, 65536);
        w = ramp_q16((int64_t)p->tie_depth_q16 - d_near, (int64_t)p->tie_depth_q16 - p->stop_depth_q16);
        gap = (int64_t)p->tie_rate_q16 - (raw < 0 ? -raw : raw);
        if (gap > 0) {
            /* side * w <= 2^32 (Q32) -> Q16; times gap (< 2^20 for tie_rate <= 10) < 2^37 */
            raw += ddnd_round_shift(ddnd_round_shift(side * w, 16) * gap, 16);
        }
    }
    if (p->options & DDND_CONTROL_COMMIT) {
        /* stop-and-turn on a latched side: latch at d_near <= stop, release at d_near >= release */
        if (s->turn_side != 0) {
            side = d_near >= p->release_depth_q16 ? 0 : (s->turn_side > 0 ? 1 : -1);
        } else if (d_near <= p->stop_depth_q16) {
            side = raw >= 0 ? 1 : -1;
        }
        if (side != 0) {
            raw = (int64_t)side * p->tie_rate_q16;
        }
    }
    if (p->options & DDND_CONTROL_LOWPASS) {
        /* |raw - prev| < 2^32, times alpha <= 2^16: below 2^48 */
        raw = s->phi_dot_q16 + ddnd_round_shift(((int64_t)raw - s->phi_dot_q16) * p->alpha_q16, 16);
    }
    raw = ddnd_sat(raw, INT32_MIN, INT32_MAX);
    if (p->options & DDND_CONTROL_SPEED) {
        speed = ramp_q16(d_near - p->stop_depth_q16, (int64_t)p->slow_depth_q16 - p->stop_depth_q16);
    }
    if (side != 0) {
        speed = 0;
    }
    s->phi_dot_q16 = (int32_t)raw;
    s->turn_side = side;
    *phi_dot_q16 = (int32_t)raw;
    if (speed_q16 != NULL) {
        *speed_q16 = (int32_t)speed;
    }
    if (d_near_q16 != NULL) {
        *d_near_q16 = (int32_t)d_near;
    }
}

static int law_params_valid(const ddnd_control_params *p)
{
    return p->center_lo >= 0 && p->center_lo < p->center_hi && p->center_hi <= p->n_bins &&
           p->stop_depth_q16 > 0 && p->slow_depth_q16 > p->stop_depth_q16 &&
           p->tie_depth_q16 > p->stop_depth_q16 && p->tie_rate_q16 >= 0 &&
           p->tie_rate_q16 <= (10 << 16) && p->tie_sharpness_q16 >= 0 &&
           p->tie_sharpness_q16 <= (64 << 16) && p->alpha_q16 > 0 && p->alpha_q16 <= 65536 &&
           (!(p->options & DDND_CONTROL_COMMIT) || p->release_depth_q16 > p->stop_depth_q16);
}

int ddnd_control_run(const void *disp, const ddnd_control_params *p, ddnd_control_state *s,
                     int32_t *omap_q16, int32_t *phi_dot_q16, int32_t *speed_q16)
{
    int32_t local[DDND_CONTROL_MAX_BINS];
    int32_t *omap = omap_q16 != NULL ? omap_q16 : local;
    if (!law_params_valid(p) || ddnd_obstacle_map(disp, p, omap) != 0) {
        return -1;
    }
    ddnd_control_command(omap, p, s, phi_dot_q16, speed_q16, NULL);
    return 0;
}

static ddnd_control_state g_control_state;

int ddnd_control_step_map(const int32_t *omap_q16, const ddnd_control_params *p,
                          int32_t *phi_dot_q16, int32_t *speed_q16)
{
    if (!law_params_valid(p)) {
        return -1;
    }
    ddnd_control_command(omap_q16, p, &g_control_state, phi_dot_q16, speed_q16, NULL);
    return 0;
}

int ddnd_control_step(const void *disp, const ddnd_control_params *p, int32_t *omap_q16,
                      int32_t *phi_dot_q16, int32_t *speed_q16)
{
    return ddnd_control_run(disp, p, &g_control_state, omap_q16, phi_dot_q16, speed_q16);
}

void ddnd_control_reset(void)
{
    g_control_state.phi_dot_q16 = 0;
    g_control_state.turn_side = 0;
}
