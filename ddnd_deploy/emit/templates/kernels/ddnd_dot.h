/* ddnd_dot.h: the int8 dot-product engine under the fast kernels (ddnd_kernels_fast.h),
 * header-only: the core split, requantize-and-store, 2x2 register-blocked dot products.
 *
 * The scheme of the fast paths, which ddnd_kernels_fast.h implements:
 *
 * Each kernel computes exactly the accumulator of its generic twin in ddnd_kernels.c (and of
 * quant/kernels.py) and requantizes it with the same single rounding (ddnd_requantize); only
 * the loop nest is specialised, so the output is bit-identical. What the emitter
 * (emit/calls.py) chooses at code-generation time:
 *   - element types: int8 input, int8 (_y8) or int16 (_y16) output; other types take the
 *     generic kernels;
 *   - the input zero point is folded into the bias: the oracle's acc = bias + sum over the
 *     taps inside the image of w (x - x_zp) equals bias_fold + sum over all taps of w x~, with
 *     bias_fold = bias - x_zp sum(w) (int64 at emit time, checked to fit int32) and x~ = x
 *     inside the image and x_zp on padded taps (so a padded tap adds w x_zp - w x_zp = 0);
 *   - weight rows are zero-padded to k_pad, a multiple of DDND_KALIGN (zero weights add 0);
 *     matmul weights are transposed to (n, k_pad) rows.
 * The dot products then run on raw int8 x int8 in int32 (DDND_SDOT4 on the GAP8).
 *
 * Parallelism: every kernel takes (core, n_cores) and writes only its slice of the output
 * (output rows for conv/matmul, channels for dwconv); the slices cover the output exactly
 * once whatever n_cores is, so the result does not depend on the split. scratch is the
 * calling core's own buffer of 2 * k_pad bytes (im2col columns).
 */
#ifndef DDND_DOT_H
#define DDND_DOT_H

#include <stddef.h>
#include <stdint.h>

#include "ddnd_arith.h"
#include "ddnd_port.h"

#if !defined(DDND_DOT_BY4) && defined(__SSE2__) && !defined(DDND_NO_SIMD)
#include <emmintrin.h>
#include <string.h>
#define DDND_DOT_SSE2 1 /* x86 hosts: ddnd_dot4x2 by SSE2 intrinsics (exact integer sums) */
#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__)) && !defined(DDND_NO_AVX2)
#include <immintrin.h>
#define DDND_DOT_AVX2 1 /* and by AVX2 where the CPU has it (run-time check, same bits) */
#if !defined(DDND_NO_VNNI) && (defined(__clang__) || __GNUC__ >= 11)
#define DDND_DOT_VNNI 1 /* and by VNNI's vpdpbusd where the CPU has it (run-time check, same bits) */
#endif
#endif
#endif

#define DDND_KALIGN 16 /* weight rows and im2col columns are padded to a multiple of this */
#define DDND_JBLOCK 32 /* output columns accumulated together in matmul_act */

#if defined(__GNUC__)
#define DDND_INLINE static inline __attribute__((always_inline))
#else
#define DDND_INLINE static inline
#endif

/* The fast kernels' entry points: one copy each (the generated layers call them from many
 * tile variants; inlining them there would multiply the code in L2). */
#if defined(__GNUC__)
#define DDND_KERNEL static __attribute__((noinline, noclone, unused))
#else
#define DDND_KERNEL static
#endif

/* The length of the dot products over rows of k bytes zero-padded to k_pad: k rounded up
 * to 4 where they go 4 bytes a step (the zero bytes past it add nothing), else k_pad (the
 * vectorised loops take multiples of DDND_KALIGN). Rows stay k_pad apart. */
#if defined(DDND_DOT_BY4)
#define DDND_KDOT(k, k_pad) (((k) + 3) / 4 * 4)
#else
#define DDND_KDOT(k, k_pad) (k_pad)
#endif

/* [*begin, *end): core's share of n items split into n_cores nearly equal runs. */
static inline void ddnd_split(int32_t n, int32_t core, int32_t n_cores, int32_t *begin,
                              int32_t *end)
{
    const int32_t chunk = (n + n_cores - 1) / n_cores;
    *begin = core * chunk < n ? core * chunk : n;
    *end = *begin + chunk < n ? *begin + chunk : n;
}

/* [*lo, *hi): the outputs whose window (span = (k - 1) dilation) lies inside 0 .. n_in - 1. */
static inline void ddnd_interior(int32_t n_out, int32_t n_in, int32_t stride, int32_t pad,
                                 int32_t span, int32_t *lo, int32_t *hi)
{
    const int32_t last = n_in - 1 - span + pad;
    *lo = (pad + stride - 1) / stride;
    *hi = last < 0 ? *lo : last / stride + 1;
    *hi = *hi > n_out ? n_out : *hi;
    *lo = *lo > *hi ? *hi : *lo;
}

/* Store the requantized v as int8 or int16 (out16 is a constant once inlined); with a table
 * (an activation fused into this layer, fold_tables.fuse_output_tables), the stored value is
 * lut0[v]: lut0 is the table's entry for v = 0 (table - qmin, v being in [qmin, qmax]). */
DDND_INLINE void ddnd_put(void *y, int64_t i, int32_t out16, int32_t v, const int8_t *lut0)
{
    if (lut0 != NULL) {
        v = lut0[v];
    }
    if (out16) {
        ((int16_t *)y)[i] = (int16_t)v;
    } else {
        ((int8_t *)y)[i] = (int8_t)v;
    }
}


/* s = {c0.w0, c0.w1, c1.w0, c1.w1} over k int8 (k a multiple of DDND_KALIGN).
 * Overflow: |x w| <= 128 * 128 = 2^14, so k terms stay below 2^31 for k < 2^17 (the emitter
 * takes this path only for k_pad <= 2^16). */
DDND_INLINE void ddnd_dot2x2(const int8_t *c0, const int8_t *c1, const int8_t *w0,
                             const int8_t *w1, int32_t k, int32_t s[4])
{
    int32_t s00 = 0, s01 = 0, s10 = 0, s11 = 0;
#if defined(DDND_TARGET_GAP8)
    int32_t i;
    for (i = 0; i < k; i += 4) {
        s00 = DDND_SDOT4(s00, c0 + i, w0 + i);
        s01 = DDND_SDOT4(s01, c0 + i, w1 + i);
        s10 = DDND_SDOT4(s10, c1 + i, w0 + i);
        s11 = DDND_SDOT4(s11, c1 + i, w1 + i);
    }
#elif defined(DDND_DOT_BY4)
    /* scalar RISC-V: each byte loaded once for its two products */
    int32_t i;
    for (i = 0; i < k; ++i) {
        const int32_t a0 = c0[i], a1 = c1[i], b0 = w0[i], b1 = w1[i];
        s00 += a0 * b0;
        s01 += a0 * b1;
        s10 += a1 * b0;
        s11 += a1 * b1;
    }
#else
    /* n is k, spelled so that gcc -O2 sees a multiple of 16 and vectorises the whole loop */
    const uint32_t n = ((uint32_t)k / DDND_KALIGN) * DDND_KALIGN;
    uint32_t j;
    for (j = 0; j < n; ++j) {
        const int32_t a0 = c0[j], a1 = c1[j], b0 = w0[j], b1 = w1[j];
        s00 += a0 * b0;
        s01 += a0 * b1;
        s10 += a1 * b0;
        s11 += a1 * b1;
    }
#endif
    s[0] = s00;
    s[1] = s01;
    s[2] = s10;
    s[3] = s11;
}

/* s = {c0.w0, c1.w0}: the odd last weight row. Overflow as ddnd_dot2x2. */
DDND_INLINE void ddnd_dot2x1(const int8_t *c0, const int8_t *c1, const int8_t *w0, int32_t k,
                             int32_t s[2])
{
    int32_t s0 = 0, s1 = 0;
#if defined(DDND_TARGET_GAP8)
    /* a hardware loop of k / 4 steps: 3 p.lw and 2 pv.sdotsp.b (end offset (4 * 4 + 4) / 2) */
    uint32_t a0, a1, b0;
    const uint32_t steps = (uint32_t)k >> 2;
    __asm__ volatile(
        ".option push\n.option norvc\n"
        ".insn i 0x7B, 4, x0, %[n], 10\n"
        ".insn i 0x0B, 2, %[b0], 4(%[w])\n"
        ".insn i 0x0B, 2, %[a0], 4(%[c0])\n"
        ".insn i 0x0B, 2, %[a1], 4(%[c1])\n"
        ".insn r 0x57, 1, 0x5C, %[s0], %[a0], %[b0]\n"
        ".insn r 0x57, 1, 0x5C, %[s1], %[a1], %[b0]\n"
        ".option pop\n"
        : [s0] "+r"(s0), [s1] "+r"(s1), [a0] "=&r"(a0), [a1] "=&r"(a1), [b0] "=&r"(b0),
          [c0] "+r"(c0), [c1] "+r"(c1), [w] "+r"(w0)
        : [n] "r"(steps)
        : "memory");
#elif defined(DDND_DOT_BY4)
    /* scalar RISC-V: each weight byte loaded once for its two products */
    int32_t i;
    for (i = 0; i < k; ++i) {
        const int32_t b = w0[i];
        s0 += c0[i] * b;
        s1 += c1[i] * b;
    }
#else
    const uint32_t n = ((uint32_t)k / DDND_KALIGN) * DDND_KALIGN;
    uint32_t j;
    for (j = 0; j < n; ++j) {
        s0 += c0[j] * w0[j];
        s1 += c1[j] * w0[j];
    }
#endif
    s[0] = s0;
    s[1] = s1;
}

#if defined(DDND_DOT_AVX2)
/* ddnd_dot4x2 by AVX2 (compiled for it here, called only where the CPU has it): per 4-byte
 * step the 16 weight bytes (4 rows x 4) widened to int16 and vpmaddwd by the step's 4 column
 * bytes, broadcast and widened: lane pairs of row r sum to its dot. Exact integer sums (each
 * product pair <= 2^15, the sums as ddnd_dot2x2's), so the bits are every other path's. */
__attribute__((target("avx2"), noinline, unused)) static void
ddnd_dot4x2_avx2(const int8_t *c0, const int8_t *c1, const int8_t *w, int32_t k, int32_t s[8])
{
    const uint32_t n = ((uint32_t)k / DDND_KALIGN) * DDND_KALIGN;
    __m256i p0 = _mm256_setzero_si256(), p1 = p0, q0 = p0, q1 = p0;
    int32_t t[8];
    uint32_t i;
    for (i = 0; i < n; i += 8) {
        const __m256i wv = _mm256_loadu_si256((const __m256i *)(const void *)(w + 4 * i));
        const __m256i wa = _mm256_cvtepi8_epi16(_mm256_castsi256_si128(wv));
        const __m256i wb = _mm256_cvtepi8_epi16(_mm256_extracti128_si256(wv, 1));
        int32_t u0, u1, v0, v1;
        memcpy(&u0, c0 + i, 4);
        memcpy(&v0, c0 + i + 4, 4);
        memcpy(&u1, c1 + i, 4);
        memcpy(&v1, c1 + i + 4, 4);
        p0 = _mm256_add_epi32(p0, _mm256_madd_epi16(wa, _mm256_cvtepi8_epi16(_mm_set1_epi32(u0))));
        p1 = _mm256_add_epi32(p1, _mm256_madd_epi16(wb, _mm256_cvtepi8_epi16(_mm_set1_epi32(v0))));
        q0 = _mm256_add_epi32(q0, _mm256_madd_epi16(wa, _mm256_cvtepi8_epi16(_mm_set1_epi32(u1))));
        q1 = _mm256_add_epi32(q1, _mm256_madd_epi16(wb, _mm256_cvtepi8_epi16(_mm_set1_epi32(v1))));
    }
    /* lanes (r0, r0, r1, r1 | r2, r2, r3, r3); hadd: (c0 r0, c0 r1, c1 r0, c1 r1 | c0 r2, c0 r3, c1 r2, c1 r3) */
    _mm256_storeu_si256((__m256i *)(void *)t,
                        _mm256_hadd_epi32(_mm256_add_epi32(p0, p1), _mm256_add_epi32(q0, q1)));
    s[0] = t[0];
    s[1] = t[1];
    s[2] = t[4];
    s[3] = t[5];
    s[4] = t[2];
    s[5] = t[3];
    s[6] = t[6];
    s[7] = t[7];
}
#endif

#if defined(DDND_DOT_VNNI)
/* ddnd_dot4x2 by VNNI (AVX-VNNI or AVX512-VNNI on 256-bit registers, called only where the CPU
 * has it): 32 weight bytes (2 steps of 4 rows x 4) a load against each column's 8 bytes, the
 * first 4 in the lanes of the first step and the next 4 in those of the second (vpermd).
 * vpdpbusd multiplies unsigned by signed bytes, so the columns go in as c + 128 (their sign bit
 * flipped) and 128 times each weight row's sum, made by the same instruction from bytes of 128,
 * is taken off: the exact int32 sums of every other path (no saturation). Two steps of 8 bytes
 * a turn with their own accumulators, so the additions' latency overlaps. */
#define DDND_DOT4X2_VNNI_BODY(DPBUSD)                                                          \
    const uint32_t n = ((uint32_t)k / DDND_KALIGN) * DDND_KALIGN;                              \
    const __m256i flip = _mm256_set1_epi8((char)0x80);                                         \
    const __m256i lanes = _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1);                           \
    __m256i p0 = _mm256_setzero_si256(), p1 = p0, q0 = p0, q1 = p0, z0 = p0, z1 = p0;          \
    uint32_t i;                                                                                \
    for (i = 0; i < n; i += 16) {                                                              \
        const __m256i wa = _mm256_loadu_si256((const __m256i *)(const void *)(w + 4 * i));     \
        const __m256i wb = _mm256_loadu_si256((const __m256i *)(const void *)(w + 4 * i + 32));\
        const __m256i a0 = _mm256_xor_si256(flip, _mm256_permutevar8x32_epi32(                 \
            _mm256_castsi128_si256(_mm_loadl_epi64((const __m128i *)(const void *)(c0 + i))), lanes)); \
        const __m256i b0 = _mm256_xor_si256(flip, _mm256_permutevar8x32_epi32(                 \
            _mm256_castsi128_si256(_mm_loadl_epi64((const __m128i *)(const void *)(c0 + i + 8))), lanes)); \
        const __m256i a1 = _mm256_xor_si256(flip, _mm256_permutevar8x32_epi32(                 \
            _mm256_castsi128_si256(_mm_loadl_epi64((const __m128i *)(const void *)(c1 + i))), lanes)); \
        const __m256i b1 = _mm256_xor_si256(flip, _mm256_permutevar8x32_epi32(                 \
            _mm256_castsi128_si256(_mm_loadl_epi64((const __m128i *)(const void *)(c1 + i + 8))), lanes)); \
        p0 = DPBUSD(p0, a0, wa);                                                               \
        p1 = DPBUSD(p1, b0, wb);                                                               \
        q0 = DPBUSD(q0, a1, wa);                                                               \
        q1 = DPBUSD(q1, b1, wb);                                                               \
        z0 = DPBUSD(z0, flip, wa);                                                             \
        z1 = DPBUSD(z1, flip, wb);                                                             \
    }                                                                                          \
    {                                                                                          \
        const __m256i z = _mm256_add_epi32(z0, z1);                                            \
        const __m256i p = _mm256_sub_epi32(_mm256_add_epi32(p0, p1), z);                       \
        const __m256i q = _mm256_sub_epi32(_mm256_add_epi32(q0, q1), z);                       \
        /* lanes (r0..r3 of the even steps | r0..r3 of the odd ones) */                        \
        _mm256_storeu_si256((__m256i *)(void *)s,                                              \
                            _mm256_add_epi32(_mm256_permute2x128_si256(p, q, 0x20),            \
                                             _mm256_permute2x128_si256(p, q, 0x31)));          \
    }

__attribute__((target("avx2,avxvnni"), noinline, unused)) static void
ddnd_dot4x2_avxvnni(const int8_t *c0, const int8_t *c1, const int8_t *w, int32_t k, int32_t s[8])
{
    DDND_DOT4X2_VNNI_BODY(_mm256_dpbusd_avx_epi32)
}

__attribute__((target("avx2,avx512vnni,avx512vl"), noinline, unused)) static void
ddnd_dot4x2_avx512vnni(const int8_t *c0, const int8_t *c1, const int8_t *w, int32_t k, int32_t s[8])
{
    DDND_DOT4X2_VNNI_BODY(_mm256_dpbusd_epi32)
}
#endif

#if defined(DDND_DOT_BY4) && !defined(DDND_TARGET_GAP8)
/* rv32imc asm pieces: weight byte at OFF(wp) times the column bytes a and b into SA, SB */
#define DDND_RV_MAC2(off, wp, sa, sb) \
    "lb %[v], " #off "(%[" #wp "])\n" \
    "mul %[t], %[a], %[v]\n" "add %[" #sa "], %[" #sa "], %[t]\n" \
    "mul %[t], %[b], %[v]\n" "add %[" #sb "], %[" #sb "], %[t]\n"
/* byte j of the 4-byte step: the two column bytes, then rows 0..3 of the group at w */
#define DDND_RV_STEP4(j, p0, p1, p2, p3, q0, q1, q2, q3) \
    "lb %[a], " #j "(%[c0])\n" "lb %[b], " #j "(%[c1])\n" \
    DDND_RV_MAC2(j, w, p0, q0) DDND_RV_MAC2(4 + j, w, p1, q1) \
    DDND_RV_MAC2(8 + j, w, p2, q2) DDND_RV_MAC2(12 + j, w, p3, q3)
#endif

#if defined(DDND_TARGET_GAP8)
/* ddnd_dot4x2 on the GAP8, its accumulators starting from b[0..3] (row r's in s[r] and
 * s[4 + r]): a bias added here costs no instruction per output. */
DDND_INLINE void ddnd_dot4x2_from(const int8_t *c0, const int8_t *c1, const int8_t *w, int32_t k,
                                  int32_t b0_, int32_t b1_, int32_t b2_, int32_t b3_, int32_t s[8])
{
    int32_t s0 = b0_, s1 = b1_, s2 = b2_, s3 = b3_, s4 = b0_, s5 = b1_, s6 = b2_, s7 = b3_;
    /* RI5CY: one hardware loop (lp.setup) of k / 4 steps, each 6 post-increment loads
     * (p.lw: a word of each column, the 4 rows' words) and 8 pv.sdotsp.b, no branch or
     * pointer update; .option norvc keeps every instruction 4 bytes, so the loop's end is
     * 14 instructions after lp.setup (offset field (13 * 4 + 4) / 2 = 28). k >= 4. */
    uint32_t a0, a1, b0, b1, b2, b3;
    const uint32_t steps = (uint32_t)k >> 2;
    __asm__ volatile(
        ".option push\n.option norvc\n"
        ".insn i 0x7B, 4, x0, %[n], 28\n"
        ".insn i 0x0B, 2, %[a0], 4(%[c0])\n"
        ".insn i 0x0B, 2, %[a1], 4(%[c1])\n"
        ".insn i 0x0B, 2, %[b0], 4(%[w])\n"
        ".insn i 0x0B, 2, %[b1], 4(%[w])\n"
        ".insn i 0x0B, 2, %[b2], 4(%[w])\n"
        ".insn i 0x0B, 2, %[b3], 4(%[w])\n"
        ".insn r 0x57, 1, 0x5C, %[s0], %[a0], %[b0]\n"
        ".insn r 0x57, 1, 0x5C, %[s1], %[a0], %[b1]\n"
        ".insn r 0x57, 1, 0x5C, %[s2], %[a0], %[b2]\n"
        ".insn r 0x57, 1, 0x5C, %[s3], %[a0], %[b3]\n"
        ".insn r 0x57, 1, 0x5C, %[s4], %[a1], %[b0]\n"
        ".insn r 0x57, 1, 0x5C, %[s5], %[a1], %[b1]\n"
        ".insn r 0x57, 1, 0x5C, %[s6], %[a1], %[b2]\n"
        ".insn r 0x57, 1, 0x5C, %[s7], %[a1], %[b3]\n"
        ".option pop\n"
        : [s0] "+r"(s0), [s1] "+r"(s1), [s2] "+r"(s2), [s3] "+r"(s3), [s4] "+r"(s4),
          [s5] "+r"(s5), [s6] "+r"(s6), [s7] "+r"(s7), [a0] "=&r"(a0), [a1] "=&r"(a1),
          [b0] "=&r"(b0), [b1] "=&r"(b1), [b2] "=&r"(b2), [b3] "=&r"(b3), [c0] "+r"(c0),
          [c1] "+r"(c1), [w] "+r"(w)
        : [n] "r"(steps)
        : "memory");
    s[0] = s0;
    s[1] = s1;
    s[2] = s2;
    s[3] = s3;
    s[4] = s4;
    s[5] = s5;
    s[6] = s6;
    s[7] = s7;
}
#endif

/* s[4 * p + r] = column p . weight row r, for columns c0, c1 and four weight rows stored
 * interleaved (ddnd_interleave4: 4 bytes of row 0, of row 1, of row 2, of row 3, then the next
 * 4 bytes of each), over k int8 (a multiple of DDND_KALIGN). Eight accumulators: each 4-byte
 * load of a column feeds four dot products and each weight word two, so a step of 8 bytes
 * takes 12 loads for 16 four-way dot products. Overflow as ddnd_dot2x2. */
DDND_INLINE void ddnd_dot4x2(const int8_t *c0, const int8_t *c1, const int8_t *w, int32_t k,
                             int32_t s[8])
{
    int32_t s0 = 0, s1 = 0, s2 = 0, s3 = 0, s4 = 0, s5 = 0, s6 = 0, s7 = 0;
#if defined(DDND_TARGET_GAP8)
    ddnd_dot4x2_from(c0, c1, w, k, 0, 0, 0, 0, s);
    return;
#elif defined(DDND_DOT_BY4)
    /* scalar RISC-V (rv32imc): one asm loop (the compiler's schedule of the C spilled
     * accumulators), per 4-byte step each of the 8 column bytes and 16 weight bytes loaded
     * once: 24 lb, 32 mul, 32 add and 4 loop instructions for 32 MACs. k >= 4. */
    int32_t a, b, v, t;
    const int8_t *const end = c0 + k;
    __asm__ volatile(
        "1:\n"
        DDND_RV_STEP4(0, s0, s1, s2, s3, s4, s5, s6, s7)
        DDND_RV_STEP4(1, s0, s1, s2, s3, s4, s5, s6, s7)
        DDND_RV_STEP4(2, s0, s1, s2, s3, s4, s5, s6, s7)
        DDND_RV_STEP4(3, s0, s1, s2, s3, s4, s5, s6, s7)
        "addi %[c0], %[c0], 4\n"
        "addi %[c1], %[c1], 4\n"
        "addi %[w], %[w], 16\n"
        "bltu %[c0], %[end], 1b\n"
        : [s0] "+r"(s0), [s1] "+r"(s1), [s2] "+r"(s2), [s3] "+r"(s3), [s4] "+r"(s4),
          [s5] "+r"(s5), [s6] "+r"(s6), [s7] "+r"(s7), [a] "=&r"(a), [b] "=&r"(b),
          [v] "=&r"(v), [t] "=&r"(t), [c0] "+r"(c0), [c1] "+r"(c1), [w] "+r"(w)
        : [end] "r"(end)
        : "memory");
#elif defined(DDND_DOT_SSE2)
#if defined(DDND_DOT_VNNI)
    if (__builtin_cpu_supports("avxvnni")) {
        ddnd_dot4x2_avxvnni(c0, c1, w, k, s);
        return;
    }
    if (__builtin_cpu_supports("avx512vnni") && __builtin_cpu_supports("avx512vl")) {
        ddnd_dot4x2_avx512vnni(c0, c1, w, k, s);
        return;
    }
#endif
#if defined(DDND_DOT_AVX2)
    if (__builtin_cpu_supports("avx2")) {
        ddnd_dot4x2_avx2(c0, c1, w, k, s);
        return;
    }
#endif
    /* x86 hosts: per 4-byte step the 16 weight bytes (4 rows x 4) widened to int16 and
     * multiplied by the step's 4 column bytes broadcast (pmaddwd: pairs summed into int32) */
    const uint32_t n = ((uint32_t)k / DDND_KALIGN) * DDND_KALIGN;
    const __m128i zero = _mm_setzero_si128();
    __m128i p01 = zero, p23 = zero, q01 = zero, q23 = zero;
    uint32_t q;
    int32_t t[4];
    for (q = 0; q < n; q += 4) {
        const __m128i wv = _mm_loadu_si128((const __m128i *)(const void *)(w + 4 * q));
        const __m128i w01 = _mm_srai_epi16(_mm_unpacklo_epi8(wv, wv), 8);
        const __m128i w23 = _mm_srai_epi16(_mm_unpackhi_epi8(wv, wv), 8);
        int32_t u0, u1;
        __m128i a0, a1;
        memcpy(&u0, c0 + q, 4);
        memcpy(&u1, c1 + q, 4);
        a0 = _mm_set1_epi32(u0);
        a1 = _mm_set1_epi32(u1);
        a0 = _mm_srai_epi16(_mm_unpacklo_epi8(a0, a0), 8);
        a1 = _mm_srai_epi16(_mm_unpacklo_epi8(a1, a1), 8);
        p01 = _mm_add_epi32(p01, _mm_madd_epi16(w01, a0));
        p23 = _mm_add_epi32(p23, _mm_madd_epi16(w23, a0));
        q01 = _mm_add_epi32(q01, _mm_madd_epi16(w01, a1));
        q23 = _mm_add_epi32(q23, _mm_madd_epi16(w23, a1));
    }
    _mm_storeu_si128((__m128i *)(void *)t, p01);
    s0 = t[0] + t[1];
    s1 = t[2] + t[3];
    _mm_storeu_si128((__m128i *)(void *)t, p23);
    s2 = t[0] + t[1];
    s3 = t[2] + t[3];
    _mm_storeu_si128((__m128i *)(void *)t, q01);
    s4 = t[0] + t[1];
    s5 = t[2] + t[3];
    _mm_storeu_si128((__m128i *)(void *)t, q23);
    s6 = t[0] + t[1];
    s7 = t[2] + t[3];
#else
    const uint32_t n = ((uint32_t)k / DDND_KALIGN) * DDND_KALIGN;
    uint32_t q, b;
    for (q = 0; q < n; q += 4) {
        const int8_t *wq = w + 4 * q;
        for (b = 0; b < 4; ++b) {
            const int32_t a0 = c0[q + b], a1 = c1[q + b];
            s0 += a0 * wq[b];
            s1 += a0 * wq[4 + b];
            s2 += a0 * wq[8 + b];
            s3 += a0 * wq[12 + b];
            s4 += a1 * wq[b];
            s5 += a1 * wq[4 + b];
            s6 += a1 * wq[8 + b];
            s7 += a1 * wq[12 + b];
        }
    }
#endif
    s[0] = s0;
    s[1] = s1;
    s[2] = s2;
    s[3] = s3;
    s[4] = s4;
    s[5] = s5;
    s[6] = s6;
    s[7] = s7;
}

#if defined(DDND_DOT_BY4) && !defined(DDND_TARGET_GAP8)
/* rv32imc: ddnd_dot4x2 for two groups of 4 interleaved rows at once (w and v, eight rows):
 * s[p * 8 + r] = column p . row r (rows 4..7 the group at v). Each column byte feeds eight
 * dot products: per 4-byte step 40 lb, 64 mul, 64 add for 64 MACs, the loop's 5 instructions
 * per 8 bytes. The same int32 sums as ddnd_dot4x2. k >= 4, a multiple of 4. */
DDND_INLINE void ddnd_dot8x2(const int8_t *c0, const int8_t *c1, const int8_t *w,
                             const int8_t *v, int32_t k, int32_t s[16])
{
    int32_t s0, s1, s2, s3, s4, s5, s6, s7, u0, u1, u2, u3, u4, u5, u6, u7, a, b, x, t;
    const int8_t *const end = c0 + k;
#define DDND_RV_STEP8(jc, j) \
    "lb %[a], " #jc "(%[c0])\n" "lb %[b], " #jc "(%[c1])\n" \
    DDND_RV_MAC2(j, w, s0, u0) DDND_RV_MAC2(4 + j, w, s1, u1) \
    DDND_RV_MAC2(8 + j, w, s2, u2) DDND_RV_MAC2(12 + j, w, s3, u3) \
    DDND_RV_MAC2(j, wv, s4, u4) DDND_RV_MAC2(4 + j, wv, s5, u5) \
    DDND_RV_MAC2(8 + j, wv, s6, u6) DDND_RV_MAC2(12 + j, wv, s7, u7)
    /* the accumulators zeroed in the asm (outputs only: an asm takes at most 30 operands) */
    __asm__ volatile(
        "li %[s0], 0\n" "li %[s1], 0\n" "li %[s2], 0\n" "li %[s3], 0\n"
        "li %[s4], 0\n" "li %[s5], 0\n" "li %[s6], 0\n" "li %[s7], 0\n"
        "li %[u0], 0\n" "li %[u1], 0\n" "li %[u2], 0\n" "li %[u3], 0\n"
        "li %[u4], 0\n" "li %[u5], 0\n" "li %[u6], 0\n" "li %[u7], 0\n"
        /* 8 bytes a loop step; an odd 4-byte step (k = 4 mod 8) enters at its second half */
        "sub %[t], %[end], %[c0]\n"
        "andi %[t], %[t], 4\n"
        "beqz %[t], 1f\n"
        "addi %[c0], %[c0], -4\n"
        "addi %[c1], %[c1], -4\n"
        "addi %[w], %[w], -16\n"
        "addi %[wv], %[wv], -16\n"
        "j 2f\n"
        "1:\n"
        DDND_RV_STEP8(0, 0) DDND_RV_STEP8(1, 1) DDND_RV_STEP8(2, 2) DDND_RV_STEP8(3, 3)
        "2:\n"
        DDND_RV_STEP8(4, 16) DDND_RV_STEP8(5, 17) DDND_RV_STEP8(6, 18) DDND_RV_STEP8(7, 19)
        "addi %[c0], %[c0], 8\n"
        "addi %[c1], %[c1], 8\n"
        "addi %[w], %[w], 32\n"
        "addi %[wv], %[wv], 32\n"
        "bltu %[c0], %[end], 1b\n"
        : [s0] "=&r"(s0), [s1] "=&r"(s1), [s2] "=&r"(s2), [s3] "=&r"(s3), [s4] "=&r"(s4),
          [s5] "=&r"(s5), [s6] "=&r"(s6), [s7] "=&r"(s7), [u0] "=&r"(u0), [u1] "=&r"(u1),
          [u2] "=&r"(u2), [u3] "=&r"(u3), [u4] "=&r"(u4), [u5] "=&r"(u5), [u6] "=&r"(u6),
          [u7] "=&r"(u7), [a] "=&r"(a), [b] "=&r"(b), [v] "=&r"(x), [t] "=&r"(t),
          [c0] "+r"(c0), [c1] "+r"(c1), [w] "+r"(w), [wv] "+r"(v)
        : [end] "r"(end)
        : "memory");
#undef DDND_RV_STEP8
    s[0] = s0; s[1] = s1; s[2] = s2; s[3] = s3; s[4] = s4; s[5] = s5; s[6] = s6; s[7] = s7;
    s[8] = u0; s[9] = u1; s[10] = u2; s[11] = u3; s[12] = u4; s[13] = u5; s[14] = u6;
    s[15] = u7;
}
#endif

/* The weight rows of one layer and their requantization. */
typedef struct {
    const int8_t *weight;  /* (n_out, k) int8 rows, k a multiple of DDND_KALIGN; grouped:
                            * each whole group of 4 rows interleaved (ddnd_dot4x2), the
                            * n_out % 4 last rows plain; else every row plain */
    const int32_t *bias;   /* bias_fold: the input zero point folded in */
    const int32_t *multiplier, *shift;
    const int8_t *lut;     /* NULL, or the fused activation's table at v = 0 (ddnd_put) */
    int32_t n_out, k, grouped, y_zp, qmin, qmax;
    int32_t k_dot;         /* the bytes the dot products run over: DDND_KDOT(k, k_pad) */
    int32_t out_stride;    /* distance in y between consecutive output rows (channels); the
                            * kernels' outputs are L1 tiles or arena tensors, < 2^31 elements */
    int32_t fast;          /* every row takes the usual multiplier (ddnd_rows_fast) */
} ddnd_rows_t;

/* Whether every one of the n_out rows takes the usual multiplier (ddnd_rq_usual_m): then the
 * output stage is the short one for all of them (decided once per call, not per output). */
DDND_INLINE int32_t ddnd_rows_fast(const ddnd_rows_t *r)
{
    int32_t o;
    for (o = 0; o < r->n_out; ++o) {
        if (!ddnd_rq_usual_m(r->multiplier[o], r->shift[o])) {
            return 0;
        }
    }
    return 1;
}

/* The high word of a * b (one mulh on RISC-V, kept apart from the general path's 64-bit
 * products so that the compiler does not merge them). */
DDND_INLINE int32_t ddnd_mulh(int32_t a, int32_t b)
{
#if defined(__riscv)
    int32_t h;
    __asm__("mulh %0, %1, %2" : "=r"(h) : "r"(a), "r"(b));
    return h;
#else
    return (int32_t)(((int64_t)a * b) >> 32);
#endif
}

/* (v + 2^(rsh - 1)) >> rsh for rsh in [1, 30] and no overflow of the sum: one p.addRN on the
 * GAP8 (rD = (rD + rs1 + 2^(rs2 - 1)) >>> rs2, rs1 = x0). */
DDND_INLINE int32_t ddnd_rshift_rn(int32_t v, int32_t rsh)
{
#if defined(DDND_TARGET_GAP8)
    __asm__(".insn r 0x5B, 6, 0x20, %0, x0, %1" : "+r"(v) : "r"(rsh));
    return v;
#else
    return (v + ((int32_t)1 << (rsh - 1))) >> rsh;
#endif
}

/* v clamped to [lo, hi]: p.max and p.min on the GAP8. */
DDND_INLINE int32_t ddnd_clamp(int32_t v, int32_t lo, int32_t hi)
{
#if defined(DDND_TARGET_GAP8)
    __asm__(".insn r 0x33, 6, 0x02, %0, %1, %2" : "=r"(v) : "r"(v), "r"(lo));   /* p.max */
    __asm__(".insn r 0x33, 4, 0x02, %0, %1, %2" : "=r"(v) : "r"(v), "r"(hi));   /* p.min */
    return v;
#else
    return v < lo ? lo : (v > hi ? hi : v);
#endif
}

/* max(v, -(2^31 - 1)): p.max on the GAP8. */
DDND_INLINE int32_t ddnd_max_lim(int32_t v)
{
#if defined(DDND_TARGET_GAP8)
    int32_t m;
    __asm__(".insn r 0x33, 6, 0x02, %0, %1, %2" : "=r"(m) : "r"(v), "r"(-DDND_INT32_LIM));
    return m;
#else
    return v < -DDND_INT32_LIM ? -DDND_INT32_LIM : v;
#endif
}

/* v clamped to [-(hi + 1), hi]: p.clipr on the GAP8 (one instruction), else two compares. */
DDND_INLINE int32_t ddnd_clip_sym(int32_t v, int32_t hi)
{
#if defined(DDND_TARGET_GAP8)
    __asm__(".insn r 0x33, 5, 0x0A, %0, %1, %2" : "=r"(v) : "r"(v), "r"(hi));
    return v;
#else
    return v < -hi - 1 ? -hi - 1 : (v > hi ? hi : v);
#endif
}

/* Channel o's one or two accumulators requantized (its constants made once) and stored at
 * yo0 and, when two, yo1 (element offsets in y). out16 and has_lut are constants where this
 * is inlined (ddnd_rows_body), so the store is one instruction. The int32 sum bias_fold + dot
 * is the oracle's accumulator (|acc| < 2^31: the lowering's bound), so it does not overflow. */
DDND_INLINE void ddnd_rows_put(const ddnd_rows_t *r, int32_t o, int32_t a0, int32_t a1,
                               int32_t two, void *y, int32_t yo0, int32_t yo1, int32_t out16,
                               int32_t has_lut)
{
    const int32_t b = r->bias[o];
    int32_t v0, v1;
    if (r->fast) {
        /* the usual multiplier (M < 1/2, not a power of two): ddnd_rq_make gives lsh = 0
         * (no pre-shift, lim = 2^31 - 1) and rsh = -1 - shift in [1, 30], so ddnd_rq_gap8
         * is y = (mulh(max(acc, -lim), m) + 2^(rsh - 1)) >> rsh: the same operations with
         * the constants known, an upper clamp of an int32 to 2^31 - 1 being none; then + zp
         * and the clamp to [qmin, qmax] (a fused ReLU's range or the type's) */
        const int32_t m = r->multiplier[o], rsh = -1 - r->shift[o];
        v0 = ddnd_rshift_rn(ddnd_mulh(ddnd_max_lim(b + a0), m), rsh);
        v1 = ddnd_rshift_rn(ddnd_mulh(ddnd_max_lim(b + a1), m), rsh);
        v0 = ddnd_clamp(v0 + r->y_zp, r->qmin, r->qmax);
        v1 = ddnd_clamp(v1 + r->y_zp, r->qmin, r->qmax);
    } else {
        const ddnd_rq_t q = ddnd_rq_make(r->multiplier[o], r->shift[o]);
        v0 = ddnd_rq_apply(&q, b + a0, r->y_zp, r->qmin, r->qmax);
        v1 = two ? ddnd_rq_apply(&q, b + a1, r->y_zp, r->qmin, r->qmax) : 0;
    }
    if (has_lut) {
        v0 = r->lut[v0];
        v1 = two ? r->lut[v1] : 0;
    }
    if (out16) {
        ((int16_t *)y)[yo0] = (int16_t)v0;
        if (two) {
            ((int16_t *)y)[yo1] = (int16_t)v1;
        }
    } else {
        ((int8_t *)y)[yo0] = (int8_t)v0;
        if (two) {
            ((int8_t *)y)[yo1] = (int8_t)v1;
        }
    }
}

#if defined(DDND_DOT_AVX2)
/* ddnd_rows_put's usual-multiplier stage, int8 out, for a block of 4 channels x 2 pixels by
 * AVX2 (compiled for it here, called only where the CPU has it): s[j] and s[4 + j] are channel
 * o + j's dot products of the two pixels, stored (through the table r->lut where there is one)
 * at y[(o + j) st + i0] and [(o + j) st + i1] (i1 < 0: the first pixel only). The same
 * operations lane by lane (the high word of the 64-bit product by vpmuldq on the even and the
 * odd lanes), so the same bits. */
__attribute__((target("avx2"), noinline, unused)) static void
ddnd_put4x2_avx2(const ddnd_rows_t *r, int32_t o, const int32_t s[8], int8_t *y, int32_t i0,
                 int32_t i1, int32_t st)
{
    const __m256i one = _mm256_set1_epi32(1);
    const __m256i b = _mm256_broadcastsi128_si256(_mm_loadu_si128((const __m128i *)(const void *)(r->bias + o)));
    const __m256i m = _mm256_broadcastsi128_si256(_mm_loadu_si128((const __m128i *)(const void *)(r->multiplier + o)));
    const __m256i rsh = _mm256_sub_epi32(_mm256_set1_epi32(-1), _mm256_broadcastsi128_si256(
        _mm_loadu_si128((const __m128i *)(const void *)(r->shift + o))));
    __m256i a = _mm256_add_epi32(_mm256_loadu_si256((const __m256i *)(const void *)s), b);
    __m256i pe, po, v;
    int32_t t[8], j;
    a = _mm256_max_epi32(a, _mm256_set1_epi32(-DDND_INT32_LIM));
    pe = _mm256_mul_epi32(a, m);
    po = _mm256_mul_epi32(_mm256_srli_epi64(a, 32), _mm256_srli_epi64(m, 32));
    v = _mm256_blend_epi32(_mm256_srli_epi64(pe, 32), po, 0xAA);
    v = _mm256_srav_epi32(_mm256_add_epi32(v, _mm256_sllv_epi32(one, _mm256_sub_epi32(rsh, one))), rsh);
    v = _mm256_add_epi32(v, _mm256_set1_epi32(r->y_zp));
    v = _mm256_min_epi32(_mm256_max_epi32(v, _mm256_set1_epi32(r->qmin)), _mm256_set1_epi32(r->qmax));
    _mm256_storeu_si256((__m256i *)(void *)t, v);
    if (r->lut != NULL) {
        for (j = 0; j < 8; ++j) {
            t[j] = r->lut[t[j]];
        }
    }
    for (j = 0; j < 4; ++j) {
        y[(o + j) * st + i0] = (int8_t)t[j];
    }
    if (i1 >= 0) {
        for (j = 0; j < 4; ++j) {
            y[(o + j) * st + i1] = (int8_t)t[4 + j];
        }
    }
}
#endif

#if defined(DDND_TARGET_GAP8)
/* *p = v, then p += step: p.sb with register post-increment. */
#define DDND_SB_POSTINC(p, v, step) \
    __asm__ volatile(".insn r 0x2B, 4, 0, %[inc], %[ptr], %[val]" \
                     : [ptr] "+r"(p) : [val] "r"(v), [inc] "r"(step) : "memory")

/* ddnd_rows_put's usual-multiplier stage for int8 out: channel o's accumulators a0, a1 (the
 * bias included) stored at *q0 and *q1, which then step to the next channel's (st on). One
 * output (the second column a stand-in, c1 = c0): q1 = q0 and a1 = a0, so the second store
 * writes the same byte again and no branch is needed. The accumulator's clamp to
 * -(2^31 - 1) is left out: the lowering bounds |acc| by 2^31 - 1. */
DDND_INLINE void ddnd_put2_usual(const ddnd_rows_t *r, int32_t o, int32_t a0, int32_t a1,
                                 int8_t **q0, int8_t **q1, int32_t st, int32_t has_lut)
{
    const int32_t m = r->multiplier[o], rsh = -1 - r->shift[o];
    int32_t v0 = ddnd_rshift_rn(ddnd_mulh(a0, m), rsh);
    int32_t v1 = ddnd_rshift_rn(ddnd_mulh(a1, m), rsh);
    v0 = ddnd_clamp(v0 + r->y_zp, r->qmin, r->qmax);
    v1 = ddnd_clamp(v1 + r->y_zp, r->qmin, r->qmax);
    if (has_lut) {
        v0 = r->lut[v0];
        v1 = r->lut[v1];
    }
    DDND_SB_POSTINC(*q0, v0, st);
    DDND_SB_POSTINC(*q1, v1, st);
}
#endif


/* ddnd_rows_apply for one output type and table use (constants once inlined). */
DDND_INLINE void ddnd_rows_body(const ddnd_rows_t *r, const int8_t *c0, const int8_t *c1,
                                void *y, int32_t i0, int32_t i1, int32_t out16, int32_t has_lut,
                                int32_t unroll)
{
    const ddnd_rows_t rl = *r;  /* a local copy: the stores to y cannot alias it */
    const int32_t two = i1 >= 0, st = rl.out_stride, k = rl.k, kd = rl.k_dot;
    const int8_t *wo = rl.weight;
    int32_t o, j, s[8];
#if defined(DDND_TARGET_GAP8)
    int8_t *q0 = NULL, *q1 = NULL;
#endif
    (void)unroll;
#if defined(DDND_DOT_AVX2)
    const int32_t vec = rl.fast && !out16 && (has_lut || rl.lut == NULL) && rl.grouped
                        && rl.n_out >= 4 && __builtin_cpu_supports("avx2");
#endif
#if defined(DDND_DOT_BY4) && !defined(DDND_TARGET_GAP8)
    /* rv32imc: eight rows (two interleaved groups) per pass over the columns */
    for (o = 0; rl.grouped && o + 7 < rl.n_out; o += 8, wo += 8 * k) {
        int32_t s16[16];
        ddnd_dot8x2(c0, c1, wo, wo + 4 * k, kd, s16);
        __asm__("" : : "r"(s16) : "memory"); /* s16 read from memory below: no rotation */
        for (j = 0; j < 8; ++j) {
            ddnd_rows_put(&rl, o + j, s16[j], s16[8 + j], two, y, (o + j) * st + i0,
                          (o + j) * st + i1, out16, has_lut);
        }
    }
    for (; rl.grouped && o + 3 < rl.n_out; o += 4, wo += 4 * k) {
#else
    for (o = 0; rl.grouped && o + 3 < rl.n_out; o += 4, wo += 4 * k) {
#endif
        const int32_t y0 = o * st;
#if defined(DDND_TARGET_GAP8)
        if (o == 0) {   /* the unrolled stage's output pointers: channel 0's two outputs */
            q0 = (int8_t *)y + i0;
            q1 = q0 + (two ? i1 - i0 : 0);
        }
        if (unroll && !out16) {
            /* unrolled, so that s[] stays in registers (the conv loop's own copy only: L2
             * holds the code); the sums start from the biases; two output pointers */
            ddnd_dot4x2_from(c0, c1, wo, kd, rl.bias[o], rl.bias[o + 1], rl.bias[o + 2],
                             rl.bias[o + 3], s);
            if (has_lut) {   /* decided once a block of 4, not once a channel */
                ddnd_put2_usual(&rl, o, s[0], s[4], &q0, &q1, st, 1);
                ddnd_put2_usual(&rl, o + 1, s[1], s[5], &q0, &q1, st, 1);
                ddnd_put2_usual(&rl, o + 2, s[2], s[6], &q0, &q1, st, 1);
                ddnd_put2_usual(&rl, o + 3, s[3], s[7], &q0, &q1, st, 1);
            } else {
                ddnd_put2_usual(&rl, o, s[0], s[4], &q0, &q1, st, 0);
                ddnd_put2_usual(&rl, o + 1, s[1], s[5], &q0, &q1, st, 0);
                ddnd_put2_usual(&rl, o + 2, s[2], s[6], &q0, &q1, st, 0);
                ddnd_put2_usual(&rl, o + 3, s[3], s[7], &q0, &q1, st, 0);
            }
            continue;
        }
#endif
        ddnd_dot4x2(c0, c1, wo, kd, s);
#if defined(DDND_DOT_AVX2)
        if (vec) {
            ddnd_put4x2_avx2(&rl, o, s, (int8_t *)y, i0, two ? i1 : -1, st);
            continue;
        }
#endif
        for (j = 0; j < 4; ++j) {
            ddnd_rows_put(&rl, o + j, s[j], s[4 + j], two, y, y0 + j * st + i0, y0 + j * st + i1,
                          out16, has_lut);
        }
    }
    for (; o + 1 < rl.n_out; o += 2, wo += 2 * k) {
        const int32_t y0 = o * st;
        ddnd_dot2x2(c0, c1, wo, wo + k, kd, s);
        ddnd_rows_put(&rl, o, s[0], s[2], two, y, y0 + i0, y0 + i1, out16, has_lut);
        ddnd_rows_put(&rl, o + 1, s[1], s[3], two, y, y0 + st + i0, y0 + st + i1, out16, has_lut);
    }
    if (o < rl.n_out) {
        const int32_t y0 = o * st;
        ddnd_dot2x1(c0, c1, wo, kd, s);
        ddnd_rows_put(&rl, o, s[0], s[1], two, y, y0 + i0, y0 + i1, out16, has_lut);
    }
}

/* Columns c0, c1 times every weight row: y[o * out_stride + i0] and [... + i1] (i1 < 0: c1
 * is a stand-in, nothing stored). The accumulator bias_fold + dot is the oracle's acc. One
 * copy (not inlined) for every caller, with one inlined body per output type and table use:
 * its output stage is the larger part of the kernels' code, and the GAP8's L2 holds the code
 * beside the activation arena. */
DDND_KERNEL void ddnd_rows_apply(const ddnd_rows_t *r, const int8_t *c0, const int8_t *c1,
                                 void *y, int32_t i0, int32_t i1, int32_t out16)
{
    /* int8 out with and without a fused table (fold_tables: int8 out only) specialised; int16 out
     * (the heads' borders, the rarer layers) in one general copy */
    if (out16) {
        ddnd_rows_body(r, c0, c1, y, i0, i1, out16, r->lut != NULL, 0);
#if defined(DDND_TARGET_GAP8)
    } else if (r->fast) {   /* the usual multiplier: the unrolled stage, a table or none */
        ddnd_rows_body(r, c0, c1, y, i0, i1, 0, r->lut != NULL, 1);
#endif
    } else if (r->lut != NULL) {
        ddnd_rows_body(r, c0, c1, y, i0, i1, 0, 1, 0);
    } else {
        ddnd_rows_body(r, c0, c1, y, i0, i1, 0, 0, 0);
    }
}

#endif /* DDND_DOT_H */
