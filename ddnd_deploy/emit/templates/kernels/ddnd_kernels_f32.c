/* ddnd_kernels_f32.c: the one kernel with floats, ORT's float32 DequantizeLinear ->
 * LayerNormalization -> QuantizeLinear (the ort form; quant/kernels.py layernorm_f32).
 *
 * It exists only in ort builds (DDND_ROUNDING_ORT 1, fixed by the emitted ddnd_rounding.h): a
 * gap8 build compiles this file to nothing, so its inference path has no float. float32
 * arithmetic in ORT's order, which C's float operations are on every target: SSE on the host,
 * libgcc's soft float on rv32imc and the GAP8 (no FPU: slow). The builds pass -ffp-contract=off
 * so that no a * b + c becomes a fused multiply-add; the fmas ORT does are fma_f32, the square
 * root is sqrt_f32: neither needs libm.
 */
#include "ddnd_kernels.h"

#include <string.h>

#include "ddnd_rounding.h"

#if DDND_ROUNDING_ORT

/* Element i of a tensor of the given type (ddnd_kernels.c's ld and st). */
static int32_t ld(const void *p, int32_t dtype, int64_t i)
{
    switch (dtype) {
    case DDND_UINT8: return ((const uint8_t *)p)[i];
    case DDND_INT16: return ((const int16_t *)p)[i];
    case DDND_INT32: return ((const int32_t *)p)[i];
    default: return ((const int8_t *)p)[i];
    }
}

static void st(void *p, int32_t dtype, int64_t i, int64_t v)
{
    switch (dtype) {
    case DDND_UINT8: ((uint8_t *)p)[i] = (uint8_t)v; break;
    case DDND_INT16: ((int16_t *)p)[i] = (int16_t)v; break;
    case DDND_INT32: ((int32_t *)p)[i] = (int32_t)v; break;
    default: ((int8_t *)p)[i] = (int8_t)v; break;
    }
}

static float f32_of(int32_t bits)
{
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

/* float32(a b + c) rounded once: the product is exact in double, s + e == p + c exactly
 * (TwoSum), s rounded to odd (last bit set when e != 0) then to float is the correctly
 * rounded result (53 >= 24 + 2). s == 0 implies e == 0. */
static float fma_f32(float a, float b, float c)
{
    const double p = (double)a * (double)b;
    double s = p + (double)c;
    const double bb = s - p;
    const double e = (p - (s - bb)) + ((double)c - bb);
    uint64_t u;
    memcpy(&u, &s, sizeof u);
    if (e != 0.0 && (u & 1u) == 0) {
        u = ((e > 0.0) == (s > 0.0)) ? u + 1 : u - 1;
        memcpy(&s, &u, sizeof s);
    }
    return (float)s;
}

/* The correctly rounded float32 square root of v >= 0 (finite), in integers: v = m 2^e with
 * m < 2^25 and e even, r = isqrt(m 2^26) (25 or 26 bits, remainder rem) rounded to 24 bits
 * half to even with the remainder as sticky bit (a square root is never a tie). */
static float sqrt_f32(float v)
{
    uint32_t u, m, out;
    int32_t e, k;
    uint64_t big, rem, root = 0, bit = (uint64_t)1 << 50, q;
    float f;
    memcpy(&u, &v, sizeof u);
    if ((u & 0x7fffffffu) == 0 || (u >> 31)) {
        return 0.0f * v;   /* +-0 (negative inputs do not occur: a variance plus epsilon) */
    }
    e = (int32_t)((u >> 23) & 0xffu);
    m = u & 0x7fffffu;
    if (e == 0) {          /* subnormal */
        e = -149;
        while (m < (1u << 23)) {
            m <<= 1;
            --e;
        }
    } else {
        m |= 1u << 23;
        e -= 150;
    }
    if (e & 1) {
        m <<= 1;
        --e;
    }
    big = (uint64_t)m << 26;
    rem = big;
    while (bit > big) {
        bit >>= 2;
    }
    while (bit) {
        if (rem >= root + bit) {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    k = root >= ((uint64_t)1 << 25) ? 2 : 1;
    q = root >> k;
    if (((root >> (k - 1)) & 1u) &&
        ((root & (((uint64_t)1 << (k - 1)) - 1)) != 0 || rem != 0 || (q & 1u))) {
        ++q;
    }
    if (q == ((uint64_t)1 << 24)) {
        q >>= 1;
        ++k;
    }
    out = ((uint32_t)(e / 2 - 13 + k + 150) << 23) | ((uint32_t)q & 0x7fffffu);
    memcpy(&f, &out, sizeof f);
    return f;
}

/* ORT's QuantizeLinear: rint(v / s) half to even, + zp, saturated (clamping before rounding
 * is the same for integer bounds; |q| <= 2^17, so q - trunc(q) is exact). */
static int32_t quantize_f32(float v, float s, int32_t zp, int32_t qmin, int32_t qmax)
{
    const float lo = (float)(qmin - zp), hi = (float)(qmax - zp);
    float q = v / s, frac;
    int32_t i;
    q = q > lo ? q : lo;   /* a NaN becomes lo (not reached: epsilon > 0) */
    q = q < hi ? q : hi;
    i = (int32_t)q;
    frac = q - (float)i;
    if (frac > 0.5f || (frac == 0.5f && (i & 1))) {
        ++i;
    } else if (frac < -0.5f || (frac == -0.5f && (i & 1))) {
        --i;
    }
    return i + zp;
}

void ddnd_layernorm_f32(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                        const int32_t *scales, int32_t y_zp, int32_t qmin, int32_t qmax,
                        int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype,
                        int32_t core, int32_t n_cores)
{
    /* scales: bits of s_x, s_y, epsilon. Per row: mean from four double lanes ((l0 + l2) +
     * (l1 + l3), then the c % 4 tail); variance from eight float lanes of fma(d, d, lane)
     * (((l0 + l4) + (l2 + l6)) + ((l1 + l5) + (l3 + l7))), then the c % 8 tail: its first
     * four terms (when it has four) var + d * d, the rest fma(d, d, var); inv = 1 / sqrt(var /
     * c + eps); y = fma((x - mean) inv, gamma, beta), quantized. */
    const float s_x = f32_of(scales[0]), s_y = f32_of(scales[1]), eps = f32_of(scales[2]);
    const int32_t c4 = c / 4 * 4, c8 = c / 8 * 8, split = c8 + (c - c8) / 4 * 4;
    int32_t r, i, j, r0, r1, j0, j1;
    ddnd_share_rows(rows, c, core, n_cores, &r0, &r1, &j0, &j1);
    for (r = r0; r < r1; ++r) {
        const int32_t base = r * c;
        double lane[4] = {0.0, 0.0, 0.0, 0.0}, dsum;
        float v[8] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
        float mean, var, inv;
        for (i = 0; i < c4; i += 4) {
            for (j = 0; j < 4; ++j) {
                lane[j] += (double)((float)(ld(x, x_dtype, base + i + j) - x_zp) * s_x);
            }
        }
        dsum = (lane[0] + lane[2]) + (lane[1] + lane[3]);
        for (i = c4; i < c; ++i) {
            dsum += (double)((float)(ld(x, x_dtype, base + i) - x_zp) * s_x);
        }
        mean = (float)(dsum / (double)c);
        for (i = 0; i < c8; i += 8) {
            for (j = 0; j < 8; ++j) {
                const float d = (float)(ld(x, x_dtype, base + i + j) - x_zp) * s_x - mean;
                v[j] = fma_f32(d, d, v[j]);
            }
        }
        var = ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]));
        for (i = c8; i < c; ++i) {
            const float d = (float)(ld(x, x_dtype, base + i) - x_zp) * s_x - mean;
            if (i < split) {
                const float dd = d * d;
                var = var + dd;
            } else {
                var = fma_f32(d, d, var);
            }
        }
        inv = 1.0f / sqrt_f32(var / (float)c + eps);
        for (i = j0; i < j1; ++i) {
            const float t = ((float)(ld(x, x_dtype, base + i) - x_zp) * s_x - mean) * inv;
            st(y, y_dtype, base + i,
               quantize_f32(fma_f32(t, f32_of(gamma[i]), f32_of(beta[i])), s_y, y_zp, qmin, qmax));
        }
    }
}

#else

typedef int ddnd_kernels_f32_gap8_build;   /* ISO C: no empty translation unit */

#endif /* DDND_ROUNDING_ORT */
