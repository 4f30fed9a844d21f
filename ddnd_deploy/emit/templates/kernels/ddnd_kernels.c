/* ddnd_kernels.c: the integer kernels; see ddnd_kernels.h and intops/kernels.py.
 *
 * Overflow arguments assume 8-bit activations (|x - zp| <= 255 < 2^8) and int8 weights
 * (|w| <= 127); int16 activations widen each bound by 2^8, still inside int64 wherever an
 * int64 accumulator is used. Accumulators are int64 throughout, so a bound below 2^32 is
 * what ddnd_mul_q31 needs (ddnd_arith.h).
 *
 * Each kernel is one body (static, always inlined) that takes the element types as
 * arguments; the generic entry point passes them through, a typed entry point (_s8_y8, ...)
 * passes constants, so that ld and st fold into plain loads and stores there. A body computes
 * core's share of the output (ddnd_share) and walks it with running indices.
 *
 * The gap8 rounding takes int32 accumulators (the lowering refuses, in gap8, a node whose bound
 * reaches 2^31; ddnd_arith.h); the *_gap8 kernels at the end of the file are the gap8 forms of
 * the ops whose ort form emulates float32.
 */
#include "ddnd_kernels.h"

#include <stddef.h>
#include <string.h>

#include "ddnd_arith.h"
#include "ddnd_dot.h"
#include "ddnd_port.h"

#if defined(__GNUC__)
#define DDND_BODY static inline __attribute__((always_inline))
#else
#define DDND_BODY static inline
#endif

/* Element i of a tensor of the given type. */
DDND_BODY int32_t ld(const void *p, int32_t dtype, int64_t i)
{
    switch (dtype) {
    case DDND_UINT8: return ((const uint8_t *)p)[i];
    case DDND_INT16: return ((const int16_t *)p)[i];
    case DDND_INT32: return ((const int32_t *)p)[i];
    default: return ((const int8_t *)p)[i];
    }
}

DDND_BODY void st(void *p, int32_t dtype, int64_t i, int64_t v)
{
    switch (dtype) {
    case DDND_UINT8: ((uint8_t *)p)[i] = (uint8_t)v; break;
    case DDND_INT16: ((int16_t *)p)[i] = (int16_t)v; break;
    case DDND_INT32: ((int32_t *)p)[i] = (int32_t)v; break;
    default: ((int8_t *)p)[i] = (int8_t)v; break;
    }
}

DDND_BODY int32_t dtype_bytes(int32_t dtype)
{
    return dtype == DDND_INT32 ? 4 : (dtype == DDND_INT16 ? 2 : 1);
}

/* A running position in a row-major 4-D index space dims, with the flat index of a second
 * operand read with strides (0 on broadcast axes): pos_at seeks, pos_next steps by one. */
typedef struct {
    int32_t d[4];
    int32_t si;
} ddnd_pos_t;

static void pos_at(ddnd_pos_t *p, int32_t i, const int32_t dims[4], const int32_t strides[4])
{
    int32_t k;
    p->si = 0;
    for (k = 3; k >= 0; --k) {
        p->d[k] = i % dims[k];
        i /= dims[k];
        p->si += p->d[k] * strides[k];
    }
}

DDND_BODY void pos_next(ddnd_pos_t *p, const int32_t dims[4], const int32_t strides[4])
{
    int32_t k = 3;
    p->si += strides[3];
    while (++p->d[k] == dims[k] && k > 0) {
        p->si -= dims[k] * strides[k];
        p->d[k] = 0;
        --k;
        p->si += strides[k];
    }
}

/* Whether strides are dims' own row-major strides (the second operand is not broadcast). */
static int32_t is_dense(const int32_t dims[4], const int32_t strides[4])
{
    return strides[3] == 1 && strides[2] == dims[3] && strides[1] == dims[2] * dims[3]
           && strides[0] == dims[1] * dims[2] * dims[3];
}

/* Core's share [*begin, *end) of an element-wise binary op's output (dims), with b's running
 * position at *begin; returns whether b is dense (its index is then the output's). */
static int32_t bcast_share(const int32_t dims[4], const int32_t b_strides[4], int32_t core,
                           int32_t n_cores, ddnd_pos_t *pos, int32_t *begin, int32_t *end)
{
    ddnd_share(dims[0] * dims[1] * dims[2] * dims[3], 4, core, n_cores, begin, end);
    pos_at(pos, *begin, dims, b_strides);
    return is_dense(dims, b_strides);
}

/* ---- convolutions and matmuls (the generic types; ddnd_kernels_fast.h has the hot ones) --- */

void ddnd_conv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                 const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                 int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w,
                 int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, int32_t groups,
                 int32_t qmin, int32_t qmax,
                 int32_t x_dtype, int32_t cin, int32_t h, int32_t w, int32_t cout, int32_t kh,
                 int32_t kw, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* Overflow: each product |(x - x_zp) w| <= 255 * 127 < 2^15; K = cin/g kh kw terms give
     * |acc| <= K 2^15 + |bias| < 2^32 for K <= 2^16 and |bias| < 2^31. Padded taps are the
     * input zero point, i.e. they add 0, so they are skipped. Core's share: output elements. */
    const int32_t ho = (h + pad_t + pad_b - dil_h * (kh - 1) - 1) / stride_h + 1;
    const int32_t wo = (w + pad_l + pad_r - dil_w * (kw - 1) - 1) / stride_w + 1;
    const int32_t cin_g = cin / groups, cout_g = cout / groups;
    int32_t begin, end, i, co, oy, ox, ci, ky, kx;
    ddnd_share(cout * ho * wo, 1, core, n_cores, &begin, &end);
    co = begin / (ho * wo);
    oy = begin / wo - co * ho;
    ox = begin % wo;
    for (i = begin; i < end; ++i) {
        const int32_t ci0 = (co / cout_g) * cin_g;
        const int8_t *wc = weight + (int64_t)co * cin_g * kh * kw;
        int64_t acc = bias[co];
        for (ci = 0; ci < cin_g; ++ci) {
            const int64_t plane = (int64_t)(ci0 + ci) * h * w;
            const int8_t *wk = wc + (int64_t)ci * kh * kw;
            for (ky = 0; ky < kh; ++ky) {
                const int32_t iy = oy * stride_h - pad_t + ky * dil_h;
                if (iy < 0 || iy >= h) {
                    continue;
                }
                for (kx = 0; kx < kw; ++kx) {
                    const int32_t ix = ox * stride_w - pad_l + kx * dil_w;
                    if (ix >= 0 && ix < w) {
                        acc += (int64_t)(ld(x, x_dtype, plane + (int64_t)iy * w + ix) - x_zp)
                               * wk[ky * kw + kx];
                    }
                }
            }
        }
        st(y, y_dtype, i, ddnd_requantize(acc, multiplier[co], shift[co], y_zp, qmin, qmax));
        if (++ox == wo) {
            ox = 0;
            if (++oy == ho) {
                oy = 0;
                ++co;
            }
        }
    }
}

void ddnd_dwconv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                   const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                   int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w,
                   int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                   int32_t qmin, int32_t qmax,
                   int32_t x_dtype, int32_t c, int32_t h, int32_t w, int32_t kh, int32_t kw,
                   void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* Overflow: |acc| <= kh kw 2^15 + |bias| (2^18.2 for 3x3). */
    ddnd_conv2d(x, x_zp, weight, bias, multiplier, shift, y_zp, stride_h, stride_w, dil_h,
                dil_w, pad_t, pad_l, pad_b, pad_r, c, qmin, qmax, x_dtype, c, h, w, c, kh, kw,
                y, y_dtype, core, n_cores);
}

void ddnd_pointwise(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                    const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                    int32_t qmin, int32_t qmax,
                    int32_t x_dtype, int32_t cin, int32_t hw, int32_t cout, void *y,
                    int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* Overflow: |acc| <= cin 2^15 + |bias| < 2^32 for cin <= 2^16. Share: output elements. */
    int32_t begin, end, i, co, p, ci;
    ddnd_share(cout * hw, 1, core, n_cores, &begin, &end);
    co = begin / hw;
    p = begin % hw;
    for (i = begin; i < end; ++i) {
        const int8_t *wc = weight + (int64_t)co * cin;
        int64_t acc = bias[co];
        for (ci = 0; ci < cin; ++ci) {
            acc += (int64_t)(ld(x, x_dtype, (int64_t)ci * hw + p) - x_zp) * wc[ci];
        }
        st(y, y_dtype, i, ddnd_requantize(acc, multiplier[co], shift[co], y_zp, qmin, qmax));
        if (++p == hw) {
            p = 0;
            ++co;
        }
    }
}

void ddnd_matmul(const void *a, int32_t a_zp, const int8_t *weight, const int32_t *bias,
                 const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                 int32_t qmin, int32_t qmax,
                 int32_t a_dtype, int32_t rows, int32_t k, int32_t n, void *y, int32_t y_dtype,
                 int32_t core, int32_t n_cores)
{
    /* Overflow: |acc| <= k 2^15 + |bias| < 2^32 for k <= 2^16. Share: output elements. */
    int32_t begin, end, e, r, j, i;
    ddnd_share(rows * n, 1, core, n_cores, &begin, &end);
    r = begin / n;
    j = begin % n;
    for (e = begin; e < end; ++e) {
        int64_t acc = bias[j];
        for (i = 0; i < k; ++i) {
            acc += (int64_t)(ld(a, a_dtype, (int64_t)r * k + i) - a_zp) * weight[(int64_t)i * n + j];
        }
        st(y, y_dtype, e, ddnd_requantize(acc, multiplier[j], shift[j], y_zp, qmin, qmax));
        if (++j == n) {
            j = 0;
            ++r;
        }
    }
}

void ddnd_matmul_act(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                     int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                     int32_t a_dtype, int32_t b_dtype, int32_t batch, int32_t m, int32_t k,
                     int32_t n, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* Overflow: each product <= 255 * 255 < 2^16; |acc| <= k 2^16 < 2^32 for k <= 2^16.
     * Share: output elements. */
    int32_t begin, end, e, s, i, j, t;
    ddnd_share(batch * m * n, 1, core, n_cores, &begin, &end);
    s = begin / (m * n);
    i = begin / n - s * m;
    j = begin % n;
    for (e = begin; e < end; ++e) {
        const int64_t ao = (int64_t)s * m * k + (int64_t)i * k, bo = (int64_t)s * k * n + j;
        int64_t acc = 0;
        for (t = 0; t < k; ++t) {
            acc += (int64_t)(ld(a, a_dtype, ao + t) - a_zp) * (ld(b, b_dtype, bo + (int64_t)t * n) - b_zp);
        }
        st(y, y_dtype, e, ddnd_requantize(acc, multiplier, shift, y_zp, qmin, qmax));
        if (++j == n) {
            j = 0;
            if (++i == m) {
                i = 0;
                ++s;
            }
        }
    }
}

void ddnd_matmul_act_acc(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                         int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                         int32_t a_dtype, int32_t b_dtype, int32_t batch, int32_t m, int32_t k,
                         int32_t n, int32_t first, int64_t *acc, void *y, int32_t y_dtype,
                         int32_t core, int32_t n_cores)
{
    /* Share: output elements, the same for every slice (each core keeps its own accumulators). */
    int32_t begin, end, e, s, i, j, t;
    const int32_t bytes8 = a_dtype == DDND_INT8 && b_dtype == DDND_INT8;
    ddnd_share(batch * m * n, 1, core, n_cores, &begin, &end);
    s = begin / (m * n);
    i = begin / n - s * m;
    j = begin % n;
    for (e = begin; e < end; ++e) {
        const int64_t ao = (int64_t)s * m * k + (int64_t)i * k, bo = (int64_t)s * k * n + j;
        int64_t sum = first ? 0 : acc[e];
        if (bytes8) {
            const int8_t *ar = (const int8_t *)a + ao, *bc = (const int8_t *)b + bo;
            int32_t part = 0;     /* |term| < 2^16: k terms within int32 for k <= 2^15 */
            for (t = 0; t < k; ++t) {
                part += (ar[t] - a_zp) * (bc[(int64_t)t * n] - b_zp);
                if ((t & 0x3FFF) == 0x3FFF) {
                    sum += part;
                    part = 0;
                }
            }
            sum += part;
        } else {
            for (t = 0; t < k; ++t) {
                sum += (int64_t)(ld(a, a_dtype, ao + t) - a_zp) * (ld(b, b_dtype, bo + (int64_t)t * n) - b_zp);
            }
        }
        acc[e] = sum;
        st(y, y_dtype, e, ddnd_requantize(sum, multiplier, shift, y_zp, qmin, qmax));
        if (++j == n) {
            j = 0;
            if (++i == m) {
                i = 0;
                ++s;
            }
        }
    }
}

/* ---- element-wise ----------------------------------------------------------------------- */

DDND_BODY void lut_body(const void *x, const void *table, int32_t in_min, int32_t x_dtype,
                        int32_t n, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    int32_t i, begin, end;
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i < end; ++i) {
        st(y, y_dtype, i, ld(table, y_dtype, ld(x, x_dtype, i) - in_min));
    }
}

void ddnd_lut(const void *x, const void *table, int32_t in_min,
              int32_t x_dtype, int32_t n, void *y, int32_t y_dtype, int32_t core,
              int32_t n_cores)
{
    lut_body(x, table, in_min, x_dtype, n, y, y_dtype, core, n_cores);
}

void ddnd_lut_s8_y8(const int8_t *x, const int8_t *table, int32_t in_min, int32_t n, int8_t *y,
                    int32_t core, int32_t n_cores)
{
    /* The full-range table (in_min -128, as the lowering makes them) indexed from its middle,
     * four elements a step, every load before the stores (x may be y). */
    const int8_t *t = table + 128;
    int32_t i, begin, end;
    if (in_min != -128) {
        lut_body(x, table, in_min, DDND_INT8, n, y, DDND_INT8, core, n_cores);
        return;
    }
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i + 4 <= end; i += 4) {
        const int8_t v0 = t[x[i]], v1 = t[x[i + 1]], v2 = t[x[i + 2]], v3 = t[x[i + 3]];
        y[i] = v0;
        y[i + 1] = v1;
        y[i + 2] = v2;
        y[i + 3] = v3;
    }
    for (; i < end; ++i) {
        y[i] = t[x[i]];
    }
}

void ddnd_lut_u8_y8(const uint8_t *x, const int8_t *table, int32_t in_min, int32_t n, int8_t *y,
                    int32_t core, int32_t n_cores)
{
    /* A table over every uint8 value (in_min 0: the camera pixel's first table), four elements
     * a step, every load before the stores. */
    int32_t i, begin, end;
    if (in_min != 0) {
        lut_body(x, table, in_min, DDND_UINT8, n, y, DDND_INT8, core, n_cores);
        return;
    }
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i + 4 <= end; i += 4) {
        const int8_t v0 = table[x[i]], v1 = table[x[i + 1]], v2 = table[x[i + 2]], v3 = table[x[i + 3]];
        y[i] = v0;
        y[i + 1] = v1;
        y[i + 2] = v2;
        y[i + 3] = v3;
    }
    for (; i < end; ++i) {
        y[i] = table[x[i]];
    }
}

DDND_BODY void lut_steps_body(const void *x, const int16_t *thresholds, int32_t n_steps,
                              int32_t y0, int32_t x_dtype, int32_t n, void *y, int32_t y_dtype,
                              int32_t core, int32_t n_cores)
{
    /* y = y0 + (number of thresholds <= x): binary search in the sorted thresholds. */
    int32_t i, begin, end;
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i < end; ++i) {
        const int32_t v = ld(x, x_dtype, i);
        int32_t lo = 0, hi = n_steps;   /* invariant: thresholds[0..lo) <= v < thresholds[hi..) */
        while (lo < hi) {
            const int32_t mid = lo + (hi - lo) / 2;
            if (thresholds[mid] <= v) {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        st(y, y_dtype, i, y0 + lo);
    }
}

void ddnd_lut_steps(const void *x, const int16_t *thresholds, int32_t n_steps, int32_t y0,
                    int32_t x_dtype, int32_t n, void *y, int32_t y_dtype, int32_t core,
                    int32_t n_cores)
{
    lut_steps_body(x, thresholds, n_steps, y0, x_dtype, n, y, y_dtype, core, n_cores);
}

void ddnd_lut_steps_s16_y8(const int16_t *x, const int16_t *thresholds, int32_t n_steps,
                           int32_t y0, const uint8_t *first, int32_t bucket_shift, int32_t n,
                           int8_t *y, int32_t core, int32_t n_cores)
{
    /* y = y0 + (number of thresholds <= x), by buckets of 2^bucket_shift codes from
     * thresholds[0]: first[b] counts the thresholds below bucket b, the scan from it passes
     * the bucket's own; below thresholds[0] the count is 0, from thresholds[n_steps - 1] on
     * n_steps (so the scan stops before n_steps). n_steps in [1, 255]. */
    int32_t i, begin, end;
    const int32_t lo = thresholds[0], hi = thresholds[n_steps - 1];
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i < end; ++i) {
        const int32_t v = x[i];
        int32_t c;
        if (v >= hi) {
            c = n_steps;
        } else if (v < lo) {
            c = 0;
        } else {
            c = first[(v - lo) >> bucket_shift];
            while (thresholds[c] <= v) {
                ++c;
            }
        }
        y[i] = (int8_t)(y0 + c);
    }
}

void ddnd_lut_interp_s16_y16(const int16_t *x, const int32_t *knots, int32_t in_min, int32_t span,
                             int32_t shift, int32_t qmin, int32_t qmax, int32_t n, int16_t *y,
                             int32_t core, int32_t n_cores)
{
    /* Linear interpolation between knots 2^shift codes apart (intops/kernels.py lut_interp);
     * each element is read before it is written (x may be y). */
    const int32_t mask = (1 << shift) - 1, half = (1 << shift) >> 1;
    int32_t i, begin, end;
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i < end; ++i) {
        int32_t u = (int32_t)x[i] - in_min;
        u = u < 0 ? 0 : (u > span ? span : u);
        const int32_t k0 = knots[u >> shift], k1 = knots[(u >> shift) + 1];
        int32_t v = k0 + (((k1 - k0) * (u & mask) + half) >> shift);
        y[i] = (int16_t)(v < qmin ? qmin : (v > qmax ? qmax : v));
    }
}

DDND_BODY void add_body(const void *a, const void *b, int32_t a_mant, int32_t b_mant,
                        int32_t a_shift, int32_t b_shift, int64_t fixed, int32_t right,
                        int32_t qmin, int32_t qmax, int32_t b_scalar, int32_t a_dtype,
                        int32_t b_dtype, const int32_t dims[4], const int32_t b_strides[4],
                        void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* ORT's x86 QLinearAdd emulated: y = rint(fma(a, r_a, fma(b, r_b, F))) on the raw operands,
     * every value an integer multiple of 2^-right and each float32 rounding a round_sig24:
     * u = round_sig24(b b_mant 2^b_shift + fixed) (b_scalar: fixed + round_sig24(b ...)),
     * y = round_shift_even(round_sig24(a a_mant 2^a_shift + u), right).
     * Overflow: |a|, |b| <= 2^16, mantissas < 2^24, shifts <= 22: terms < 2^62; |fixed| < 2^61.
     * Core's share: output elements i, b's element bi = i (dense) or by its strides. */
    int32_t begin, end, i;
    ddnd_pos_t pos;
    const int32_t dense = bcast_share(dims, b_strides, core, n_cores, &pos, &begin, &end);
    for (i = begin; i < end; ++i) {
        const int64_t bi = dense ? i : pos.si;
        const int64_t tb = (int64_t)ld(b, b_dtype, bi) * b_mant
                           * ((int64_t)1 << b_shift);   /* no << of negatives */
        const int64_t u = b_scalar ? ddnd_round_sig24(fixed + ddnd_round_sig24(tb))
                                   : ddnd_round_sig24(tb + fixed);
        const int64_t ta = (int64_t)ld(a, a_dtype, i) * a_mant * ((int64_t)1 << a_shift);
        const int64_t v = ddnd_round_shift_even(ddnd_round_sig24(ta + u), right);
        st(y, y_dtype, i, ddnd_sat(v, qmin, qmax));
        if (!dense) {
            pos_next(&pos, dims, b_strides);
        }
    }
}

void ddnd_add(const void *a, const void *b, int32_t a_mant, int32_t b_mant, int32_t a_shift,
              int32_t b_shift, int64_t fixed, int32_t right, int32_t qmin, int32_t qmax,
              int32_t b_scalar, int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
              const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
              int32_t n_cores)
{
    add_body(a, b, a_mant, b_mant, a_shift, b_shift, fixed, right, qmin, qmax, b_scalar, a_dtype,
             b_dtype, dims, b_strides, y, y_dtype, core, n_cores);
}

void ddnd_add_s8_y8(const int8_t *a, const int8_t *b, int32_t a_mant, int32_t b_mant,
                    int32_t a_shift, int32_t b_shift, int64_t fixed, int32_t right,
                    int32_t qmin, int32_t qmax, int32_t b_scalar, const int32_t dims[4],
                    const int32_t b_strides[4], int8_t *y, int32_t core, int32_t n_cores)
{
    add_body(a, b, a_mant, b_mant, a_shift, b_shift, fixed, right, qmin, qmax, b_scalar,
             DDND_INT8, DDND_INT8, dims, b_strides, y, DDND_INT8, core, n_cores);
}

DDND_BODY void mul_body(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                        int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin,
                        int32_t qmax, int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                        const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
                        int32_t n_cores)
{
    /* Overflow: |acc| <= 255 * 255 < 2^16 (int16 x int8: < 2^24). Share: as ddnd_add. */
    int32_t begin, end, i;
    ddnd_pos_t pos;
    const int32_t dense = bcast_share(dims, b_strides, core, n_cores, &pos, &begin, &end);
    for (i = begin; i < end; ++i) {
        const int64_t bi = dense ? i : pos.si;
        const int64_t acc = (int64_t)(ld(a, a_dtype, i) - a_zp) * (ld(b, b_dtype, bi) - b_zp);
        st(y, y_dtype, i, ddnd_requantize(acc, multiplier, shift, y_zp, qmin, qmax));
        if (!dense) {
            pos_next(&pos, dims, b_strides);
        }
    }
}

void ddnd_mul(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t multiplier,
              int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
              int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
              const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
              int32_t n_cores)
{
    mul_body(a, a_zp, b, b_zp, multiplier, shift, y_zp, qmin, qmax, a_dtype, b_dtype, dims,
             b_strides, y, y_dtype, core, n_cores);
}

void ddnd_mul_s8_y8(const int8_t *a, int32_t a_zp, const int8_t *b, int32_t b_zp,
                    int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                    const int32_t dims[4], const int32_t b_strides[4], int8_t *y, int32_t core,
                    int32_t n_cores)
{
    mul_body(a, a_zp, b, b_zp, multiplier, shift, y_zp, qmin, qmax, DDND_INT8, DDND_INT8, dims,
             b_strides, y, DDND_INT8, core, n_cores);
}

void ddnd_requant(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift, int32_t y_zp,
                  int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t n, void *y,
                  int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* Overflow: |acc| <= 2^16 (int16 input). */
    int32_t i, begin, end;
    ddnd_share(n, 4, core, n_cores, &begin, &end);
    for (i = begin; i < end; ++i) {
        st(y, y_dtype, i, ddnd_requantize((int64_t)ld(x, x_dtype, i) - x_zp, multiplier, shift,
                                       y_zp, qmin, qmax));
    }
}

/* ---- data movement ----------------------------------------------------------------------- */

DDND_BODY void concat_body(const void *const *xs, const int32_t *x_zps,
                           const int32_t *multipliers, const int32_t *shifts,
                           const int32_t *copy, int32_t y_zp, int32_t qmin, int32_t qmax,
                           int32_t n_inputs, const int32_t *x_dtypes, int32_t x_dtype,
                           int32_t outer, const int32_t *inner, void *y, int32_t y_dtype,
                           int32_t core, int32_t n_cores)
{
    /* Each element is ddnd_requant of one input (|acc| <= 2^16), or a copy where copy[i].
     * Core's share: a run of output elements, walked as the segments (one outer index, one
     * input) it crosses. x_dtypes NULL: every input is of type x_dtype. */
    const int32_t yb = dtype_bytes(y_dtype);
    int32_t total = 0, i, begin, end, pos;
    for (i = 0; i < n_inputs; ++i) {
        total += inner[i];
    }
    ddnd_share(outer * total, 4, core, n_cores, &begin, &end);
    for (pos = begin; pos < end;) {
        const int32_t o = pos / total;
        int32_t off = pos - o * total, start = 0, j, stop, k;
        const void *src;
        i = 0;
        while (off >= start + inner[i]) {
            start += inner[i];
            ++i;
        }
        j = off - start;                                     /* first element of input i */
        stop = start + inner[i] - off < end - pos ? start + inner[i] - off : end - pos;
        src = xs[i];
        if (copy[i]) {
            const uint8_t *s = (const uint8_t *)src + ((int64_t)o * inner[i] + j) * yb;
            uint8_t *d = (uint8_t *)y + (int64_t)pos * yb;
            if (s != d) {
                ddnd_copy_bytes(d, s, stop * yb);
            }
        } else {
            const int32_t xd = x_dtypes != NULL ? x_dtypes[i] : x_dtype;
            const int32_t base = o * inner[i] + j;
            for (k = 0; k < stop; ++k) {
                const int64_t acc = (int64_t)ld(src, xd, base + k) - x_zps[i];
                st(y, y_dtype, (int64_t)pos + k,
                   ddnd_requantize(acc, multipliers[i], shifts[i], y_zp, qmin, qmax));
            }
        }
        pos += stop;
    }
}

void ddnd_concat(const void *const *xs, const int32_t *x_zps, const int32_t *multipliers,
                 const int32_t *shifts, const int32_t *copy, int32_t y_zp, int32_t qmin,
                 int32_t qmax, int32_t n_inputs, const int32_t *x_dtypes, int32_t outer,
                 const int32_t *inner, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    concat_body(xs, x_zps, multipliers, shifts, copy, y_zp, qmin, qmax, n_inputs, x_dtypes,
                DDND_INT8, outer, inner, y, y_dtype, core, n_cores);
}

void ddnd_concat_s8_y8(const void *const *xs, const int32_t *x_zps, const int32_t *multipliers,
                       const int32_t *shifts, const int32_t *copy, int32_t y_zp, int32_t qmin,
                       int32_t qmax, int32_t n_inputs, int32_t outer, const int32_t *inner,
                       int8_t *y, int32_t core, int32_t n_cores)
{
    concat_body(xs, x_zps, multipliers, shifts, copy, y_zp, qmin, qmax, n_inputs, NULL,
                DDND_INT8, outer, inner, y, DDND_INT8, core, n_cores);
}

/* ORT's half-pixel taps of output index o (of 2n) and their weights in 1/4:
 * in = (2o - 1) / 4 clamped to [0, n - 1]; i1 = floor(in), i2 = min(i1 + 1, n - 1);
 * w1 = 1 - frac, w2 = frac, or 1/2 and 1/2 when i1 == i2 (kernels._bilinear_taps). */
static void bilinear_taps(int32_t o, int32_t n, int32_t *i1, int32_t *i2, int32_t *w1,
                          int32_t *w2)
{
    int32_t in4 = 2 * o - 1;
    in4 = in4 < 0 ? 0 : (in4 > 4 * (n - 1) ? 4 * (n - 1) : in4);
    *i1 = in4 / 4;
    *i2 = *i1 + 1 < n ? *i1 + 1 : n - 1;
    if (*i1 == *i2) {
        *w1 = 2;
        *w2 = 2;
    } else {
        *w2 = in4 - 4 * *i1;
        *w1 = 4 - *w2;
    }
}

void ddnd_upsample2x(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                     int32_t exp, int32_t y_zp, int32_t qmin, int32_t qmax,
                     int32_t x_dtype, int32_t planes, int32_t h, int32_t w, void *y,
                     int32_t y_dtype)
{
    ddnd_upsample2x_rows(x, x_zp, in_mant, out_mant, exp, y_zp, qmin, qmax, x_dtype, planes, h,
                         w, 0, h, 0, 2 * h, 0, 2 * h, y, y_dtype);
}

void ddnd_upsample2x_rows(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                          int32_t exp, int32_t y_zp, int32_t qmin, int32_t qmax,
                          int32_t x_dtype, int32_t planes, int32_t band_h, int32_t w,
                          int32_t row0, int32_t h, int32_t oy0, int32_t oy1, int32_t y_row0,
                          int32_t y_rows, void *y, int32_t y_dtype)
{
    /* ORT's float32 DQ -> Resize -> Q emulated (kernels.upsample2x): A = round_sig24(d in_mant),
     * v = w11 A11 + w21 A21 + w12 A12 + w22 A22 in that order, each product and sum rounded
     * by round_sig24 (weights k/16), y = f32_div_rint(v, out_mant, exp) + y_zp.
     * Overflow: |d in_mant| < 2^16 2^24 = 2^40, |k A| <= 2^44, sums < 2^46.
     * x holds input rows row0 .. row0 + band_h of each plane (of h); y holds output rows
     * y_row0 .. y_row0 + y_rows of each plane, of which this call writes oy0 .. oy1. */
    int32_t p, oy, ox, y1, y2, wy1, wy2, x1, x2, wx1, wx2;
    for (p = 0; p < planes; ++p) {
        const int64_t base = (int64_t)p * band_h * w;
        const int64_t obase = (int64_t)p * y_rows * 2 * w;
        for (oy = oy0; oy < oy1; ++oy) {
            bilinear_taps(oy, h, &y1, &y2, &wy1, &wy2);
            y1 -= row0;
            y2 -= row0;
            for (ox = 0; ox < 2 * w; ++ox) {
                int64_t a11, a21, a12, a22, v;
                bilinear_taps(ox, w, &x1, &x2, &wx1, &wx2);
                a11 = ddnd_round_sig24((int64_t)(ld(x, x_dtype, base + (int64_t)y1 * w + x1) - x_zp) * in_mant);
                a21 = ddnd_round_sig24((int64_t)(ld(x, x_dtype, base + (int64_t)y1 * w + x2) - x_zp) * in_mant);
                a12 = ddnd_round_sig24((int64_t)(ld(x, x_dtype, base + (int64_t)y2 * w + x1) - x_zp) * in_mant);
                a22 = ddnd_round_sig24((int64_t)(ld(x, x_dtype, base + (int64_t)y2 * w + x2) - x_zp) * in_mant);
                v = ddnd_round_sig24(ddnd_round_sig24(wy1 * wx1 * a11) + ddnd_round_sig24(wy1 * wx2 * a21));
                v = ddnd_round_sig24(v + ddnd_round_sig24(wy2 * wx1 * a12));
                v = ddnd_round_sig24(v + ddnd_round_sig24(wy2 * wx2 * a22));
                st(y, y_dtype, obase + (int64_t)(oy - y_row0) * 2 * w + ox,
                   ddnd_sat(ddnd_f32_div_rint(v, out_mant, exp) + y_zp, qmin, qmax));
            }
        }
    }
}

void ddnd_upsample2x_table(const void *x, const int64_t *table, int32_t in_min,
                           int32_t out_mant, int32_t exp, int32_t y_zp, int32_t qmin,
                           int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h, int32_t w,
                           void *y, int32_t y_dtype)
{
    ddnd_upsample2x_table_rows(x, table, in_min, out_mant, exp, y_zp, qmin, qmax, x_dtype,
                               planes, h, w, 0, h, 0, 2 * h, 0, 2 * h, y, y_dtype);
}

void ddnd_upsample2x_table_rows(const void *x, const int64_t *table, int32_t in_min,
                                int32_t out_mant, int32_t exp, int32_t y_zp, int32_t qmin,
                                int32_t qmax, int32_t x_dtype, int32_t planes, int32_t band_h,
                                int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                int32_t y_row0, int32_t y_rows, void *y, int32_t y_dtype)
{
    /* ddnd_upsample2x_rows with A = table[x - in_min]: the float32 values (on one 2^ex grid) of
     * the elementwise ops ORT runs before the Resize in float32 (kernels.upsample2x, ``table``),
     * banded as ddnd_upsample2x_rows. The table may sit at any 4-byte boundary (an L1 buffer):
     * its entries are read by memcpy. Overflow: |A| < 2^40 (the lowering checks), |k A| <= 2^44,
     * sums < 2^46. */
    int32_t p, oy, ox, y1, y2, wy1, wy2, x1, x2, wx1, wx2;
    for (p = 0; p < planes; ++p) {
        const int64_t base = (int64_t)p * band_h * w;
        const int64_t obase = (int64_t)p * y_rows * 2 * w;
        for (oy = oy0; oy < oy1; ++oy) {
            bilinear_taps(oy, h, &y1, &y2, &wy1, &wy2);
            y1 -= row0;
            y2 -= row0;
            for (ox = 0; ox < 2 * w; ++ox) {
                int64_t a11, a21, a12, a22, v;
                bilinear_taps(ox, w, &x1, &x2, &wx1, &wx2);
                memcpy(&a11, table + (ld(x, x_dtype, base + (int64_t)y1 * w + x1) - in_min), sizeof a11);
                memcpy(&a21, table + (ld(x, x_dtype, base + (int64_t)y1 * w + x2) - in_min), sizeof a21);
                memcpy(&a12, table + (ld(x, x_dtype, base + (int64_t)y2 * w + x1) - in_min), sizeof a12);
                memcpy(&a22, table + (ld(x, x_dtype, base + (int64_t)y2 * w + x2) - in_min), sizeof a22);
                v = ddnd_round_sig24(ddnd_round_sig24(wy1 * wx1 * a11) + ddnd_round_sig24(wy1 * wx2 * a21));
                v = ddnd_round_sig24(v + ddnd_round_sig24(wy2 * wx1 * a12));
                v = ddnd_round_sig24(v + ddnd_round_sig24(wy2 * wx2 * a22));
                st(y, y_dtype, obase + (int64_t)(oy - y_row0) * 2 * w + ox,
                   ddnd_sat(ddnd_f32_div_rint(v, out_mant, exp) + y_zp, qmin, qmax));
            }
        }
    }
}

/* i reflected into 0 .. n - 1 (one reflection, as ONNX's reflect pad of at most n - 1). */
DDND_BODY int32_t reflect(int32_t i, int32_t n)
{
    i = i < 0 ? -i : i;
    return i >= n ? 2 * n - 2 - i : i;
}

DDND_BODY void pad_reflect_body(const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                                int32_t pad_r, int32_t dtype, int32_t planes, int32_t h,
                                int32_t w, void *y, int32_t core, int32_t n_cores)
{
    /* Core's share: a run of output elements, walked row by row: the reflected left and right
     * parts element by element, the middle copied from the input row. */
    const int32_t ho = h + pad_t + pad_b, wo = w + pad_l + pad_r, eb = dtype_bytes(dtype);
    int32_t begin, end, pos, row, p, oy, x0;
    ddnd_share(planes * ho * wo, 4, core, n_cores, &begin, &end);
    row = begin / wo;
    x0 = begin - row * wo;
    p = row / ho;
    oy = row - p * ho;
    for (pos = begin; pos < end; pos += wo - x0, x0 = 0, ++row) {
        const int32_t x1 = end - pos < wo - x0 ? x0 + (end - pos) : wo;
        const int64_t src = ((int64_t)p * h + reflect(oy - pad_t, h)) * w - pad_l;
        const int64_t dst = (int64_t)row * wo;
        const int32_t m0 = x0 > pad_l ? x0 : pad_l, m1 = x1 < pad_l + w ? x1 : pad_l + w;
        int32_t ox;
        for (ox = x0; ox < x1 && ox < pad_l; ++ox) {
            st(y, dtype, dst + ox, ld(x, dtype, src + pad_l + reflect(ox - pad_l, w)));
        }
        if (m1 > m0) {
            ddnd_copy_bytes((uint8_t *)y + (dst + m0) * eb, (const uint8_t *)x + (src + m0) * eb,
                       (m1 - m0) * eb);
        }
        for (ox = x0 > pad_l + w ? x0 : pad_l + w; ox < x1; ++ox) {
            st(y, dtype, dst + ox, ld(x, dtype, src + pad_l + reflect(ox - pad_l, w)));
        }
        if (++oy == ho) {
            oy = 0;
            ++p;
        }
    }
}

void ddnd_pad_reflect(const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                      int32_t pad_r, int32_t dtype, int32_t planes, int32_t h, int32_t w,
                      void *y, int32_t core, int32_t n_cores)
{
    pad_reflect_body(x, pad_t, pad_l, pad_b, pad_r, dtype, planes, h, w, y, core, n_cores);
}

void ddnd_pad_reflect_b8(const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                         int32_t pad_r, int32_t planes, int32_t h, int32_t w, void *y,
                         int32_t core, int32_t n_cores)
{
    pad_reflect_body(x, pad_t, pad_l, pad_b, pad_r, DDND_INT8, planes, h, w, y, core, n_cores);
}

/* x viewed as (outer, n_in, inner_bytes): y = its rows [start, start + n_out) of every outer
 * index (kernels.slice_axis, any type). Core's share: (outer, row) pairs, each one copy. */
void ddnd_slice(const void *x, int32_t outer, int32_t n_in, int32_t start, int32_t n_out,
                int32_t inner_bytes, void *y, int32_t core, int32_t n_cores)
{
    int32_t begin, end, i;
    ddnd_share(outer * n_out, 1, core, n_cores, &begin, &end);
    for (i = begin; i < end; ++i) {
        const int32_t o = i / n_out, r = i - o * n_out;
        ddnd_copy_bytes((uint8_t *)y + (int64_t)i * inner_bytes,
                        (const uint8_t *)x + ((int64_t)o * n_in + start + r) * inner_bytes, inner_bytes);
    }
}

/* Nearest-neighbour upsampling of planes x h x w by sh, sw (kernels.upsample_nearest); y has
 * x's type. Core's share: output rows (plane, row), each built from its input row: every input
 * element repeated sw times (bytes by a run of stores, wider types element by element). */
void ddnd_upsample_nearest(const void *x, int32_t sh, int32_t sw, int32_t dtype, int32_t planes,
                           int32_t h, int32_t w, void *y, int32_t core, int32_t n_cores)
{
    const int32_t ho = h * sh, wo = w * sw, eb = dtype_bytes(dtype);
    int32_t begin, end, row;
    ddnd_share(planes * ho, 1, core, n_cores, &begin, &end);
    for (row = begin; row < end; ++row) {
        const int32_t p = row / ho, iy = (row - p * ho) / sh;
        const int64_t src = ((int64_t)p * h + iy) * w;
        const int64_t dst = (int64_t)row * wo;
        int32_t ix, k;
        if (eb == 1) {
            const uint8_t *xr = (const uint8_t *)x + src;
            uint8_t *yr = (uint8_t *)y + dst;
            if (sw == 2) {
                for (ix = 0; ix < w; ++ix) {
                    const uint8_t v = xr[ix];
                    yr[2 * ix] = v;
                    yr[2 * ix + 1] = v;
                }
            } else {
                for (ix = 0; ix < w; ++ix) {
                    const uint8_t v = xr[ix];
                    for (k = 0; k < sw; ++k) {
                        yr[ix * sw + k] = v;
                    }
                }
            }
        } else {
            for (ix = 0; ix < w; ++ix) {
                const int32_t v = ld(x, dtype, src + ix);
                for (k = 0; k < sw; ++k) {
                    st(y, dtype, dst + ix * sw + k, v);
                }
            }
        }
    }
}

/* A transposed convolution's input as its stride-1 convolution reads it (kernels.zero_insert):
 * planes x h x w spread to rows and columns sh and sw apart, every other element and borders of
 * pad_t, pad_l, pad_b, pad_r elements the code value; y has x's type. Core's share: output rows
 * (plane, row), each filled with value, the input row's elements then stored sw apart. */
void ddnd_zero_insert(const void *x, int32_t sh, int32_t sw, int32_t pad_t, int32_t pad_l,
                      int32_t pad_b, int32_t pad_r, int32_t value, int32_t dtype, int32_t planes,
                      int32_t h, int32_t w, void *y, int32_t core, int32_t n_cores)
{
    const int32_t ho = pad_t + (h - 1) * sh + 1 + pad_b, wo = pad_l + (w - 1) * sw + 1 + pad_r;
    const int32_t eb = dtype_bytes(dtype);
    int32_t begin, end, row;
    ddnd_share(planes * ho, 1, core, n_cores, &begin, &end);
    for (row = begin; row < end; ++row) {
        const int32_t p = row / ho, oy = row - p * ho - pad_t;
        const int64_t dst = (int64_t)row * wo;
        const int32_t iy = oy >= 0 ? oy / sh : -1;
        int32_t ix;
        if (eb == 1) {
            uint8_t *yr = (uint8_t *)y + dst;
            memset(yr, (uint8_t)value, (size_t)wo);
            if (iy >= 0 && iy < h && iy * sh == oy) {
                const uint8_t *xr = (const uint8_t *)x + ((int64_t)p * h + iy) * w;
                for (ix = 0; ix < w; ++ix) {
                    yr[pad_l + ix * sw] = xr[ix];
                }
            }
        } else {
            for (ix = 0; ix < wo; ++ix) {
                st(y, dtype, dst + ix, value);
            }
            if (iy >= 0 && iy < h && iy * sh == oy) {
                const int64_t src = ((int64_t)p * h + iy) * w;
                for (ix = 0; ix < w; ++ix) {
                    st(y, dtype, dst + pad_l + ix * sw, ld(x, dtype, src + ix));
                }
            }
        }
    }
}

/* The sub-pixel phases of a transposed convolution interleaved (kernels.depth_to_space, ONNX
 * DepthToSpace DCR): output plane c of ho x wo takes pixel (oy, ox) from input plane
 * ((oy % sh) * sw + ox % sw) * planes + c of h x w at (oy / sh, ox / sw); y has x's type. Core's
 * share: output rows (plane, row), each gathered from its sw phases' input rows. */
void ddnd_depth_to_space(const void *x, int32_t sh, int32_t sw, int32_t dtype, int32_t planes,
                         int32_t h, int32_t w, int32_t ho, int32_t wo, void *y, int32_t core,
                         int32_t n_cores)
{
    const int32_t eb = dtype_bytes(dtype);
    const int64_t plane = (int64_t)h * w;
    int32_t begin, end, row;
    ddnd_share(planes * ho, 1, core, n_cores, &begin, &end);
    for (row = begin; row < end; ++row) {
        const int32_t c = row / ho, oy = row - c * ho, my = oy / sh, ry = oy - my * sh;
        const int64_t base = ((int64_t)ry * sw * planes + c) * plane + (int64_t)my * w;
        const int64_t dst = (int64_t)row * wo;
        int32_t rx;
        for (rx = 0; rx < sw && rx < wo; ++rx) {
            const int64_t src = base + (int64_t)rx * planes * plane;
            int32_t ox, mx;
            if (eb == 1) {
                const uint8_t *xr = (const uint8_t *)x + src;
                uint8_t *yr = (uint8_t *)y + dst;
                for (ox = rx, mx = 0; ox < wo; ox += sw, ++mx) {
                    yr[ox] = xr[mx];
                }
            } else {
                for (ox = rx, mx = 0; ox < wo; ox += sw, ++mx) {
                    st(y, dtype, dst + ox, ld(x, dtype, src + mx));
                }
            }
        }
    }
}

DDND_BODY void avgpool_body(const void *x, int32_t x_zp, int32_t kh, int32_t kw,
                            int32_t stride_h, int32_t stride_w, int32_t pad_t, int32_t pad_l,
                            int32_t pad_b, int32_t pad_r, int32_t multiplier, int32_t shift,
                            int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                            int32_t c, int32_t h, int32_t w, void *y, int32_t y_dtype,
                            int32_t core, int32_t n_cores)
{
    /* Overflow: |acc| <= kh kw 255 (9 * 255 for 3x3). Core's share: output elements. */
    const int32_t ho = (h + pad_t + pad_b - kh) / stride_h + 1;
    const int32_t wo = (w + pad_l + pad_r - kw) / stride_w + 1;
    int32_t begin, end, i, ch, oy, ox, ky, kx;
    ddnd_share(c * ho * wo, 4, core, n_cores, &begin, &end);
    ch = begin / (ho * wo);
    oy = begin / wo - ch * ho;
    ox = begin % wo;
    for (i = begin; i < end; ++i) {
        const int32_t plane = ch * h, ix0 = ox * stride_w - pad_l;
        const int32_t kx0 = ix0 < 0 ? -ix0 : 0, kx1 = ix0 + kw > w ? w - ix0 : kw;
        int64_t acc = 0;
        for (ky = 0; ky < kh; ++ky) {
            const int32_t iy = oy * stride_h - pad_t + ky;
            if (iy < 0 || iy >= h) {
                continue;
            }
            for (kx = kx0; kx < kx1; ++kx) {
                acc += ld(x, x_dtype, (plane + iy) * w + ix0 + kx) - x_zp;
            }
        }
        st(y, y_dtype, i, ddnd_requantize(acc, multiplier, shift, y_zp, qmin, qmax));
        if (++ox == wo) {
            ox = 0;
            if (++oy == ho) {
                oy = 0;
                ++ch;
            }
        }
    }
}

void ddnd_avgpool(const void *x, int32_t x_zp, int32_t kh, int32_t kw, int32_t stride_h,
                  int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                  int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                  int32_t x_dtype, int32_t c, int32_t h, int32_t w, void *y, int32_t y_dtype,
                  int32_t core, int32_t n_cores)
{
    avgpool_body(x, x_zp, kh, kw, stride_h, stride_w, pad_t, pad_l, pad_b, pad_r, multiplier,
                 shift, y_zp, qmin, qmax, x_dtype, c, h, w, y, y_dtype, core, n_cores);
}

void ddnd_avgpool_s8_y8(const int8_t *x, int32_t x_zp, int32_t kh, int32_t kw,
                        int32_t stride_h, int32_t stride_w, int32_t pad_t, int32_t pad_l,
                        int32_t pad_b, int32_t pad_r, int32_t multiplier, int32_t shift,
                        int32_t y_zp, int32_t qmin, int32_t qmax, int32_t c, int32_t h,
                        int32_t w, int8_t *y, int32_t core, int32_t n_cores)
{
    avgpool_body(x, x_zp, kh, kw, stride_h, stride_w, pad_t, pad_l, pad_b, pad_r, multiplier,
                 shift, y_zp, qmin, qmax, DDND_INT8, c, h, w, y, DDND_INT8, core, n_cores);
}

DDND_BODY void maxpool_body(const void *x, int32_t kh, int32_t kw, int32_t stride_h,
                            int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                            int32_t pad_r, int32_t dtype, int32_t c, int32_t h, int32_t w,
                            void *y, int32_t core, int32_t n_cores)
{
    /* No arithmetic: codes compared and copied. Core's share: output elements. */
    const int32_t ho = (h + pad_t + pad_b - kh) / stride_h + 1;
    const int32_t wo = (w + pad_l + pad_r - kw) / stride_w + 1;
    int32_t begin, end, i, ch, oy, ox, ky, kx;
    ddnd_share(c * ho * wo, 4, core, n_cores, &begin, &end);
    ch = begin / (ho * wo);
    oy = begin / wo - ch * ho;
    ox = begin % wo;
    for (i = begin; i < end; ++i) {
        const int32_t plane = ch * h, ix0 = ox * stride_w - pad_l, iy0 = oy * stride_h - pad_t;
        const int32_t kx0 = ix0 < 0 ? -ix0 : 0, kx1 = ix0 + kw > w ? w - ix0 : kw;
        const int32_t ky0 = iy0 < 0 ? -iy0 : 0, ky1 = iy0 + kh > h ? h - iy0 : kh;
        int32_t m = ld(x, dtype, (plane + iy0 + ky0) * w + ix0 + kx0);
        for (ky = ky0; ky < ky1; ++ky) {
            for (kx = kx0; kx < kx1; ++kx) {
                const int32_t v = ld(x, dtype, (plane + iy0 + ky) * w + ix0 + kx);
                m = v > m ? v : m;
            }
        }
        st(y, dtype, i, m);
        if (++ox == wo) {
            ox = 0;
            if (++oy == ho) {
                oy = 0;
                ++ch;
            }
        }
    }
}

void ddnd_maxpool(const void *x, int32_t kh, int32_t kw, int32_t stride_h, int32_t stride_w,
                  int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, int32_t dtype,
                  int32_t c, int32_t h, int32_t w, void *y, int32_t core, int32_t n_cores)
{
    maxpool_body(x, kh, kw, stride_h, stride_w, pad_t, pad_l, pad_b, pad_r, dtype, c, h, w, y,
                 core, n_cores);
}

static inline int32_t ddnd_max32(int32_t a, int32_t b)
{
#if defined(DDND_TARGET_GAP8)
    int32_t m;
    __asm__(".insn r 0x33, 6, 0x02, %0, %1, %2" : "=r"(m) : "r"(a), "r"(b));   /* p.max */
    return m;
#else
    return a > b ? a : b;
#endif
}

/* The largest of the window rows [y0, y0 + n) x columns [x0, x0 + kw) of an int8 plane. */
static inline int32_t ddnd_window_max_s8(const int8_t *p, int32_t w, int32_t n, int32_t kw)
{
    int32_t m = p[0], ky, kx;
    for (ky = 0; ky < n; ++ky, p += w) {
        for (kx = 0; kx < kw; ++kx) {
            m = ddnd_max32(m, p[kx]);
        }
    }
    return m;
}

/* int8 max pool. Core's share: output rows (channel, row) in order; per row the window's rows
 * clipped once, the interior columns without bounds checks (2x2 stride 2 by pairs of bytes),
 * the border ones through the generic body's rule (padded taps ignored). */
void ddnd_maxpool_s8(const int8_t *x, int32_t kh, int32_t kw, int32_t stride_h,
                     int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                     int32_t pad_r, int32_t c, int32_t h, int32_t w, int8_t *y, int32_t core,
                     int32_t n_cores)
{
    const int32_t ho = (h + pad_t + pad_b - kh) / stride_h + 1;
    const int32_t wo = (w + pad_l + pad_r - kw) / stride_w + 1;
    /* interior columns: ix0 = ox * stride_w - pad_l >= 0 and ix0 + kw <= w */
    int32_t ox_lo = (pad_l + stride_w - 1) / stride_w;
    int32_t ox_hi = w >= kw ? (w - kw + pad_l) / stride_w + 1 : 0;
    int32_t begin, end, r;
    ox_lo = ox_lo < wo ? ox_lo : wo;
    ox_hi = ox_hi < wo ? ox_hi : wo;
    ox_hi = ox_hi > ox_lo ? ox_hi : ox_lo;
    ddnd_share(c * ho, 1, core, n_cores, &begin, &end);
    for (r = begin; r < end; ++r) {
        const int32_t ch = r / ho, oy = r - ch * ho, iy0 = oy * stride_h - pad_t;
        const int32_t ky0 = iy0 < 0 ? -iy0 : 0, ky1 = iy0 + kh > h ? h - iy0 : kh;
        const int8_t *rows = x + ((int64_t)ch * h + iy0 + ky0) * w;
        const int32_t n = ky1 - ky0;
        int8_t *yr = y + (int64_t)r * wo;
        int32_t ox;
        for (ox = 0; ox < wo; ++ox) {
            if (ox == ox_lo) {
                const int8_t *p = rows + ox_lo * stride_w - pad_l;
                if (kh == 2 && kw == 2 && stride_w == 2 && n == 2) {
                    for (; ox < ox_hi; ++ox, p += 2) {
                        yr[ox] = (int8_t)ddnd_max32(ddnd_max32(p[0], p[1]), ddnd_max32(p[w], p[w + 1]));
                    }
                } else {
                    for (; ox < ox_hi; ++ox, p += stride_w) {
                        yr[ox] = (int8_t)ddnd_window_max_s8(p, w, n, kw);
                    }
                }
                if (ox == wo) {
                    break;
                }
            }
            {
                const int32_t ix0 = ox * stride_w - pad_l;
                const int32_t kx0 = ix0 < 0 ? -ix0 : 0, kx1 = ix0 + kw > w ? w - ix0 : kw;
                yr[ox] = (int8_t)ddnd_window_max_s8(rows + ix0 + kx0, w, n, kx1 - kx0);
            }
        }
    }
}

/* ---- row-wise (core's share: ddnd_share_rows) -------------------------------------------- */

DDND_BODY void layernorm_body(const void *x, int32_t x_zp, const int32_t *gamma,
                              const int32_t *beta, int64_t eps_q, int32_t shift, int32_t y_zp,
                              int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                              int32_t c, void *y, int32_t y_dtype, int32_t core,
                              int32_t n_cores)
{
    /* Per row: S = sum d; centred_i = c d_i - S; V = c sum centred^2 + eps_q; r = isqrt(V);
     * n_i = round_shift(centred_i c round(2^46 / r), 30); acc = gamma n + (beta << shift);
     * y = round_shift_even(acc, 16 + shift). gamma = round(2^shift gamma_real / s_y) (int32),
     * beta = round(2^16 beta_real / s_y), shift in [0, 30].
     * Overflow: |centred| <= 2 * 255 c; c sum centred^2 <= c^4 2^18 < 2^62 for c <= 2^11;
     * |centred c inv| <= sqrt(c) 2^46 < 2^52; |n| <= 2^16 sqrt(c) < 2^22, so
     * |gamma n| < 2^53 and |beta << shift| < 2^61: |acc| < 2^62. */
    int32_t r, i, r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1);
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        int64_t sum = 0, sq = 0, root, inv;
        for (i = 0; i < c; ++i) {
            sum += ld(x, x_dtype, base + i) - x_zp;
        }
        for (i = 0; i < c; ++i) {
            const int64_t centred = (int64_t)c * (ld(x, x_dtype, base + i) - x_zp) - sum;
            sq += centred * centred;
        }
        root = ddnd_isqrt((int64_t)c * sq + eps_q);
        root = root < 1 ? 1 : root;
        inv = ddnd_reciprocal(root, 46);
        for (i = j0; i < j1; ++i) {
            const int64_t centred = (int64_t)c * (ld(x, x_dtype, base + i) - x_zp) - sum;
            const int64_t n = ddnd_round_shift(centred * c * inv, 30);
            const int64_t acc = (int64_t)gamma[i] * n + (int64_t)beta[i] * ((int64_t)1 << shift);
            st(y, y_dtype, base + i, ddnd_sat(ddnd_round_shift_even(acc, 16 + shift) + y_zp,
                                              qmin, qmax));
        }
    }
}

void ddnd_layernorm(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                    int64_t eps_q, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                    int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype,
                    int32_t core, int32_t n_cores)
{
    layernorm_body(x, x_zp, gamma, beta, eps_q, shift, y_zp, qmin, qmax, x_dtype, rows, c, y,
                   y_dtype, core, n_cores);
}

void ddnd_layernorm_s8_y8(const int8_t *x, int32_t x_zp, const int32_t *gamma,
                          const int32_t *beta, int64_t eps_q, int32_t shift, int32_t y_zp,
                          int32_t qmin, int32_t qmax, int32_t rows, int32_t c, int8_t *y,
                          int32_t core, int32_t n_cores)
{
    layernorm_body(x, x_zp, gamma, beta, eps_q, shift, y_zp, qmin, qmax, DDND_INT8, rows, c, y,
                   DDND_INT8, core, n_cores);
}

DDND_BODY void softmax_body(const void *x, const int32_t *exp_lut, int32_t multiplier,
                            int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                            int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype,
                            int32_t core, int32_t n_cores)
{
    /* The ort form (its requantization is the ort one whatever DDND_ROUNDING_ORT says).
     * e_j = exp_lut[max - x_j] <= 2^20; S <= c 2^20 < 2^46; inv = round(2^46 / S);
     * p_j = round_shift(e_j inv, 16) <= 2^30; e_j inv <= 2^66 / S <= 2^46 (e_j <= S). */
    int32_t r, j, r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1);
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        int32_t mx = ld(x, x_dtype, base);
        int64_t sum = 0, inv;
        for (j = 1; j < c; ++j) {
            const int32_t v = ld(x, x_dtype, base + j);
            mx = v > mx ? v : mx;
        }
        for (j = 0; j < c; ++j) {
            sum += exp_lut[mx - ld(x, x_dtype, base + j)];
        }
        inv = ddnd_reciprocal(sum, 46);
        for (j = j0; j < j1; ++j) {
            const int64_t p = ddnd_round_shift(exp_lut[mx - ld(x, x_dtype, base + j)] * inv, 16);
            st(y, y_dtype, base + j, ddnd_requantize_ort(p, multiplier, shift, y_zp, qmin, qmax));
        }
    }
}

void ddnd_softmax(const void *x, const int32_t *exp_lut, int32_t multiplier, int32_t shift,
                  int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                  int32_t c, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    softmax_body(x, exp_lut, multiplier, shift, y_zp, qmin, qmax, x_dtype, rows, c, y, y_dtype,
                 core, n_cores);
}

void ddnd_softmax_s8_y8(const int8_t *x, const int32_t *exp_lut, int32_t multiplier,
                        int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t rows,
                        int32_t c, int8_t *y, int32_t core, int32_t n_cores)
{
    softmax_body(x, exp_lut, multiplier, shift, y_zp, qmin, qmax, DDND_INT8, rows, c, y,
                 DDND_INT8, core, n_cores);
}

DDND_BODY void l2norm_body(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier,
                           int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                           int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype,
                           int32_t core, int32_t n_cores)
{
    /* The ort form (its requantization is the ort one whatever DDND_ROUNDING_ORT says).
     * r = isqrt(2^16 sum d^2) = 2^8 ||d|| (2^16 sum d^2 <= 2^32 c); inv = round(2^46 / r);
     * p_i = round_shift(d_i inv, 8): |d inv| <= 2^8 2^46 = 2^54, |p_i| <= 2^30. */
    const int64_t floor_r = eps_q > 1 ? eps_q : 1;
    int32_t r, i, r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1);
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        int64_t sq = 0, root, inv;
        for (i = 0; i < c; ++i) {
            const int64_t d = ld(x, x_dtype, base + i) - x_zp;
            sq += d * d;
        }
        root = ddnd_isqrt(sq << 16);
        root = root < floor_r ? floor_r : root;
        inv = ddnd_reciprocal(root, 46);
        for (i = j0; i < j1; ++i) {
            const int64_t d = ld(x, x_dtype, base + i) - x_zp;
            st(y, y_dtype, base + i,
               ddnd_requantize_ort(ddnd_round_shift(d * inv, 8), multiplier, shift, y_zp, qmin,
                                   qmax));
        }
    }
}

void ddnd_l2norm(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier, int32_t shift,
                 int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                 int32_t c, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    l2norm_body(x, x_zp, eps_q, multiplier, shift, y_zp, qmin, qmax, x_dtype, rows, c, y,
                y_dtype, core, n_cores);
}

void ddnd_l2norm_s8_y8(const int8_t *x, int32_t x_zp, int64_t eps_q, int32_t multiplier,
                       int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t rows,
                       int32_t c, int8_t *y, int32_t core, int32_t n_cores)
{
    l2norm_body(x, x_zp, eps_q, multiplier, shift, y_zp, qmin, qmax, DDND_INT8, rows, c, y,
                DDND_INT8, core, n_cores);
}

/* ---- layout ------------------------------------------------------------------------------- */

DDND_BODY void transpose_body(const void *x, const int32_t perm[4], int32_t dtype,
                              int32_t rank, const int32_t dims[4], void *y, int32_t core,
                              int32_t n_cores)
{
    /* Core's share: output elements, y's index space walked with x's strides. */
    int32_t xstride[4], ystride_of_x[4], od[4], d[4], p[4], k, i, begin, end;
    ddnd_pos_t pos;
    /* pad to rank 4 with leading unit axes */
    for (k = 0; k < 4; ++k) {
        const int32_t src = k - (4 - rank);
        d[k] = src < 0 ? 1 : dims[src];
        p[k] = src < 0 ? k : perm[src] + (4 - rank);
    }
    xstride[3] = 1;
    for (k = 2; k >= 0; --k) {
        xstride[k] = xstride[k + 1] * d[k + 1];
    }
    for (k = 0; k < 4; ++k) {
        od[k] = d[p[k]];
        ystride_of_x[k] = xstride[p[k]];
    }
    ddnd_share(od[0] * od[1] * od[2] * od[3], 4, core, n_cores, &begin, &end);
    pos_at(&pos, begin, od, ystride_of_x);
    /* by runs along y's last axis (x read with one stride), pos stepped once a run */
    for (i = begin; i < end;) {
        const int32_t s3 = ystride_of_x[3];
        int32_t n = od[3] - pos.d[3], t, si = pos.si;
        n = n < end - i ? n : end - i;
        for (t = 0; t < n; ++t, si += s3) {
            st(y, dtype, i + t, ld(x, dtype, si));
        }
        i += n;
        pos.si += (n - 1) * s3;
        pos.d[3] += n - 1;
        pos_next(&pos, od, ystride_of_x);
    }
}

void ddnd_transpose(const void *x, const int32_t perm[4], int32_t dtype, int32_t rank,
                    const int32_t dims[4], void *y, int32_t core, int32_t n_cores)
{
    transpose_body(x, perm, dtype, rank, dims, y, core, n_cores);
}

void ddnd_transpose_b8(const void *x, const int32_t perm[4], int32_t rank,
                       const int32_t dims[4], void *y, int32_t core, int32_t n_cores)
{
    transpose_body(x, perm, DDND_INT8, rank, dims, y, core, n_cores);
}

void ddnd_gather(const void *x, const int32_t *indices, int32_t n_indices, int32_t dtype,
                 int32_t outer, int32_t axis_len, int32_t inner, void *y, int32_t core,
                 int32_t n_cores)
{
    /* Core's share: output elements (o, k, i), walked with running indices. */
    int32_t begin, end, e, o, k, i;
    ddnd_share(outer * n_indices * inner, 4, core, n_cores, &begin, &end);
    o = begin / (n_indices * inner);
    k = begin / inner - o * n_indices;
    i = begin % inner;
    for (e = begin; e < end; ++e) {
        const int32_t idx = indices[k] < 0 ? indices[k] + axis_len : indices[k];
        st(y, dtype, e, ld(x, dtype, ((int64_t)o * axis_len + idx) * inner + i));
        if (++i == inner) {
            i = 0;
            if (++k == n_indices) {
                k = 0;
                ++o;
            }
        }
    }
}

void ddnd_reshape(const void *x, int32_t dtype, int32_t n, void *y, int32_t core,
                  int32_t n_cores)
{
    /* Core's share: a run of bytes. Overlapping distinct buffers (which the plan does not
     * make) are moved by core 0 alone, as memmove. */
    const int32_t bytes = n * dtype_bytes(dtype);
    const uint8_t *s = (const uint8_t *)x;
    uint8_t *d = (uint8_t *)y;
    int32_t begin, end;
    if (x == y) {
        return;
    }
    if ((uintptr_t)d < (uintptr_t)s + (uintptr_t)bytes
        && (uintptr_t)s < (uintptr_t)d + (uintptr_t)bytes) {
        if (core == 0) {
            memmove(d, s, (size_t)bytes);
        }
        return;
    }
    ddnd_share(bytes, 4, core, n_cores, &begin, &end);
    ddnd_copy_bytes(d + begin, s + begin, end - begin);
}


/* ---- the gap8 kernels: exact integer sums, one 32-bit requantization per element ---------
 * Each is the numpy kernel of the same name in intops/kernels.py. The element loops are written
 * once in an always-inline body and instantiated for int8 in and out, so that the compiler
 * drops the per-element type switch of ld/st there; other types take the general instance. */

#if defined(__GNUC__)
#define DDND_BODY static inline __attribute__((always_inline))
#else
#define DDND_BODY static inline
#endif

DDND_BODY void add_gap8_body(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                             int32_t a_mult, int32_t b_mult, int32_t shift, int32_t y_zp,
                             int32_t qmin, int32_t qmax, int32_t a_dtype, int32_t b_dtype,
                             const int32_t dims[4], const int32_t b_strides[4], void *y,
                             int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* acc = a_mult (a - a_zp) + b_mult (b - b_zp); y = (acc + 2^(shift-1)) >> shift + y_zp.
     * Overflow: the lowering chose shift so that a_mult D_a + b_mult D_b + 2^(shift-1) <= 2^31 - 1
     * (D: the largest |x - zp| of each operand): int32 throughout. Core's share: output
     * elements i, b's element by its strides (add_body's walk). */
    const int32_t rnd = (int32_t)1 << (shift - 1);
    int32_t begin, end, i;
    ddnd_pos_t pos;
    const int32_t dense = bcast_share(dims, b_strides, core, n_cores, &pos, &begin, &end);
    if (dense && a_dtype == DDND_INT8 && b_dtype == DDND_INT8 && y_dtype == DDND_INT8) {
        /* int8, no broadcast: one pointer walk, the rounding shift and the clamp as
         * instructions (p.addRN, p.max/p.min on the GAP8) */
        const int8_t *pa = (const int8_t *)a + begin, *pb = (const int8_t *)b + begin;
        int8_t *py = (int8_t *)y + begin;
        for (i = begin; i < end; ++i) {
            const int32_t acc = a_mult * (*pa++ - a_zp) + b_mult * (*pb++ - b_zp);
            *py++ = (int8_t)ddnd_clamp(ddnd_rshift_rn(acc, shift) + y_zp, qmin, qmax);
        }
        return;
    }
    for (i = begin; i < end; ++i) {
        const int32_t bi = dense ? i : (int32_t)pos.si;
        const int32_t acc = a_mult * (ld(a, a_dtype, i) - a_zp) + b_mult * (ld(b, b_dtype, bi) - b_zp);
        const int32_t v = ((acc + rnd) >> shift) + y_zp;
        st(y, y_dtype, i, v < qmin ? qmin : (v > qmax ? qmax : v));
        if (!dense) {
            pos_next(&pos, dims, b_strides);
        }
    }
}

void ddnd_add_gap8(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t a_mult,
                   int32_t b_mult, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                   int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                   const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores)
{
    if (a_dtype == DDND_INT8 && b_dtype == DDND_INT8 && y_dtype == DDND_INT8) {
        add_gap8_body(a, a_zp, b, b_zp, a_mult, b_mult, shift, y_zp, qmin, qmax, DDND_INT8,
                      DDND_INT8, dims, b_strides, y, DDND_INT8, core, n_cores);
    } else {
        add_gap8_body(a, a_zp, b, b_zp, a_mult, b_mult, shift, y_zp, qmin, qmax, a_dtype,
                      b_dtype, dims, b_strides, y, y_dtype, core, n_cores);
    }
}

DDND_BODY void add_table_gap8_body(const void *a, const void *b, int32_t a_mult,
                                   const int32_t *table, int32_t b_min, int32_t shift,
                                   int32_t qmin, int32_t qmax, int32_t a_dtype, int32_t b_dtype,
                                   const int32_t dims[4], const int32_t b_strides[4], void *y,
                                   int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* y = (a_mult a + table[b - b_min]) >> shift, saturated: ORT's QLinearAdd tabulated per b
     * code (kernels.add_table_gap8). Overflow: the fit keeps |a_mult a| + |table| <= 2^31 - 1.
     * Core's share as add_gap8_body. */
    int32_t begin, end, i;
    ddnd_pos_t pos;
    const int32_t dense = bcast_share(dims, b_strides, core, n_cores, &pos, &begin, &end);
    if (dense && a_dtype == DDND_INT8 && b_dtype == DDND_INT8 && y_dtype == DDND_INT8) {
        /* int8, no broadcast: one pointer walk, the table at b = 0, the clamp as p.max/p.min */
        const int8_t *pa = (const int8_t *)a + begin, *pb = (const int8_t *)b + begin;
        const int32_t *t0 = table - b_min;
        int8_t *py = (int8_t *)y + begin;
        for (i = begin; i < end; ++i) {
            *py++ = (int8_t)ddnd_clamp((a_mult * *pa++ + t0[*pb++]) >> shift, qmin, qmax);
        }
        return;
    }
    for (i = begin; i < end; ++i) {
        const int32_t bi = dense ? i : (int32_t)pos.si;
        const int32_t tb = table[ld(b, b_dtype, bi) - b_min];
        const int32_t v = (a_mult * ld(a, a_dtype, i) + tb) >> shift;
        st(y, y_dtype, i, v < qmin ? qmin : (v > qmax ? qmax : v));
        if (!dense) {
            pos_next(&pos, dims, b_strides);
        }
    }
}

void ddnd_add_table_gap8(const void *a, const void *b, int32_t a_mult, const int32_t *table,
                         int32_t b_min, int32_t shift, int32_t qmin, int32_t qmax,
                         int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                         const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
                         int32_t n_cores)
{
    if (a_dtype == DDND_INT8 && b_dtype == DDND_INT8 && y_dtype == DDND_INT8) {
        add_table_gap8_body(a, b, a_mult, table, b_min, shift, qmin, qmax, DDND_INT8, DDND_INT8,
                            dims, b_strides, y, DDND_INT8, core, n_cores);
    } else {
        add_table_gap8_body(a, b, a_mult, table, b_min, shift, qmin, qmax, a_dtype, b_dtype,
                            dims, b_strides, y, y_dtype, core, n_cores);
    }
}

DDND_BODY void upsample_gap8_body(const void *x, int32_t x_zp, const int32_t *table,
                                  int32_t in_min, const ddnd_rq_t *q, int32_t y_zp,
                                  int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t planes,
                                  int32_t band_h, int32_t w, int32_t row0, int32_t h,
                                  int32_t oy0, int32_t oy1, int32_t y_row0, int32_t y_rows,
                                  void *y, int32_t y_dtype)
{
    /* acc = sum of the four taps k d (weights k / 16, kernels.upsample2x_gap8), d = x - x_zp or
     * table[x - in_min]; y = requantize_gap8(acc) + y_zp. Overflow: |acc| <= 16 max|d|, at most
     * 16 * 2^16 (int16 x) or 16 * 2^26 = 2^30 (table): int32. */
    int32_t p, oy, ox, y1, y2, wy1, wy2, x1, x2, wx1, wx2;
    for (p = 0; p < planes; ++p) {
        const int32_t base = p * band_h * w;
        const int32_t obase = p * y_rows * 2 * w;
        for (oy = oy0; oy < oy1; ++oy) {
            int32_t r1, r2;
            bilinear_taps(oy, h, &y1, &y2, &wy1, &wy2);
            r1 = base + (y1 - row0) * w;
            r2 = base + (y2 - row0) * w;
            for (ox = 0; ox < 2 * w; ++ox) {
                int32_t d11, d21, d12, d22, acc;
                bilinear_taps(ox, w, &x1, &x2, &wx1, &wx2);
                if (table != NULL) {
                    d11 = table[ld(x, x_dtype, r1 + x1) - in_min];
                    d21 = table[ld(x, x_dtype, r1 + x2) - in_min];
                    d12 = table[ld(x, x_dtype, r2 + x1) - in_min];
                    d22 = table[ld(x, x_dtype, r2 + x2) - in_min];
                } else {
                    d11 = ld(x, x_dtype, r1 + x1) - x_zp;
                    d21 = ld(x, x_dtype, r1 + x2) - x_zp;
                    d12 = ld(x, x_dtype, r2 + x1) - x_zp;
                    d22 = ld(x, x_dtype, r2 + x2) - x_zp;
                }
                acc = wy1 * (wx1 * d11 + wx2 * d21) + wy2 * (wx1 * d12 + wx2 * d22);
                st(y, y_dtype, obase + (oy - y_row0) * 2 * w + ox,
                   ddnd_rq_apply_gap8(q, acc, y_zp, qmin, qmax));
            }
        }
    }
}

/* The power-of-two requantization (ddnd_rq_gap8's even branch: acc / 2^rsh rounded half to
 * even) plus zp, saturated. */
DDND_BODY int32_t rq_even(int32_t acc, int32_t rsh, int32_t zp, int32_t qmin, int32_t qmax)
{
    /* acc = fl 2^rsh + rem: (acc + 2^(rsh-1) - 1 + (fl & 1)) >> rsh = fl + 1 exactly when
     * rem > 2^(rsh-1), or rem = 2^(rsh-1) and fl is odd (|acc| + 2^rsh < 2^31) */
    const int32_t fl = acc >> rsh;
    const int32_t v = ((acc + (((int32_t)1 << (rsh - 1)) - 1) + (fl & 1)) >> rsh) + zp;
    return ddnd_clamp(v, qmin, qmax);
}

/* upsample_gap8_body for int8 (wide 0) or int16 (wide 1) x and y, no table, a power-of-two
 * multiplier: the sum of the four taps regrouped as wx1 v[x1] + wx2 v[x2] with v[i] =
 * wy1 d(row1[i]) + wy2 d(row2[i]) (the same integers), so each input column's v is made once for
 * its two outputs. The half-pixel taps of output 2i are (i - 1, i) weighted (1, 3) (2i = 0:
 * (0, 1) by (4, 0)), of 2i + 1 (i, i + 1) by (3, 1) (the last, 2w - 1: (w - 1, w - 1) by (2, 2)):
 * bilinear_taps. wide is a constant where this is inlined. Overflow: |v| <= 4 2^16, the sums
 * 16 2^16: int32. */
DDND_BODY void upsample2x_even_body(const void *x, int32_t x_zp, int32_t rsh, int32_t y_zp,
                                    int32_t qmin, int32_t qmax, int32_t planes, int32_t band_h,
                                    int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                    int32_t y_row0, int32_t y_rows, void *y, int32_t wide)
{
    int32_t p, oy, i, y1, y2, wy1, wy2;
    for (p = 0; p < planes; ++p) {
        for (oy = oy0; oy < oy1; ++oy) {
            const int32_t ob = (p * y_rows + oy - y_row0) * 2 * w;
            int32_t vp, ra, rb;
            bilinear_taps(oy, h, &y1, &y2, &wy1, &wy2);
            ra = (p * band_h + y1 - row0) * w;
            rb = (p * band_h + y2 - row0) * w;
            if (wide) {
                const int16_t *a = (const int16_t *)x + ra, *b = (const int16_t *)x + rb;
                int16_t *o = (int16_t *)y + ob;
                vp = wy1 * (a[0] - x_zp) + wy2 * (b[0] - x_zp);
                o[0] = (int16_t)rq_even(4 * vp, rsh, y_zp, qmin, qmax);
                for (i = 1; i < w; ++i) {
                    const int32_t vc = wy1 * (a[i] - x_zp) + wy2 * (b[i] - x_zp);
                    o[2 * i - 1] = (int16_t)rq_even(3 * vp + vc, rsh, y_zp, qmin, qmax);
                    o[2 * i] = (int16_t)rq_even(vp + 3 * vc, rsh, y_zp, qmin, qmax);
                    vp = vc;
                }
                o[2 * w - 1] = (int16_t)rq_even(4 * vp, rsh, y_zp, qmin, qmax);
            } else {
                const int8_t *a = (const int8_t *)x + ra, *b = (const int8_t *)x + rb;
                int8_t *o = (int8_t *)y + ob;
                vp = wy1 * (a[0] - x_zp) + wy2 * (b[0] - x_zp);
                o[0] = (int8_t)rq_even(4 * vp, rsh, y_zp, qmin, qmax);
                for (i = 1; i < w; ++i) {
                    const int32_t vc = wy1 * (a[i] - x_zp) + wy2 * (b[i] - x_zp);
                    o[2 * i - 1] = (int8_t)rq_even(3 * vp + vc, rsh, y_zp, qmin, qmax);
                    o[2 * i] = (int8_t)rq_even(vp + 3 * vc, rsh, y_zp, qmin, qmax);
                    vp = vc;
                }
                o[2 * w - 1] = (int8_t)rq_even(4 * vp, rsh, y_zp, qmin, qmax);
            }
        }
    }
}

void ddnd_upsample2x_gap8_rows(const void *x, int32_t x_zp, const int32_t *table,
                               int32_t in_min, int32_t multiplier, int32_t shift, int32_t y_zp,
                               int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t planes,
                               int32_t band_h, int32_t w, int32_t row0, int32_t h, int32_t oy0,
                               int32_t oy1, int32_t y_row0, int32_t y_rows, void *y,
                               int32_t y_dtype)
{
    const ddnd_rq_t q = ddnd_rq_make(multiplier, shift);
    if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8 && table == NULL && q.even) {
        upsample2x_even_body(x, x_zp, q.rsh, y_zp, qmin, qmax, planes, band_h, w, row0, h, oy0,
                             oy1, y_row0, y_rows, y, 0);
    } else if (x_dtype == DDND_INT16 && y_dtype == DDND_INT16 && table == NULL && q.even) {
        upsample2x_even_body(x, x_zp, q.rsh, y_zp, qmin, qmax, planes, band_h, w, row0, h, oy0,
                             oy1, y_row0, y_rows, y, 1);
    } else {
        upsample_gap8_body(x, x_zp, table, in_min, &q, y_zp, qmin, qmax, x_dtype, planes, band_h,
                           w, row0, h, oy0, oy1, y_row0, y_rows, y, y_dtype);
    }
}

/* The whole-tensor gap8 bilinear x2: core's share is a run of (plane, output row) pairs. */
static void upsample2x_gap8_share(const void *x, int32_t x_zp, const int32_t *table,
                                  int32_t in_min, int32_t multiplier, int32_t shift,
                                  int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                  int32_t planes, int32_t h, int32_t w, void *y, int32_t y_dtype,
                                  int32_t core, int32_t n_cores)
{
    const int32_t n = 2 * h;
    int32_t u, e;
    ddnd_share(planes * n, 1, core, n_cores, &u, &e);
    while (u < e) {
        const int32_t pl = u / n, a = u - pl * n, b = e - pl * n < n ? e - pl * n : n;
        ddnd_upsample2x_gap8_rows((const uint8_t *)x + (int64_t)pl * h * w * dtype_bytes(x_dtype),
                                  x_zp, table, in_min, multiplier, shift, y_zp, qmin, qmax,
                                  x_dtype, 1, h, w, 0, h, a, b, 0, n,
                                  (uint8_t *)y + (int64_t)pl * n * 2 * w * dtype_bytes(y_dtype),
                                  y_dtype);
        u += b - a;
    }
}

void ddnd_upsample2x_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift,
                          int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                          int32_t planes, int32_t h, int32_t w, void *y, int32_t y_dtype,
                          int32_t core, int32_t n_cores)
{
    upsample2x_gap8_share(x, x_zp, NULL, 0, multiplier, shift, y_zp, qmin, qmax, x_dtype, planes,
                          h, w, y, y_dtype, core, n_cores);
}

void ddnd_upsample2x_table_gap8(const void *x, const int32_t *table, int32_t in_min,
                                int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin,
                                int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h,
                                int32_t w, void *y, int32_t y_dtype, int32_t core,
                                int32_t n_cores)
{
    upsample2x_gap8_share(x, 0, table, in_min, multiplier, shift, y_zp, qmin, qmax, x_dtype,
                          planes, h, w, y, y_dtype, core, n_cores);
}

/* sum x and sum x^2 of an int8 row of c bytes, c a multiple of 4 and the row 4-byte aligned
 * (four bytes a step by the GAP8's dot product); |sum x^2| <= c 2^14. */
static inline void ddnd_sum_sq_s8(const int8_t *xr, int32_t c, int32_t *sum, int32_t *sum_sq)
{
    int32_t i, sx = 0, sxx = 0;
#if defined(DDND_TARGET_GAP8)
    const uint32_t *w = (const uint32_t *)(const void *)xr;
    for (i = 0; i < c / 4; ++i) {
        sx = ddnd_sdot4(sx, w[i], 0x01010101u);
        sxx = ddnd_sdot4(sxx, w[i], w[i]);
    }
#else
    for (i = 0; i < c; ++i) {
        sx += xr[i];
        sxx += xr[i] * xr[i];
    }
#endif
    *sum = sx;
    *sum_sq = sxx;
}

/* LayerNorm's per-element affine step: y = (mulh(n, gamma) + beta + 2^(shift-1)) >> shift + y_zp,
 * saturated (shift in [1, 30], the sum below 2^31: ddnd_layernorm_gap8's bounds). */
DDND_BODY int32_t ln_affine(int32_t n, int32_t gamma, int32_t beta, int32_t shift, int32_t y_zp,
                            int32_t qmin, int32_t qmax)
{
    return ddnd_clamp(ddnd_rshift_rn(ddnd_mulh(n, gamma) + beta, shift) + y_zp, qmin, qmax);
}

void ddnd_layernorm_gap8(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                         int64_t eps_q, int32_t q_bits, int32_t shift, int32_t y_zp,
                         int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows, int32_t c,
                         void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* kernels.layernorm_gap8. Per row (64-bit, once): S = sum d, D2 = sum d^2 (int32 for
     * 8-bit x: c 2^16 < 2^31 for c <= 2^11; int64 otherwise), V = c^2 (c D2 - S^2) + eps_q
     * (< 2^62), r = max(isqrt(V), 1), inv = round(2^46 / r), the row's multiplier
     * compose(c inv, q_bits - 46, 1). Per element (32-bit): c_i = c d_i - S (|c_i| <= 255 c),
     * n_i = rq(c_i) (|n_i| < 2^26, exactly rounded), hi = mulh(n_i, gamma_i) (|hi| < 2^25),
     * y = (hi + beta_i + 2^(shift-1)) >> shift + y_zp (|.| < 2^31). */
    const int32_t narrow = x_dtype == DDND_INT8 || x_dtype == DDND_UINT8;
    int32_t r, i;
    int32_t r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1); /* core's rows / elements */
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        int64_t s1 = 0, d2 = 0, v, root;
        int32_t sum;
        ddnd_rq_t q;
        if (narrow) {
            int32_t s32 = 0, q32 = 0;
            if (x_dtype == DDND_INT8 && (c & 3) == 0) {
                /* sum x and sum x^2 (four bytes a step by the GAP8's dot product, the rows
                 * 4-byte aligned in L1), then S = sum x - c zp, D2 = sum x^2 - 2 zp sum x +
                 * c zp^2: the same integers, every term below 2^27 in magnitude (c <= 2^11) */
                int32_t sx, sxx;
                ddnd_sum_sq_s8((const int8_t *)x + base, c, &sx, &sxx);
                s32 = sx - c * x_zp;
                q32 = sxx - 2 * x_zp * sx + c * x_zp * x_zp;
            } else {
                for (i = 0; i < c; ++i) {
                    const int32_t d = ld(x, x_dtype, base + i) - x_zp;
                    s32 += d;
                    q32 += d * d;
                }
            }
            s1 = s32;
            d2 = q32;
        } else {
            for (i = 0; i < c; ++i) {
                const int64_t d = ld(x, x_dtype, base + i) - x_zp;
                s1 += d;
                d2 += d * d;
            }
        }
        v = (int64_t)c * c * ((int64_t)c * d2 - s1 * s1) + eps_q;
        root = ddnd_isqrt(v);
        root = root < 1 ? 1 : root;
        q = ddnd_compose_multiplier((int64_t)c * ddnd_reciprocal(root, 46), q_bits - 46,
                                    (int32_t)1 << 30, 1);
        sum = (int32_t)s1;
        if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8 && !q.even) {
            /* int8 in and out: ddnd_rq_gap8's multiply branch with its constants in registers;
             * |c d_i - S| = |sum_j (d_i - d_j)| <= 255 c, so where 255 c <= lim the clamp to
             * lim is none */
            const int8_t *xr = (const int8_t *)x + base;
            int8_t *yr = (int8_t *)y + base;
            const int32_t lim = q.lim, lmul = q.lmul, m = q.m, rsh = q.rsh;
            const int32_t clamp = 255 * c > lim;
            for (i = j0; i < j1; ++i) {
                int32_t a = c * (xr[i] - x_zp) - sum;
                if (clamp) {
                    a = ddnd_clamp(a, -lim, lim);
                }
                yr[i] = (int8_t)ln_affine(ddnd_rshift_rn(ddnd_mulh(a * lmul, m), rsh), gamma[i],
                                          beta[i], shift, y_zp, qmin, qmax);
            }
            continue;
        }
        for (i = j0; i < j1; ++i) {
            const int32_t n = ddnd_rq_gap8(&q, c * (ld(x, x_dtype, base + i) - x_zp) - sum);
            st(y, y_dtype, base + i, ln_affine(n, gamma[i], beta[i], shift, y_zp, qmin, qmax));
        }
    }
}

void ddnd_softmax_gap8(const void *x, const int32_t *exp_lut, int32_t multiplier, int32_t shift,
                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                       int32_t c, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* kernels.softmax_gap8: e_j = exp_lut[max - x_j] <= 2^20; S = sum e_j (int32 for c < 2^11,
     * else int64); inv = round(2^46 / S) and the row's multiplier compose(inv, -16, M) once per
     * row; y_j = rq(e_j) + y_zp: one mulh per element. */
    int32_t r, j;
    int32_t r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1); /* core's rows / elements */
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        int32_t mx = ld(x, x_dtype, base);
        int64_t sum = 0;
        ddnd_rq_t q;
        for (j = 1; j < c; ++j) {
            const int32_t v = ld(x, x_dtype, base + j);
            mx = v > mx ? v : mx;
        }
        if (c < 2048) {
            int32_t s32 = 0;
            for (j = 0; j < c; ++j) {
                s32 += exp_lut[mx - ld(x, x_dtype, base + j)];
            }
            sum = s32;
        } else {
            for (j = 0; j < c; ++j) {
                sum += exp_lut[mx - ld(x, x_dtype, base + j)];
            }
        }
        q = ddnd_compose_multiplier(ddnd_reciprocal(sum, 46), -16, multiplier, shift);
        for (j = j0; j < j1; ++j) {
            st(y, y_dtype, base + j,
               ddnd_rq_apply_gap8(&q, exp_lut[mx - ld(x, x_dtype, base + j)], y_zp, qmin, qmax));
        }
    }
}

void ddnd_l2norm_gap8(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier,
                      int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                      int32_t rows, int32_t c, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)
{
    /* kernels.l2norm_gap8: sum d^2 (int32 for 8-bit x and c < 2^15, else int64); r = max(isqrt(
     * 2^16 sum d^2), eps_q, 1); inv = round(2^46 / r) and the row's multiplier compose(inv, -8, M)
     * once per row; y_i = rq(d_i) + y_zp: one mulh per element. */
    const int64_t floor_r = eps_q > 1 ? eps_q : 1;
    const int32_t narrow = (x_dtype == DDND_INT8 || x_dtype == DDND_UINT8) && c < 32768;
    int32_t r, i;
    int32_t r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1); /* core's rows / elements */
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        int64_t sq = 0, root;
        ddnd_rq_t q;
        if (narrow) {
            int32_t q32 = 0;
            if (x_dtype == DDND_INT8 && (c & 3) == 0) {
                /* sum x and sum x^2 (four bytes a step by the GAP8's dot product, the rows
                 * 4-byte aligned in L1), then sum d^2 = sum x^2 - 2 zp sum x + c zp^2: the same
                 * integer, every term below 2^31 in magnitude (c < 2^15) */
                int32_t sx, sxx;
                ddnd_sum_sq_s8((const int8_t *)x + base, c, &sx, &sxx);
                q32 = (int32_t)((uint32_t)sxx - 2u * (uint32_t)x_zp * (uint32_t)sx +
                                (uint32_t)c * (uint32_t)x_zp * (uint32_t)x_zp);
            } else if (x_dtype == DDND_INT8) {
                const int8_t *xr = (const int8_t *)x + base;
                for (i = 0; i < c; ++i) {
                    const int32_t d = xr[i] - x_zp;
                    q32 += d * d;
                }
            } else {
                for (i = 0; i < c; ++i) {
                    const int32_t d = ld(x, x_dtype, base + i) - x_zp;
                    q32 += d * d;
                }
            }
            sq = q32;
        } else {
            for (i = 0; i < c; ++i) {
                const int64_t d = ld(x, x_dtype, base + i) - x_zp;
                sq += d * d;
            }
        }
        root = ddnd_isqrt(sq << 16);
        root = root < floor_r ? floor_r : root;
        q = ddnd_compose_multiplier(ddnd_reciprocal(root, 46), -8, multiplier, shift);
        if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8 && !q.even) {
            /* int8 in and out: ddnd_rq_apply_gap8's multiply branch, its constants in registers */
            const int8_t *xr = (const int8_t *)x + base;
            int8_t *yr = (int8_t *)y + base;
            const int32_t lim = q.lim, lmul = q.lmul, m = q.m, rsh = q.rsh;
            const int32_t half = (int32_t)1 << (rsh - 1);
            if (lim >= 255) {   /* |x - x_zp| <= 255: the clamp to lim is none */
                for (i = j0; i < j1; ++i) {
                    const int32_t a = xr[i] - x_zp;
                    const int32_t v = (((int32_t)(((int64_t)(a * lmul) * m) >> 32) + half) >> rsh) + y_zp;
                    yr[i] = (int8_t)(v < qmin ? qmin : (v > qmax ? qmax : v));
                }
                continue;
            }
            for (i = j0; i < j1; ++i) {
                int32_t a = xr[i] - x_zp, v;
                a = a > lim ? lim : (a < -lim ? -lim : a);
                v = (((int32_t)(((int64_t)(a * lmul) * m) >> 32) + half) >> rsh) + y_zp;
                yr[i] = (int8_t)(v < qmin ? qmin : (v > qmax ? qmax : v));
            }
            continue;
        }
        for (i = j0; i < j1; ++i) {
            st(y, y_dtype, base + i,
               ddnd_rq_apply_gap8(&q, ld(x, x_dtype, base + i) - x_zp, y_zp, qmin, qmax));
        }
    }
}

/* ---- bilinear by integer factors other than 2 (upsample_bilinear; x2: the upsample2x kernels
 * above): ORT's float32 at power-of-two factors, then the gap8 sum ---------------------------- */

/* ORT's half-pixel taps of output index o (of s n) and their weights in 1/(2s): c = 2o + 1 - s
 * clamped to [0, 2s (n - 1)]; i1 = c / 2s, i2 = min(i1 + 1, n - 1); w1 = 2s - frac, w2 = frac,
 * or s and s when i1 == i2 (kernels.bilinear_taps). */
static void bilinear_taps_s(int32_t o, int32_t n, int32_t s, int32_t *i1, int32_t *i2,
                            int32_t *w1, int32_t *w2)
{
    const int32_t top = 2 * s * (n - 1);
    int32_t c = 2 * o + 1 - s;
    c = c < 0 ? 0 : (c > top ? top : c);
    *i1 = c / (2 * s);
    *i2 = *i1 + 1 < n ? *i1 + 1 : n - 1;
    if (*i1 == *i2) {
        *w1 = s;
        *w2 = s;
    } else {
        *w2 = c - 2 * s * *i1;
        *w1 = 2 * s - *w2;
    }
}

/* ORT's float32 DQ -> Resize -> Q at power-of-two factors emulated (kernels.upsample_bilinear):
 * ddnd_upsample2x_rows with weights k / (4 sh sw) and A from x (table NULL: A =
 * round_sig24(d in_mant)) or from the int64 table (read by memcpy: an L1 buffer at any 4-byte
 * boundary). Overflow: |A| < 2^40, |k A| <= 4 sh sw 2^40, sums < 4 sh sw 2^42 (sh sw <= 4096,
 * the lowering's bound): int64. */
static void upsample_bilinear_ort(const void *x, int32_t x_zp, const int64_t *table,
                                  int32_t in_min, int32_t in_mant, int32_t out_mant, int32_t exp,
                                  int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                  int32_t qmax, int32_t x_dtype, int32_t planes, int32_t band_h,
                                  int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                  int32_t y_row0, int32_t y_rows, void *y, int32_t y_dtype)
{
    const int32_t wo = sw * w;
    int32_t p, oy, ox, y1, y2, wy1, wy2, x1, x2, wx1, wx2;
    for (p = 0; p < planes; ++p) {
        const int64_t base = (int64_t)p * band_h * w;
        const int64_t obase = (int64_t)p * y_rows * wo;
        for (oy = oy0; oy < oy1; ++oy) {
            bilinear_taps_s(oy, h, sh, &y1, &y2, &wy1, &wy2);
            y1 -= row0;
            y2 -= row0;
            for (ox = 0; ox < wo; ++ox) {
                int64_t a[4], v;
                const int64_t at[4] = {base + (int64_t)y1 * w, base + (int64_t)y1 * w,
                                       base + (int64_t)y2 * w, base + (int64_t)y2 * w};
                int32_t k;
                bilinear_taps_s(ox, w, sw, &x1, &x2, &wx1, &wx2);
                for (k = 0; k < 4; ++k) {
                    const int32_t q = ld(x, x_dtype, at[k] + ((k & 1) ? x2 : x1));
                    if (table != NULL) {
                        memcpy(&a[k], table + (q - in_min), sizeof a[k]);
                    } else {
                        a[k] = ddnd_round_sig24((int64_t)(q - x_zp) * in_mant);
                    }
                }
                v = ddnd_round_sig24(ddnd_round_sig24((int64_t)(wy1 * wx1) * a[0]) +
                                     ddnd_round_sig24((int64_t)(wy1 * wx2) * a[1]));
                v = ddnd_round_sig24(v + ddnd_round_sig24((int64_t)(wy2 * wx1) * a[2]));
                v = ddnd_round_sig24(v + ddnd_round_sig24((int64_t)(wy2 * wx2) * a[3]));
                st(y, y_dtype, obase + (int64_t)(oy - y_row0) * wo + ox,
                   ddnd_sat(ddnd_f32_div_rint(v, out_mant, exp) + y_zp, qmin, qmax));
            }
        }
    }
}

void ddnd_upsample_bilinear(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                            int32_t exp, int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                            int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h, int32_t w,
                            void *y, int32_t y_dtype)
{
    upsample_bilinear_ort(x, x_zp, NULL, 0, in_mant, out_mant, exp, sh, sw, y_zp, qmin, qmax,
                          x_dtype, planes, h, w, 0, h, 0, sh * h, 0, sh * h, y, y_dtype);
}

void ddnd_upsample_bilinear_table(const void *x, const int64_t *table, int32_t in_min,
                                  int32_t out_mant, int32_t exp, int32_t sh, int32_t sw,
                                  int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                  int32_t planes, int32_t h, int32_t w, void *y, int32_t y_dtype)
{
    upsample_bilinear_ort(x, 0, table, in_min, 0, out_mant, exp, sh, sw, y_zp, qmin, qmax,
                          x_dtype, planes, h, w, 0, h, 0, sh * h, 0, sh * h, y, y_dtype);
}

void ddnd_upsample_bilinear_rows(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                                 int32_t exp, int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                 int32_t qmax, int32_t x_dtype, int32_t planes, int32_t band_h,
                                 int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                 int32_t y_row0, int32_t y_rows, void *y, int32_t y_dtype)
{
    upsample_bilinear_ort(x, x_zp, NULL, 0, in_mant, out_mant, exp, sh, sw, y_zp, qmin, qmax,
                          x_dtype, planes, band_h, w, row0, h, oy0, oy1, y_row0, y_rows, y,
                          y_dtype);
}

void ddnd_upsample_bilinear_table_rows(const void *x, const int64_t *table, int32_t in_min,
                                       int32_t out_mant, int32_t exp, int32_t sh, int32_t sw,
                                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                       int32_t planes, int32_t band_h, int32_t w, int32_t row0,
                                       int32_t h, int32_t oy0, int32_t oy1, int32_t y_row0,
                                       int32_t y_rows, void *y, int32_t y_dtype)
{
    upsample_bilinear_ort(x, 0, table, in_min, 0, out_mant, exp, sh, sw, y_zp, qmin, qmax,
                          x_dtype, planes, band_h, w, row0, h, oy0, oy1, y_row0, y_rows, y,
                          y_dtype);
}

/* d of element i of x: x - x_zp, or table[x - in_min] (table not NULL). */
DDND_BODY int32_t bilinear_d(const void *x, int32_t x_dtype, int32_t i, int32_t x_zp,
                             const int32_t *table, int32_t in_min)
{
    return table != NULL ? table[ld(x, x_dtype, i) - in_min] : ld(x, x_dtype, i) - x_zp;
}

DDND_BODY void upsample_bilinear_gap8_body(const void *x, int32_t x_zp, const int32_t *table,
                                           int32_t in_min, const ddnd_rq_t *q, int32_t sh,
                                           int32_t sw, int32_t y_zp, int32_t qmin, int32_t qmax,
                                           int32_t x_dtype, int32_t planes, int32_t band_h,
                                           int32_t w, int32_t row0, int32_t h, int32_t oy0,
                                           int32_t oy1, int32_t y_row0, int32_t y_rows, void *y,
                                           int32_t y_dtype)
{
    /* acc = sum of the four taps ky kx d (weights ky kx / (4 sh sw),
     * kernels.upsample_bilinear_gap8), d = x - x_zp or table[x - in_min]; y = requantize_gap8(acc)
     * + y_zp. Regrouped as acc = wx1 v[x1] + wx2 v[x2] with v[i] = wy1 d(row1[i]) + wy2 d(row2[i])
     * (the same integers), each input column's v made once per output row. A row's taps come
     * from bilinear_taps_s; its columns in three runs (c = 2 ox + 1 - sw, bilinear_taps):
     *   the left border, c < 0: the first sw / 2 outputs, taps (0, 1) weighted (2 sw, 0);
     *   input column i = 0 .. w - 2: sw outputs, frac f = f0 + 2j (j = 0 .. sw - 1, f0 = 1 for
     *     an even sw, 0 for an odd one), taps (i, i + 1) weighted (2 sw - f, f);
     *   the right border, c >= 2 sw (w - 1): the last sw - sw / 2 outputs, (w - 1, w - 1)
     *     weighted (sw, sw);
     * on both borders acc = 2 sw v[edge]. Overflow: |v| <= 2 sh max|d|, |acc| <= 4 sh sw max|d|
     * (both weights >= 0): 4 sh sw 2^16 (int16 x, sh sw <= 4096) or 2^30 (table, the lowering's
     * bound): int32. The constants of the requantization in a local copy (the int8 stores may
     * alias *q: kept in registers). */
    const ddnd_rq_t rq = *q;
    const int32_t wo = sw * w, two = 2 * sw, nl = sw / 2, f0 = 1 - (sw & 1);
    int32_t p, oy, i, j, y1, y2, wy1, wy2;
    for (p = 0; p < planes; ++p) {
        const int32_t base = p * band_h * w;
        const int32_t obase = p * y_rows * wo;
        for (oy = oy0; oy < oy1; ++oy) {
            int32_t r1, r2, ox = obase + (oy - y_row0) * wo, va, vb = 0, e;
            bilinear_taps_s(oy, h, sh, &y1, &y2, &wy1, &wy2);
            r1 = base + (y1 - row0) * w;
            r2 = base + (y2 - row0) * w;
            va = wy1 * bilinear_d(x, x_dtype, r1, x_zp, table, in_min) +
                 wy2 * bilinear_d(x, x_dtype, r2, x_zp, table, in_min);
            e = ddnd_rq_apply_gap8(&rq, two * va, y_zp, qmin, qmax);
            for (j = 0; j < nl; ++j) {
                st(y, y_dtype, ox++, e);
            }
            for (i = 0; i + 1 < w; ++i) {
                int32_t f = f0;
                vb = wy1 * bilinear_d(x, x_dtype, r1 + i + 1, x_zp, table, in_min) +
                     wy2 * bilinear_d(x, x_dtype, r2 + i + 1, x_zp, table, in_min);
                for (j = 0; j < sw; ++j) {
                    st(y, y_dtype, ox++,
                       ddnd_rq_apply_gap8(&rq, (two - f) * va + f * vb, y_zp, qmin, qmax));
                    f += 2;
                }
                va = vb;
            }
            e = ddnd_rq_apply_gap8(&rq, two * va, y_zp, qmin, qmax);
            for (j = nl; j < sw; ++j) {
                st(y, y_dtype, ox++, e);
            }
        }
    }
}

/* upsample_bilinear_gap8_body for int8 x and y and no table, on typed pointers: v[i] = wy1 x1[i]
 * + wy2 x2[i] - 2 sh x_zp (wy1 + wy2 = 2 sh), the same integers. form (a constant where this is
 * inlined): 1, the usual multiplier on a symmetric range (ddnd_rq_fast), whose requantization is
 * ddnd_rq_gap8's multiply branch in four instructions on the GAP8 (p.max to -(2^31 - 1), mulh,
 * p.addRN, p.clipr); 2, a power-of-two multiplier (1 / (4 sh sw) where the Resize keeps its
 * input's scale, as the QDQ files do, and 4 sh sw is a power of two): rq_even; 0, any other:
 * ddnd_rq_apply_gap8. The same integers in each. Overflow (rq_even): |acc| + 2^rsh <= 2^23. */
DDND_BODY void upsample_bilinear_s8_body(const int8_t *x, int32_t x_zp, const ddnd_rq_t *q,
                                         int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                         int32_t qmax, int32_t planes, int32_t band_h, int32_t w,
                                         int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                         int32_t y_row0, int32_t y_rows, int8_t *y, int32_t form)
{
    const ddnd_rq_t rq = *q;
    const int32_t wo = sw * w, two = 2 * sw, nl = sw / 2, f0 = 1 - (sw & 1), zs = 2 * sh * x_zp;
    const int32_t m = rq.m, rsh = -1 - rq.shift;
    int32_t p, oy, i, j, y1, y2, wy1, wy2;
    for (p = 0; p < planes; ++p) {
        for (oy = oy0; oy < oy1; ++oy) {
            const int8_t *a, *b;
            int8_t *o = y + (p * y_rows + oy - y_row0) * wo;
            int32_t va, e;
            bilinear_taps_s(oy, h, sh, &y1, &y2, &wy1, &wy2);
            a = x + (p * band_h + y1 - row0) * w;
            b = x + (p * band_h + y2 - row0) * w;
            va = wy1 * a[0] + wy2 * b[0] - zs;
            e = ddnd_rq_apply_gap8(&rq, two * va, y_zp, qmin, qmax);
            for (j = 0; j < nl; ++j) {
                *o++ = (int8_t)e;
            }
            for (i = 1; i < w; ++i) {
                const int32_t vb = wy1 * a[i] + wy2 * b[i] - zs;
                int32_t wa = two - f0, wb = f0;
                for (j = 0; j < sw; ++j) {
                    const int32_t acc = wa * va + wb * vb;
                    *o++ = (int8_t)(form == 1 ? ddnd_clip_sym(ddnd_rshift_rn(ddnd_mulh(ddnd_max_lim(acc), m), rsh) +
                                                              y_zp, qmax)
                                    : form == 2 ? rq_even(acc, rq.rsh, y_zp, qmin, qmax)
                                                : ddnd_rq_apply_gap8(&rq, acc, y_zp, qmin, qmax));
                    wa -= 2;
                    wb += 2;
                }
                va = vb;
            }
            e = ddnd_rq_apply_gap8(&rq, two * va, y_zp, qmin, qmax);
            for (j = nl; j < sw; ++j) {
                *o++ = (int8_t)e;
            }
        }
    }
}

void ddnd_upsample_bilinear_gap8_rows(const void *x, int32_t x_zp, const int32_t *table,
                                      int32_t in_min, int32_t multiplier, int32_t shift,
                                      int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                      int32_t qmax, int32_t x_dtype, int32_t planes,
                                      int32_t band_h, int32_t w, int32_t row0, int32_t h,
                                      int32_t oy0, int32_t oy1, int32_t y_row0, int32_t y_rows,
                                      void *y, int32_t y_dtype)
{
    const ddnd_rq_t q = ddnd_rq_make(multiplier, shift);
    if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8 && table == NULL &&
        ddnd_rq_fast(multiplier, shift, qmin, qmax)) {
        upsample_bilinear_s8_body((const int8_t *)x, x_zp, &q, sh, sw, y_zp, qmin, qmax, planes,
                                  band_h, w, row0, h, oy0, oy1, y_row0, y_rows, (int8_t *)y, 1);
    } else if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8 && table == NULL && q.even) {
        upsample_bilinear_s8_body((const int8_t *)x, x_zp, &q, sh, sw, y_zp, qmin, qmax, planes,
                                  band_h, w, row0, h, oy0, oy1, y_row0, y_rows, (int8_t *)y, 2);
    } else if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8 && table == NULL) {
        upsample_bilinear_s8_body((const int8_t *)x, x_zp, &q, sh, sw, y_zp, qmin, qmax, planes,
                                  band_h, w, row0, h, oy0, oy1, y_row0, y_rows, (int8_t *)y, 0);
    } else if (x_dtype == DDND_INT8 && y_dtype == DDND_INT8) {
        upsample_bilinear_gap8_body(x, 0, table, in_min, &q, sh, sw, y_zp, qmin, qmax,
                                    DDND_INT8, planes, band_h, w, row0, h, oy0, oy1, y_row0,
                                    y_rows, y, DDND_INT8);
    } else {
        upsample_bilinear_gap8_body(x, x_zp, table, in_min, &q, sh, sw, y_zp, qmin, qmax,
                                    x_dtype, planes, band_h, w, row0, h, oy0, oy1, y_row0,
                                    y_rows, y, y_dtype);
    }
}

/* The whole-tensor gap8 bilinear by (sh, sw): core's share is a run of (plane, output row) pairs. */
static void upsample_bilinear_gap8_share(const void *x, int32_t x_zp, const int32_t *table,
                                         int32_t in_min, int32_t multiplier, int32_t shift,
                                         int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                         int32_t qmax, int32_t x_dtype, int32_t planes,
                                         int32_t h, int32_t w, void *y, int32_t y_dtype,
                                         int32_t core, int32_t n_cores)
{
    const int32_t n = sh * h;
    int32_t u, e;
    ddnd_share(planes * n, 1, core, n_cores, &u, &e);
    while (u < e) {
        const int32_t pl = u / n, a = u - pl * n, b = e - pl * n < n ? e - pl * n : n;
        ddnd_upsample_bilinear_gap8_rows(
            (const uint8_t *)x + (int64_t)pl * h * w * dtype_bytes(x_dtype), x_zp, table, in_min,
            multiplier, shift, sh, sw, y_zp, qmin, qmax, x_dtype, 1, h, w, 0, h, a, b, 0, n,
            (uint8_t *)y + (int64_t)pl * n * sw * w * dtype_bytes(y_dtype), y_dtype);
        u += b - a;
    }
}

void ddnd_upsample_bilinear_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift,
                                 int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin, int32_t qmax,
                                 int32_t x_dtype, int32_t planes, int32_t h, int32_t w, void *y,
                                 int32_t y_dtype, int32_t core, int32_t n_cores)
{
    upsample_bilinear_gap8_share(x, x_zp, NULL, 0, multiplier, shift, sh, sw, y_zp, qmin, qmax,
                                 x_dtype, planes, h, w, y, y_dtype, core, n_cores);
}

void ddnd_upsample_bilinear_table_gap8(const void *x, const int32_t *table, int32_t in_min,
                                       int32_t multiplier, int32_t shift, int32_t sh, int32_t sw,
                                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                       int32_t planes, int32_t h, int32_t w, void *y,
                                       int32_t y_dtype, int32_t core, int32_t n_cores)
{
    upsample_bilinear_gap8_share(x, 0, table, in_min, multiplier, shift, sh, sw, y_zp, qmin,
                                 qmax, x_dtype, planes, h, w, y, y_dtype, core, n_cores);
}
