/* ddnd_arith.h: the rounding arithmetic of the sq8 scheme, in one place.
 *
 * Mirrors ddnd_deploy/intops/fixedpoint.py step for step. Header-only, C99, integer-only.
 *
 * A real multiplier M >= 0 is an int32 m in [2^30, 2^31) and a shift in [-31, 30] with
 * M = m * 2^(shift - 31) (m = 0: M = 0). Two roundings apply it (IntGraph.rounding):
 *
 * gap8 (the default, DDND_ROUNDING_ORT 0): 32-bit operands, one high multiply (mulh on rv32im),
 *     one rounding shift: y = acc M rounded half up exactly (half to even for a power-of-two M),
 *     for |acc| <= 2^31 - 1. ddnd_rq_make derives the constants once per multiplier (a kernel
 *     hoists it out of its loops: one ddnd_rq_t per output channel), ddnd_rq_gap8 applies them;
 *     the proof is at ddnd_rq_gap8 (and fixedpoint.multiply_gap8).
 * ort (DDND_ROUNDING_ORT 1): ONNX Runtime's float32 requantization, emulated in int64:
 *     y = round_half_even(round_sig24(round_sig24(acc) * m) / 2^(31 - shift)), bit-exact with
 *     ORT's integer kernels. Overflow: |acc| < 2^32 and m < 2^31 give |acc * m| < 2^63, plus a
 *     rounding term of at most 2^61 (right shift <= 62): the sum fits int64.
 *
 * ddnd_requantize (and ddnd_rq_apply) follow DDND_ROUNDING_ORT, which the emitted network
 * fixes in its ddnd_rounding.h (the template's default is gap8, or the compiler's
 * -DDDND_ROUNDING_ORT=1); ddnd_requantize_gap8 / ddnd_requantize_ort name one mode.
 * Every kernel states in its own comment why its accumulator stays in range.
 */
#ifndef DDND_ARITH_H
#define DDND_ARITH_H

#include <stdint.h>

#include "ddnd_rounding.h" /* DDND_ROUNDING_ORT: 0 gap8, 1 ort (written by ddnd-deploy emit) */
#if DDND_ROUNDING_ORT != 0 && DDND_ROUNDING_ORT != 1
#error "DDND_ROUNDING_ORT must be 0 (gap8 rounding) or 1 (ort rounding)"
#endif

/* Right shifts of negative values must be arithmetic (floor), as numpy's >> is. C99 leaves
 * this implementation-defined; every compiler we target (gcc, clang, the GAP SDK's gcc)
 * shifts arithmetically, and this check refuses one that does not. */
#if ((-1) >> 1) != -1
#error "ddnd needs an arithmetic right shift of negative integers"
#endif

/* x / 2^r rounded half to even, r >= 1: fixedpoint.round_shift_even.
 * (x + 2^(r-1) - 1 + ((x >> r) & 1)) >> r: the parity bit of the floor quotient turns an exact
 * tie up only when that quotient is odd; the added term is at most 2^(r-1). */
static inline int64_t ddnd_round_shift_even(int64_t x, int32_t r)
{
    return (x + (((int64_t)1 << (r - 1)) - 1 + ((x >> r) & 1))) >> r;
}

/* Clamp to [lo, hi]: fixedpoint.saturate. */
static inline int64_t ddnd_sat(int64_t x, int64_t lo, int64_t hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/* (x + 2^(r-1)) >> r for r >= 1: fixedpoint.round_shift. */
static inline int64_t ddnd_round_shift(int64_t x, int32_t r)
{
    return (x + ((int64_t)1 << (r - 1))) >> r;
}

/* Floor division of int64 (numpy's //) for a positive divisor; C's / truncates to zero. */
static inline int64_t ddnd_floordiv(int64_t a, int64_t b)
{
    int64_t q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}

/* floor(sqrt(n)), n >= 0, digit by digit: fixedpoint.isqrt. Its 32 iterations from bit 2^62
 * leave root 0 and rem n while bit > n, so they start here at the highest power of 4 <= n
 * (the same steps after it), in 32-bit words when n < 2^32. One copy per file (not inlined: the rows' kernels call it once
 * a row). */
#if defined(__GNUC__)
__attribute__((noinline, unused))
#endif
static int64_t ddnd_isqrt(int64_t n)
{
    int64_t rem = n, root = 0, bit = (int64_t)1 << 62;
    if (n >= 0 && (n >> 32) == 0) {  /* in 32-bit words: root < 2^16, root + bit < 2^32 */
        uint32_t r32 = (uint32_t)n, o32 = 0, b32 = (uint32_t)1 << 30;
        while (b32 > r32 && b32 != 0) {
            b32 >>= 2;
        }
        for (; b32 != 0; b32 >>= 2) {
            if (r32 >= o32 + b32) {
                r32 -= o32 + b32;
                o32 = (o32 >> 1) + b32;
            } else {
                o32 >>= 1;
            }
        }
        return o32;
    }
    while (bit > rem && bit != 0) {
        bit >>= 2;
    }
    for (; bit != 0; bit >>= 2) {
        const int64_t trial = root + bit;
        if (rem >= trial) {
            rem -= trial;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
    }
    return root;
}

/* round(2^bits / v) for v >= 1: fixedpoint.reciprocal (v >= 1, bits <= 62). The dividend is
 * positive, so C's truncating division is the floor (one division, no remainder). */
static inline int64_t ddnd_reciprocal(int64_t v, int32_t bits)
{
    return (((int64_t)1 << bits) + (v >> 1)) / v;
}

/* ---- float32 emulation (fixedpoint.py's bit_length, round_sig24, f32_div_rint) ----------
 * ONNX Runtime runs Resize and QLinearAdd in float32; operands that are integer multiples of
 * one power of two make each float operation an exact integer operation followed by rounding
 * to 24 significant bits, half to even. */

/* Significant bits of a >= 0 (0 for 0), by a 6-step binary search. */
static inline int32_t ddnd_bit_length(int64_t a)
{
#if defined(__GNUC__)
    return a == 0 ? 0 : 64 - __builtin_clzll((unsigned long long)a);
#else
    int32_t len = 0, sh;
    for (sh = 32; sh > 0; sh >>= 1) {
        if ((a >> sh) > 0) {
            a >>= sh;
            len += sh;
        }
    }
    return len + (a > 0);
#endif
}

/* x rounded to 24 significant bits, half to even (|x| < 2^62): float32 rounding. */
static inline int64_t ddnd_round_sig24(int64_t x)
{
    const int64_t a = x < 0 ? -x : x;
    int32_t r;
    int64_t y;
    if (a < ((int64_t)1 << 24)) {
        return x;
    }
    r = ddnd_bit_length(a) - 24;
    y = ddnd_round_shift_even(a, r) << r;
    return x < 0 ? -y : y;
}

/* rint(float32(v 2^exp / out_mant)) for v with <= 24 significant bits, out_mant in
 * [2^23, 2^24): v = mv 2^ev, mv in [2^23, 2^24); qq = floor(mv 2^26 / out_mant) in
 * [2^25, 2^27) is rounded to 24 bits with the remainder as sticky bit (a float32 division),
 * then m 2^(r - 26 + ev + exp) half to even to an integer. mv 2^26 < 2^50; m << 37 < 2^62. */
static inline int64_t ddnd_f32_div_rint(int64_t v, int32_t out_mant, int32_t exp)
{
    const int64_t a = v < 0 ? -v : v;
    int32_t len, r, e2;
    int64_t mv, num, qq, rem, m, y;
    if (a == 0) {
        return 0;
    }
    len = ddnd_bit_length(a);
    mv = len <= 24 ? a << (24 - len) : a >> (len - 24);
    num = mv << 26;
    qq = num / out_mant;
    rem = num - qq * out_mant;
    r = ddnd_bit_length(qq) - 24;
    m = qq >> r;
    if (((qq >> (r - 1)) & 1) && ((qq & (((int64_t)1 << (r - 1)) - 1)) != 0 || rem != 0 || (m & 1))) {
        m += 1;
    }
    e2 = r - 26 + (len - 24) + exp;
    y = e2 >= 0 ? m << (e2 > 37 ? 37 : e2) : ddnd_round_shift_even(m, -e2 > 40 ? 40 : -e2);
    return v < 0 ? -y : y;
}

/* rint(float32(float32(acc) * M)), M = m 2^(shift - 31): ORT's float32 requantization,
 * fixedpoint.multiply_by_quantized_multiplier. |acc| < 2^32, m < 2^31: product < 2^63. */
static inline int64_t ddnd_mul_q31(int64_t acc, int32_t m, int32_t shift)
{
    return ddnd_round_shift_even(ddnd_round_sig24(ddnd_round_sig24(acc) * (int64_t)m), 31 - shift);
}

/* The ort requantization: ddnd_mul_q31, + zero point, saturated (fixedpoint.requantize "ort"). */
static inline int32_t ddnd_requantize_ort(int64_t acc, int32_t m, int32_t shift, int32_t zp,
                                          int32_t qmin, int32_t qmax)
{
    return (int32_t)ddnd_sat(ddnd_mul_q31(acc, m, shift) + zp, qmin, qmax);
}

/* ---- the gap8 requantization ------------------------------------------------------------ */

#define DDND_INT32_LIM 2147483647 /* gap8 accumulators are clamped to [-DDND_INT32_LIM, ...] */

/* One multiplier's constants (fixedpoint.gap8_params), made once by ddnd_rq_make. */
typedef struct {
    int32_t m;     /* the multiplier (0: M = 0) */
    int32_t shift; /* its shift (the ort rounding uses m and shift) */
    int32_t lim;   /* gap8: |acc| clamp, 2^(30 - lsh) or 2^31 - 1 */
    int32_t lmul;  /* gap8: 2^lsh */
    int32_t rsh;   /* gap8: the rounding shift, in [1, 31] */
    int32_t even;  /* gap8: 1 for a power-of-two M = 2^-rsh <= 1/2 (ties to even, no multiply) */
} ddnd_rq_t;

/* The constants of (m, shift): s = min(shift, 27), lsh = max(0, s + 2), rsh = lsh - 1 - s,
 * lim = lsh > 0 ? 2^(30 - lsh) : 2^31 - 1; m = 2^30 with shift <= 0 (M = 2^(shift - 1)) is
 * even, rsh = 1 - shift (a shift past 31 rounds everything to 0: m = 0 instead). */
static inline ddnd_rq_t ddnd_rq_make(int32_t m, int32_t shift)
{
    ddnd_rq_t q;
    const int32_t s = shift > 27 ? 27 : shift;
    const int32_t lsh = s + 2 > 0 ? s + 2 : 0;
    q.m = m;
    q.shift = shift;
    q.lim = lsh > 0 ? (int32_t)1 << (30 - lsh) : DDND_INT32_LIM;
    q.lmul = (int32_t)1 << lsh;
    q.rsh = lsh - 1 - s;
    q.even = 0;
    if (m == (int32_t)1 << 30 && shift <= 0) {
        if (1 - shift > 31) {
            q.m = 0; /* |acc| 2^-32 < 1/2: every result is 0 (the general path gives 0) */
        } else {
            q.even = 1;
            q.rsh = 1 - shift;
        }
    }
    return q;
}

/* acc M rounded, for |acc| <= 2^31 - 1 (acc = -2^31 acts as -(2^31 - 1)): fixedpoint.multiply_gap8.
 *   a  = clamp(acc, -lim, lim);  hi = floor(a 2^lsh m / 2^32) (one mulh);  y = (hi + 2^(rsh-1)) >> rsh
 * Ranges: rsh in [1, 30]; |a 2^lsh| <= 2^30 (lsh > 0) or <= 2^31 - 1 (lsh = 0); m < 2^31, so
 * |hi| <= 2^30 and hi + 2^(rsh - 1) < 2^31: all int32.
 * Exactness: 32 - lsh + rsh = 31 - s, so X = a m 2^lsh / 2^32 = a M' 2^rsh (M' = m 2^(s-31)) and,
 * 2^(rsh-1) being an integer, y = floor((floor(X) + 2^(rsh-1)) / 2^rsh) = floor(X / 2^rsh + 1/2)
 * = floor(a M' + 1/2) (floor(floor(z) / n) = floor(z / n) for integer n >= 1): the high word's
 * floor loses nothing, y is a M' rounded half up.
 * The clamps change nothing while |acc M| <= 2^27: with shift <= 27 and lsh > 0,
 * M >= 2^(shift - 1) = 2^(lsh - 3), so |acc| > 2^(30 - lsh) means |acc M| > 2^27; shift > 27 means
 * M >= 2^27, so only acc = 0 qualifies (and gives 0). Past 2^27 both the exact and the computed
 * product (>= 2^26 in magnitude, same sign) lie far outside any 8- or 16-bit output range with
 * its zero point: the saturated result of ddnd_rq_apply is the exactly rounded one, every acc.
 * even: floor(acc / 2^rsh) plus the round-half-to-even carry, from the remainder and the
 * parity, in 32 bits (rem + 1 <= 2^31 as uint32): fixedpoint.round_shift_even, exactly. */
static inline int32_t ddnd_rq_gap8(const ddnd_rq_t *q, int32_t acc)
{
    if (q->even) {
        const int32_t fl = acc >> q->rsh;
        const uint32_t rem = (uint32_t)acc & (((uint32_t)1 << q->rsh) - 1u);
        const uint32_t half = (uint32_t)1 << (q->rsh - 1);
        return fl + (int32_t)(rem + ((uint32_t)fl & 1u) > half);
    } else {
        const int32_t a = acc > q->lim ? q->lim : (acc < -q->lim ? -q->lim : acc);
        const int32_t hi = (int32_t)(((int64_t)(a * q->lmul) * q->m) >> 32);
        return (hi + ((int32_t)1 << (q->rsh - 1))) >> q->rsh;
    }
}

/* The gap8 requantization of an int32 accumulator: ddnd_rq_gap8 + zp, saturated. */
static inline int32_t ddnd_rq_apply_gap8(const ddnd_rq_t *q, int32_t acc, int32_t zp,
                                         int32_t qmin, int32_t qmax)
{
    const int32_t y = ddnd_rq_gap8(q, acc) + zp;  /* |y| <= 2^30 + |zp|: int32 */
    return y < qmin ? qmin : (y > qmax ? qmax : y);
}

/* The int64 accumulator of the generic kernels, saturated to the gap8 int32 (the lowering
 * proves |acc| <= 2^31 - 1 for every node it lowers with gap8; the clamp keeps C and numpy equal
 * for any input). */
static inline int32_t ddnd_acc32(int64_t acc)
{
    return acc > DDND_INT32_LIM ? DDND_INT32_LIM
                                : (acc < -DDND_INT32_LIM ? -DDND_INT32_LIM : (int32_t)acc);
}

/* The gap8 requantization (fixedpoint.requantize_gap8). */
static inline int32_t ddnd_requantize_gap8(int64_t acc, int32_t m, int32_t shift, int32_t zp,
                                           int32_t qmin, int32_t qmax)
{
    const ddnd_rq_t q = ddnd_rq_make(m, shift);
    return ddnd_rq_apply_gap8(&q, ddnd_acc32(acc), zp, qmin, qmax);
}

/* ---- the network's rounding, chosen once --------------------------------------------------
 * The one place that reads DDND_ROUNDING_ORT for the requantization: every kernel calls these
 * three and none asks which rounding it is built in (the ort-only float32 LayerNorm,
 * ddnd_kernels_f32.c, is compiled in ort builds alone).
 *   ddnd_requantize  requantize an int64 accumulator, + output zero point, saturated
 *                    (fixedpoint.requantize);
 *   ddnd_rq_apply    the same with the constants made once (ddnd_rq_make): the per-channel form;
 *   ddnd_rq_usual_m  whether (m, shift) is the usual multiplier ddnd_rq_fast names, any range;
 *   ddnd_rq_fast     whether a kernel's fast path applies, which inlines ddnd_rq_gap8 for the usual
 *                    multiplier (M < 1/2, not a power of two: shift in [-31, -2], m != 2^30) on a
 *                    two's-complement range [-(qmax + 1), qmax]; never in an ort build, where the
 *                    constant 0 removes the fast path at compile time. */
#if DDND_ROUNDING_ORT
static inline int32_t ddnd_requantize(int64_t acc, int32_t m, int32_t shift, int32_t zp,
                                      int32_t qmin, int32_t qmax)
{
    return ddnd_requantize_ort(acc, m, shift, zp, qmin, qmax);
}

static inline int32_t ddnd_rq_apply(const ddnd_rq_t *q, int32_t acc, int32_t zp, int32_t qmin,
                                    int32_t qmax)
{
    return ddnd_requantize_ort(acc, q->m, q->shift, zp, qmin, qmax);
}

static inline int32_t ddnd_rq_fast(int32_t m, int32_t shift, int32_t qmin, int32_t qmax)
{
    (void)m, (void)shift, (void)qmin, (void)qmax;
    return 0;
}

static inline int32_t ddnd_rq_usual_m(int32_t m, int32_t shift)
{
    (void)m, (void)shift;
    return 0;
}
#else
static inline int32_t ddnd_requantize(int64_t acc, int32_t m, int32_t shift, int32_t zp,
                                      int32_t qmin, int32_t qmax)
{
    return ddnd_requantize_gap8(acc, m, shift, zp, qmin, qmax);
}

static inline int32_t ddnd_rq_apply(const ddnd_rq_t *q, int32_t acc, int32_t zp, int32_t qmin,
                                    int32_t qmax)
{
    return ddnd_rq_apply_gap8(q, acc, zp, qmin, qmax);
}

/* The usual multiplier alone (any clamp range): ddnd_rq_fast without its range condition. */
static inline int32_t ddnd_rq_usual_m(int32_t m, int32_t shift)
{
    return shift <= -2 && shift >= -31 && m != (int32_t)1 << 30;
}

static inline int32_t ddnd_rq_fast(int32_t m, int32_t shift, int32_t qmin, int32_t qmax)
{
    return ddnd_rq_usual_m(m, shift) && qmin == -qmax - 1;
}
#endif

/* (m, t) with v ~ m 2^t, m in [2^30, 2^31), for 1 <= v < 2^62: exact when v < 2^31, else
 * rounded half up (a carry to 2^31 becomes 2^30, t + 1): fixedpoint.normalize31. */
static inline int32_t ddnd_normalize31(int64_t v, int32_t *t)
{
    const int32_t sh = ddnd_bit_length(v) - 31;
    int64_t m;
    if (sh <= 0) {
        *t = sh;
        return (int32_t)(v << -sh);
    }
    m = (v + ((int64_t)1 << (sh - 1))) >> sh;
    if (m == (int64_t)1 << 31) {
        *t = sh + 1;
        return (int32_t)1 << 30;
    }
    *t = sh;
    return (int32_t)m;
}

/* The multiplier (m, shift) of v 2^e times M = m 2^(shift - 31), 0 <= v < 2^62, once per row:
 * fixedpoint.compose_multiplier (64-bit work outside the element loops). */
static inline ddnd_rq_t ddnd_compose_multiplier(int64_t v, int32_t e, int32_t m, int32_t shift)
{
    int32_t tv, tp, mp, sh;
    if (v <= 0 || m <= 0) {
        return ddnd_rq_make(0, 0);
    }
    mp = ddnd_normalize31((int64_t)ddnd_normalize31(v, &tv) * m, &tp);
    sh = tv + tp + e + shift;
    if (sh < -31) {
        return ddnd_rq_make(0, 0);
    }
    return ddnd_rq_make(mp, sh > 30 ? 30 : sh);
}

#if defined(__GNUC__)
/* A word that may alias any object (the copies move int8 tensors by 32-bit words). */
typedef uint32_t __attribute__((__may_alias__)) ddnd_word_t;
#define DDND_WORDS 1
#define DDND_COPY_FN static __attribute__((unused))
#else
#define DDND_COPY_FN static
#endif

/* Copy n bytes (dst and src do not overlap): by 32-bit words where both are equally
 * aligned, else byte by byte. The GAP8's libc memcpy (and picolibc's on rv32) moves one
 * byte a step. */
DDND_COPY_FN void ddnd_copy_bytes(void *dst, const void *src, int32_t n)
{
    uint8_t *d = (uint8_t *)dst;
    const uint8_t *s = (const uint8_t *)src;
#if defined(DDND_WORDS)
    if ((((uintptr_t)d ^ (uintptr_t)s) & 3u) == 0) {
        for (; n > 0 && ((uintptr_t)d & 3u) != 0; --n) {
            *d++ = *s++;
        }
        for (; n >= 16; n -= 16, d += 16, s += 16) {
            const ddnd_word_t w0 = ((const ddnd_word_t *)(const void *)s)[0];
            const ddnd_word_t w1 = ((const ddnd_word_t *)(const void *)s)[1];
            const ddnd_word_t w2 = ((const ddnd_word_t *)(const void *)s)[2];
            const ddnd_word_t w3 = ((const ddnd_word_t *)(const void *)s)[3];
            ((ddnd_word_t *)(void *)d)[0] = w0;
            ((ddnd_word_t *)(void *)d)[1] = w1;
            ((ddnd_word_t *)(void *)d)[2] = w2;
            ((ddnd_word_t *)(void *)d)[3] = w3;
        }
        for (; n >= 4; n -= 4, d += 4, s += 4) {
            *(ddnd_word_t *)(void *)d = *(const ddnd_word_t *)(const void *)s;
        }
    }
#endif
    for (; n >= 4; n -= 4, d += 4, s += 4) {
        const uint8_t b0 = s[0], b1 = s[1], b2 = s[2], b3 = s[3];
        d[0] = b0;
        d[1] = b1;
        d[2] = b2;
        d[3] = b3;
    }
    for (; n > 0; --n) {
        *d++ = *s++;
    }
}

#endif /* DDND_ARITH_H */
