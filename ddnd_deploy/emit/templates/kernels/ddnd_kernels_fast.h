/* ddnd_kernels_fast.h: the hot ops' fast paths (conv2d and pointwise by im2col, dwconv2d,
 * matmul, matmul_act), header-only (static inline), each parallel over cluster cores.
 * The scheme (types, zero-point folding, padded rows, the core split) is in ddnd_dot.h.
 */
#ifndef DDND_KERNELS_FAST_H
#define DDND_KERNELS_FAST_H

#include <stdint.h>
#include <string.h>

#include "ddnd_dot.h"

#define DDND_MAX_TAPS 8 /* windows up to 8x8 take the border path of tap offsets */

/* Zero [p, end): the padded tail of an im2col column (end is 4-byte aligned where the
 * column is: k_pad is a multiple of DDND_KALIGN). */
static inline void ddnd_zero_tail(int8_t *p, int8_t *end)
{
    while (p < end && ((uintptr_t)p & 3u) != 0) {
        *p++ = 0;
    }
    for (; p + 4 <= end; p += 4) {
        const uint32_t z = 0;
        memcpy(p, &z, 4);
    }
    while (p < end) {
        *p++ = 0;
    }
}

/* The im2col columns c0, c1 of two pixels of one output row, ix1 = ix0 + sx (sx 1 or 2),
 * both windows 3x3 (dilation 1) inside the image: as two ddnd_im2col calls, each input byte
 * the two windows share read once. */
static inline void ddnd_im2col3_pair(const int8_t *x, int32_t cin, int32_t h, int32_t w,
                                     int32_t iy0, int32_t ix0, int32_t sx, int32_t k_pad,
                                     int8_t *c0, int8_t *c1)
{
    const int64_t plane = (int64_t)h * w;
    const int8_t *r0 = x + (int64_t)iy0 * w + ix0, *r1 = r0 + w, *r2 = r1 + w;
    int8_t *p = c0, *q = c1;
    int32_t ci;
#if defined(DDND_TARGET_GAP8) || defined(DDND_DOT_SSE2)
    /* The GAP8 (and x86) loads and stores words at any alignment: each window row of each
     * column one word read and one written, whose fourth byte is the next row's first and is
     * written again after it (every column whole before the other's); the last channel by bytes
     * below, so that nothing lands past a column. A word read takes one byte past the pair's
     * windows, inside the next channel's plane. */
    if (cin > 1) {
        int32_t col;
        for (col = 0; col < 2; ++col) {
            const int8_t *a = col ? r0 + sx : r0;
            int8_t *d = col ? q : p;
            for (ci = 0; ci < cin - 1; ++ci, a += plane, d += 9) {
#if defined(DDND_TARGET_GAP8)
                typedef uint32_t __attribute__((may_alias)) ddnd_w32;
                const uint32_t u0 = *(const ddnd_w32 *)(const void *)a;
                const uint32_t u1 = *(const ddnd_w32 *)(const void *)(a + w);
                const uint32_t u2 = *(const ddnd_w32 *)(const void *)(a + 2 * w);
                *(ddnd_w32 *)(void *)d = u0;
                *(ddnd_w32 *)(void *)(d + 3) = u1;
                *(ddnd_w32 *)(void *)(d + 6) = u2;
#else
                uint32_t u0, u1, u2;
                memcpy(&u0, a, 4);
                memcpy(&u1, a + w, 4);
                memcpy(&u2, a + 2 * w, 4);
                memcpy(d, &u0, 4);
                memcpy(d + 3, &u1, 4);
                memcpy(d + 6, &u2, 4);
#endif
            }
        }
        r0 += (cin - 1) * plane;
        r1 += (cin - 1) * plane;
        r2 += (cin - 1) * plane;
        p += 9 * (cin - 1);
        q += 9 * (cin - 1);
        cin = 1;
    }
#endif
    if (sx == 1) {
        for (ci = 0; ci < cin; ++ci, r0 += plane, r1 += plane, r2 += plane, p += 9, q += 9) {
            int8_t a = r0[0], b = r0[1], c = r0[2], d = r0[3];
            p[0] = a; p[1] = b; p[2] = c; q[0] = b; q[1] = c; q[2] = d;
            a = r1[0]; b = r1[1]; c = r1[2]; d = r1[3];
            p[3] = a; p[4] = b; p[5] = c; q[3] = b; q[4] = c; q[5] = d;
            a = r2[0]; b = r2[1]; c = r2[2]; d = r2[3];
            p[6] = a; p[7] = b; p[8] = c; q[6] = b; q[7] = c; q[8] = d;
        }
    } else {
        for (ci = 0; ci < cin; ++ci, r0 += plane, r1 += plane, r2 += plane, p += 9, q += 9) {
            int8_t a = r0[0], b = r0[1], c = r0[2], d = r0[3], e = r0[4];
            p[0] = a; p[1] = b; p[2] = c; q[0] = c; q[1] = d; q[2] = e;
            a = r1[0]; b = r1[1]; c = r1[2]; d = r1[3]; e = r1[4];
            p[3] = a; p[4] = b; p[5] = c; q[3] = c; q[4] = d; q[5] = e;
            a = r2[0]; b = r2[1]; c = r2[2]; d = r2[3]; e = r2[4];
            p[6] = a; p[7] = b; p[8] = c; q[6] = c; q[7] = d; q[8] = e;
        }
    }
    ddnd_zero_tail(p, c0 + k_pad);
    ddnd_zero_tail(q, c1 + k_pad);
}

/* The im2col column of output pixel (iy0, ix0) = its window's top-left input position, in
 * weight order (ci, ky, kx): x inside the image, on padded taps x_zp or, when reflect, the
 * mirrored tap (row -1 reads row 1, row h reads row h - 2: kernels.pad_reflect's mapping), 0
 * from k to k_pad. In a tile, the rows past the image's top or bottom edge are the band's. */
#if defined(DDND_TARGET_GAP8)
/* one copy for every kernel that builds columns (L2 holds the code) */
__attribute__((noinline, noclone))
#endif
static inline void ddnd_im2col(const int8_t *x, int8_t x_zp, int32_t cin, int32_t h, int32_t w,
                               int32_t kh, int32_t kw, int32_t dil_h, int32_t dil_w,
                               int32_t iy0, int32_t ix0, int32_t k_pad, int32_t reflect,
                               int8_t *col)
{
    const int64_t plane = (int64_t)h * w;
    int8_t *p = col;
    int32_t ci, ky, kx;
    if (iy0 >= 0 && iy0 + (kh - 1) * dil_h < h && ix0 >= 0 && ix0 + (kw - 1) * dil_w < w) {
        const int8_t *win = x + (int64_t)iy0 * w + ix0; /* interior: no checks */
        const int64_t step = (int64_t)dil_h * w;
        if (kh == 3 && kw == 3 && dil_w == 1) {  /* the common 3x3 window, unrolled */
            const int8_t *r0 = win, *r1 = win + step, *r2 = win + 2 * step;
            for (ci = 0; ci < cin; ++ci, r0 += plane, r1 += plane, r2 += plane, p += 9) {
                p[0] = r0[0];
                p[1] = r0[1];
                p[2] = r0[2];
                p[3] = r1[0];
                p[4] = r1[1];
                p[5] = r1[2];
                p[6] = r2[0];
                p[7] = r2[1];
                p[8] = r2[2];
            }
        } else if (kw == 3 && dil_w == 1) {  /* 3-wide: one unrolled run per row */
            for (ci = 0; ci < cin; ++ci, win += plane) {
                const int8_t *row = win;
                for (ky = 0; ky < kh; ++ky, row += step, p += 3) {
                    p[0] = row[0];
                    p[1] = row[1];
                    p[2] = row[2];
                }
            }
        } else if (kw == 1 && kh == 1) {  /* pointwise: one byte per channel plane */
            for (ci = 0; ci < cin; ++ci, win += plane) {
                *p++ = *win;
            }
        } else {
            for (ci = 0; ci < cin; ++ci, win += plane) {
                const int8_t *row = win;
                for (ky = 0; ky < kh; ++ky, row += step) {
                    for (kx = 0; kx < kw; ++kx) {
                        *p++ = row[kx * dil_w];
                    }
                }
            }
        }
    } else if (kh <= DDND_MAX_TAPS && kw <= DDND_MAX_TAPS) {
        /* a border window: each tap's row and column offset (mirrored when reflect, -1 on a
         * zero-point tap) found once, then the same taps read in every channel plane */
        int32_t oy[DDND_MAX_TAPS], ox[DDND_MAX_TAPS];
        const int8_t *base = x;
        for (ky = 0; ky < kh; ++ky) {
            int32_t iy = iy0 + ky * dil_h;
            if (reflect) {
                iy = iy < 0 ? -iy : (iy >= h ? 2 * h - 2 - iy : iy);
            }
            oy[ky] = iy >= 0 && iy < h ? iy * w : -1;
        }
        for (kx = 0; kx < kw; ++kx) {
            int32_t ix = ix0 + kx * dil_w;
            if (reflect) {
                ix = ix < 0 ? -ix : (ix >= w ? 2 * w - 2 - ix : ix);
            }
            ox[kx] = ix >= 0 && ix < w ? ix : -1;
        }
        ci = 0;
#if defined(DDND_TARGET_GAP8)
        if (kh == 3 && kw == 3 && cin > 1) {
            /* The GAP8: each window row one (misaligned) word from its row's first valid
             * column cmin, its bytes put in tap order by pv.shuffle.b, the padded taps' bytes
             * masked and filled with x_zp (a padded row: all of them), written as a word
             * whose fourth byte the next row's write replaces; every channel but the last
             * (its words would reach past the column and its reads past the tile), which
             * takes the byte loop below. Needs the valid taps within 4 bytes of cmin. */
            int32_t cmin = w, fits = 1;
            uint32_t sel = 0, keep = 0, fill = 0;
            const uint32_t zp4 = (uint32_t)(uint8_t)x_zp * 0x01010101u;
            for (kx = 0; kx < 3; ++kx) {
                cmin = ox[kx] >= 0 && ox[kx] < cmin ? ox[kx] : cmin;
            }
            for (kx = 0; kx < 3; ++kx) {
                if (ox[kx] >= 0) {
                    fits = fits && ox[kx] - cmin <= 3;
                    sel |= (uint32_t)(ox[kx] - cmin) << (8 * kx);
                    keep |= 0xFFu << (8 * kx);
                } else {
                    fill |= zp4 & (0xFFu << (8 * kx));
                }
            }
            if (fits && cmin < w) {
                typedef uint32_t __attribute__((may_alias)) ddnd_w32;
                const int32_t r0 = (oy[0] >= 0 ? oy[0] : 0) + cmin;
                const int32_t r1 = (oy[1] >= 0 ? oy[1] : 0) + cmin;
                const int32_t r2 = (oy[2] >= 0 ? oy[2] : 0) + cmin;
                const uint32_t k0 = oy[0] >= 0 ? keep : 0, f0 = oy[0] >= 0 ? fill : zp4;
                const uint32_t k1 = oy[1] >= 0 ? keep : 0, f1 = oy[1] >= 0 ? fill : zp4;
                const uint32_t k2 = oy[2] >= 0 ? keep : 0, f2 = oy[2] >= 0 ? fill : zp4;
                for (; ci < cin - 1; ++ci, base += plane, p += 9) {
                    uint32_t u0 = *(const ddnd_w32 *)(const void *)(base + r0);
                    uint32_t u1 = *(const ddnd_w32 *)(const void *)(base + r1);
                    uint32_t u2 = *(const ddnd_w32 *)(const void *)(base + r2);
                    __asm__(".insn r 0x57, 1, 0x60, %0, %0, %1" : "+r"(u0) : "r"(sel)); /* pv.shuffle.b */
                    __asm__(".insn r 0x57, 1, 0x60, %0, %0, %1" : "+r"(u1) : "r"(sel));
                    __asm__(".insn r 0x57, 1, 0x60, %0, %0, %1" : "+r"(u2) : "r"(sel));
                    *(ddnd_w32 *)(void *)p = (u0 & k0) | f0;
                    *(ddnd_w32 *)(void *)(p + 3) = (u1 & k1) | f1;
                    *(ddnd_w32 *)(void *)(p + 6) = (u2 & k2) | f2;
                }
            }
        }
#endif
#if defined(DDND_DOT_BY4) || defined(DDND_TARGET_GAP8)
        if (kh == 3 && kw == 3) {
            /* RISC-V: the nine taps' offsets (-1: x_zp) in registers, one step a channel */
            const int32_t o0 = oy[0] >= 0 && ox[0] >= 0 ? oy[0] + ox[0] : -1;
            const int32_t o1 = oy[0] >= 0 && ox[1] >= 0 ? oy[0] + ox[1] : -1;
            const int32_t o2 = oy[0] >= 0 && ox[2] >= 0 ? oy[0] + ox[2] : -1;
            const int32_t o3 = oy[1] >= 0 && ox[0] >= 0 ? oy[1] + ox[0] : -1;
            const int32_t o4 = oy[1] >= 0 && ox[1] >= 0 ? oy[1] + ox[1] : -1;
            const int32_t o5 = oy[1] >= 0 && ox[2] >= 0 ? oy[1] + ox[2] : -1;
            const int32_t o6 = oy[2] >= 0 && ox[0] >= 0 ? oy[2] + ox[0] : -1;
            const int32_t o7 = oy[2] >= 0 && ox[1] >= 0 ? oy[2] + ox[1] : -1;
            const int32_t o8 = oy[2] >= 0 && ox[2] >= 0 ? oy[2] + ox[2] : -1;
            for (; ci < cin; ++ci, base += plane, p += 9) {
                p[0] = o0 >= 0 ? base[o0] : x_zp;
                p[1] = o1 >= 0 ? base[o1] : x_zp;
                p[2] = o2 >= 0 ? base[o2] : x_zp;
                p[3] = o3 >= 0 ? base[o3] : x_zp;
                p[4] = o4 >= 0 ? base[o4] : x_zp;
                p[5] = o5 >= 0 ? base[o5] : x_zp;
                p[6] = o6 >= 0 ? base[o6] : x_zp;
                p[7] = o7 >= 0 ? base[o7] : x_zp;
                p[8] = o8 >= 0 ? base[o8] : x_zp;
            }
            ddnd_zero_tail(p, col + k_pad);
            return;
        }
#endif
        for (; ci < cin; ++ci, base += plane) {
            for (ky = 0; ky < kh; ++ky) {
                const int8_t *row = base + (oy[ky] >= 0 ? oy[ky] : 0);
                for (kx = 0; kx < kw; ++kx) {
                    *p++ = (oy[ky] >= 0 && ox[kx] >= 0) ? row[ox[kx]] : x_zp;
                }
            }
        }
    } else if (reflect) {
        for (ci = 0; ci < cin; ++ci) {
            for (ky = 0; ky < kh; ++ky) {
                int32_t iy = iy0 + ky * dil_h;
                iy = iy < 0 ? -iy : (iy >= h ? 2 * h - 2 - iy : iy);
                for (kx = 0; kx < kw; ++kx) {
                    int32_t ix = ix0 + kx * dil_w;
                    ix = ix < 0 ? -ix : (ix >= w ? 2 * w - 2 - ix : ix);
                    *p++ = x[ci * plane + (int64_t)iy * w + ix];
                }
            }
        }
    } else {
        for (ci = 0; ci < cin; ++ci) {
            for (ky = 0; ky < kh; ++ky) {
                const int32_t iy = iy0 + ky * dil_h;
                for (kx = 0; kx < kw; ++kx) {
                    const int32_t ix = ix0 + kx * dil_w;
                    *p++ = (iy >= 0 && iy < h && ix >= 0 && ix < w)
                               ? x[ci * plane + (int64_t)iy * w + ix] : x_zp;
                }
            }
        }
    }
    ddnd_zero_tail(p, col + k_pad);
}

#if defined(__riscv)
/* *s0, *s1 = the dots of one weight row (cin x 3 x 3, plain) with two interior 3x3 windows
 * of one row, stride 1, read straight from x (no im2col: a layer of one output channel has
 * nothing to share a column with). The GAP8 takes each window row as one (possibly
 * misaligned) word, the 4th byte times a weight byte masked to 0, and pv.sdotsp.b; the row's
 * last word reads one byte past the weights, inside the L1 parameter buffer (the bias follows).
 * Scalar RISC-V cores multiply bytes. The same int32 sums as the im2col path's dot. */
static inline void ddnd_dot3x3_pair(const int8_t *win, int64_t plane, int32_t w,
                                    const int8_t *wt, int32_t cin, int32_t *s0, int32_t *s1)
{
    int32_t a0 = 0, a1 = 0, ci, ky;
    for (ci = 0; ci < cin; ++ci, win += plane, wt += 9) {
        const int8_t *r = win;
        for (ky = 0; ky < 3; ++ky, r += w) {
#if defined(DDND_TARGET_GAP8)
            const uint32_t wv = *(const uint32_t *)(const void *)(wt + 3 * ky) & 0x00FFFFFFu;
            a0 = ddnd_sdot4(a0, *(const uint32_t *)(const void *)r, wv);
            a1 = ddnd_sdot4(a1, *(const uint32_t *)(const void *)(r + 1), wv);
#else
            const int32_t w0 = wt[3 * ky], w1 = wt[3 * ky + 1], w2 = wt[3 * ky + 2];
            const int32_t x1 = r[1], x2 = r[2];
            a0 += r[0] * w0 + x1 * w1 + x2 * w2;
            a1 += x1 * w0 + x2 * w1 + r[3] * w2;
#endif
        }
    }
    *s0 = a0;
    *s1 = a1;
}
#endif

/* The conv loop's rows step where inline_rows (the int8-output kernels): inlined into it on
 * the GAP8 (the output stage's constants and stores the loop's own; one call site, so one
 * copy per kernel variant in L2), the one shared copy elsewhere (shorter code; on scalar
 * RISC-V the inlined form spills registers). */
#if defined(DDND_TARGET_GAP8) || defined(__x86_64__)
#define DDND_CONV_ROWS(r, c0, c1, y, i0, i1, out16, has_lut) \
    ddnd_rows_body((r), (c0), (c1), (y), (i0), (i1), (out16), (has_lut), 1)
#else
#define DDND_CONV_ROWS(r, c0, c1, y, i0, i1, out16, has_lut) \
    ((void)(has_lut), ddnd_rows_apply((r), (c0), (c1), (y), (i0), (i1), (out16)))
#endif

/* Whether the 3x3 windows at (iy0, ix0) and (iy0, ix0 + sx) both lie inside the h x w input
 * (the pair im2col's condition). */
static inline int32_t ddnd_pair_inside(int32_t iy0, int32_t ix0, int32_t sx, int32_t h, int32_t w)
{
    return iy0 >= 0 && iy0 + 2 < h && ix0 >= 0 && ix0 + sx + 2 < w;
}

/* A tile of n output pixels (rows of wo) with fewer pairs than cores, for a 3x3 kernel (the
 * one with a pair im2col): its units in raster order are two pixels of one row whose windows
 * both lie inside the image (the pair path), else one pixel, so that a window across the
 * edge (the checked im2col) is never beside another. While there are no more units than
 * cores, core c takes unit c ([*begin, *end), empty past the last) and this returns 1;
 * else 0, and the caller splits otherwise. */
static inline int32_t ddnd_conv_units(int32_t n, int32_t wo, int32_t h, int32_t w, int32_t kh,
                                      int32_t kw, int32_t dil_h, int32_t dil_w, int32_t stride_h,
                                      int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t core,
                                      int32_t n_cores, int32_t *begin, int32_t *end)
{
    int32_t q = 0, units = 0;
    if (kh != 3 || kw != 3 || dil_h != 1 || dil_w != 1 || stride_w > 2) {
        return 0;
    }
    *begin = *end = n;
    while (q < n) {
        const int32_t oy = q / wo, ox = q % wo;
        const int32_t iy0 = oy * stride_h - pad_t, ix0 = ox * stride_w - pad_l;
        const int32_t len = q + 1 < n && ox + 1 < wo && ddnd_pair_inside(iy0, ix0, stride_w, h, w) ? 2 : 1;
        if (units == core) {
            *begin = q;
            *end = q + len;
        }
        if (++units > n_cores) {
            return 0;
        }
        q += len;
    }
    return 1;
}

/* conv2d (groups = 1; pointwise is the 1x1 case) by im2col over pairs of output pixels.
 * Core's slice: a run of output pixels. weight is (cout, k_pad) rows, in groups of 4
 * interleaved when grouped (ddnd_rows_t). Overflow: ddnd_dot2x2; the int64 sum
 * bias_fold + dot is what ddnd_requantize takes (|.| < 2^32). */
DDND_INLINE void ddnd_conv2d_s8_body(const int8_t *x, int32_t x_zp, const int8_t *weight,
                                     const int32_t *bias_fold, const int32_t *multiplier,
                                     const int32_t *shift, int32_t y_zp, int32_t stride_h,
                                     int32_t stride_w, int32_t dil_h, int32_t dil_w,
                                     int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                                     int32_t qmin, int32_t qmax, const int8_t *lut, int32_t cin, int32_t h,
                                     int32_t w, int32_t cout, int32_t kh, int32_t kw,
                                     int32_t k_pad, int32_t grouped, int32_t reflect, int8_t *scratch, void *y,
                                     int32_t out16, int32_t has_lut, int32_t inline_rows,
                                     int32_t core, int32_t n_cores)
{
    const int32_t ho = (h + pad_t + pad_b - dil_h * (kh - 1) - 1) / stride_h + 1;
    const int32_t wo = (w + pad_l + pad_r - dil_w * (kw - 1) - 1) / stride_w + 1;
    int8_t *c0 = scratch, *c1 = scratch + k_pad;
    ddnd_rows_t r;
    int32_t oy, ox, i, p_begin, p_end, seg, e_begin = 0, e_end = 0, e_c0 = 0, e_c1 = 0;
    r.weight = weight;
    r.bias = bias_fold;
    r.multiplier = multiplier;
    r.shift = shift;
    r.n_out = cout;
    r.k = k_pad;
    r.k_dot = DDND_KDOT(cin * kh * kw, k_pad);
    r.grouped = grouped;
    r.y_zp = y_zp;
    r.qmin = qmin;
    r.qmax = qmax;
    r.lut = lut != NULL ? lut - qmin : NULL; /* the table's entry for v = 0 */
    r.out_stride = ho * wo;
    r.fast = ddnd_rows_fast(&r);
    /* the core's share: a run of output pixel pairs in raster order (pairs may straddle two
     * rows), so that every core has work even when a tile holds a single output row */
    if ((r.out_stride + 1) / 2 >= n_cores) {
        const int32_t pairs = (int32_t)((r.out_stride + 1) / 2), full = pairs / n_cores;
        const int32_t rest = pairs - full * n_cores;
        if (rest != 0 && cout >= 8) {
            /* every core a run of `full` pairs, and the `rest` pairs left over shared out by
             * channels: core c helps with left-over pair c rest / n_cores, taking its share of
             * that pair's blocks of 4 channels (the last helper the channels past them too) */
            const int32_t j = core * rest / n_cores;
            const int32_t g0 = (j * n_cores + rest - 1) / rest;
            const int32_t g1 = ((j + 1) * n_cores + rest - 1) / rest;
            int32_t b0, b1;
            ddnd_split(cout / 4, core - g0, g1 - g0, &b0, &b1);
            p_begin = 2 * core * full;
            p_end = p_begin + 2 * full;
            e_begin = 2 * (n_cores * full + j);
            e_end = e_begin + 2 < r.out_stride ? e_begin + 2 : (int32_t)r.out_stride;
            e_c0 = 4 * b0;
            e_c1 = core == g1 - 1 ? cout : 4 * b1;
        } else {
            ddnd_split(pairs, core, n_cores, &p_begin, &p_end);
            p_begin *= 2;
            p_end = 2 * p_end < r.out_stride ? 2 * p_end : (int32_t)r.out_stride;
        }
    } else if (!ddnd_conv_units(r.out_stride, wo, h, w, kh, kw, dil_h, dil_w, stride_h, stride_w,
                                pad_t, pad_l, core, n_cores, &p_begin, &p_end)) {
        /* fewer pairs than cores: single pixels, so that more cores share the tile and no core
         * takes a border window beside another pixel */
        ddnd_split((int32_t)r.out_stride, core, n_cores, &p_begin, &p_end);
    }
#if defined(__riscv)
    const int32_t direct = cout == 1 && kh == 3 && kw == 3 && dil_h == 1 && dil_w == 1
                           && stride_w == 1;
#endif
    /* segment 0: the core's run over every channel; segment 1: its share of a left-over pair */
    for (seg = 0; seg < 2; ++seg) {
        if (seg == 1) {
            if (e_c1 <= e_c0) {
                break;
            }
            p_begin = e_begin;
            p_end = e_end;
            r.weight += (int64_t)e_c0 * k_pad;
            r.bias += e_c0;
            r.multiplier += e_c0;
            r.shift += e_c0;
            r.n_out = e_c1 - e_c0;
            y = out16 ? (void *)((int16_t *)y + (int64_t)e_c0 * r.out_stride)
                      : (void *)((int8_t *)y + (int64_t)e_c0 * r.out_stride);
        }
        oy = p_begin / wo;
        ox = p_begin % wo;
        for (i = p_begin; i < p_end; i += 2) {
            const int32_t iy0 = oy * stride_h - pad_t, ix0 = ox * stride_w - pad_l;
            int32_t i1 = -1;
#if defined(__riscv)
            if (direct && i + 1 < p_end && ox + 1 < wo && iy0 >= 0 && iy0 + 2 < h && ix0 >= 0
                && ix0 + 4 < w) {
                /* one output channel, two interior windows: dot products straight from x */
                int32_t a0, a1;
                ddnd_dot3x3_pair(x + (int64_t)iy0 * w + ix0, (int64_t)h * w, w, weight, cin, &a0, &a1);
                ddnd_rows_put(&r, 0, a0, a1, 1, y, i, i + 1, out16, has_lut);
                if ((ox += 2) >= wo) {
                    ox -= wo;
                    ++oy;
                }
                continue;
            }
#endif
            if (i + 1 < p_end && ox + 1 < wo && kh == 3 && kw == 3 && dil_h == 1 && dil_w == 1
                && stride_w <= 2 && ddnd_pair_inside(iy0, ix0, stride_w, h, w)) {
                /* two interior 3x3 windows of one row: one pass over their input */
                ddnd_im2col3_pair(x, cin, h, w, iy0, ix0, stride_w, r.k_dot, c0, c1);
                i1 = i + 1;
                if ((ox += 2) >= wo) {
                    ox -= wo;
                    ++oy;
                }
            } else {
                ddnd_im2col(x, (int8_t)x_zp, cin, h, w, kh, kw, dil_h, dil_w, iy0, ix0, r.k_dot,
                            reflect, c0);
                if (++ox == wo) {
                    ox = 0;
                    ++oy;
                }
                if (i + 1 < p_end) {
                    ddnd_im2col(x, (int8_t)x_zp, cin, h, w, kh, kw, dil_h, dil_w,
                                oy * stride_h - pad_t, ox * stride_w - pad_l, r.k_dot, reflect, c1);
                    i1 = i + 1;
                    if (++ox == wo) {
                        ox = 0;
                        ++oy;
                    }
                }
            }
            /* one call site: the rows step is inlined here once per kernel variant */
            if (inline_rows && r.fast) {   /* the inlined copy has the usual multiplier's stage only */
                DDND_CONV_ROWS(&r, c0, i1 >= 0 ? c1 : c0, y, i, i1, out16, has_lut);
            } else {
                ddnd_rows_apply(&r, c0, i1 >= 0 ? c1 : c0, y, i, i1, out16);
            }
        }
    }
}

/* ddnd_conv2d for int8 input, groups = 1, int8 output (arguments as the generic kernel, plus
 * the padded row length, the core's scratch and the split). */
DDND_KERNEL void ddnd_conv2d_s8_y8(const int8_t *x, int32_t x_zp, const int8_t *weight,
                                     const int32_t *bias_fold, const int32_t *multiplier,
                                     const int32_t *shift, int32_t y_zp, int32_t stride_h,
                                     int32_t stride_w, int32_t dil_h, int32_t dil_w,
                                     int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                                     int32_t qmin, int32_t qmax, const int8_t *lut, int32_t cin, int32_t h,
                                     int32_t w, int32_t cout, int32_t kh, int32_t kw,
                                     int32_t k_pad, int32_t grouped, int32_t reflect, int8_t *scratch, int8_t *y,
                                     int32_t core, int32_t n_cores)
{
    ddnd_conv2d_s8_body(x, x_zp, weight, bias_fold, multiplier, shift, y_zp, stride_h, stride_w,
                        dil_h, dil_w, pad_t, pad_l, pad_b, pad_r, qmin, qmax, lut, cin, h, w, cout,
                        kh, kw, k_pad, grouped, reflect, scratch, y, 0, lut != NULL, 1, core,
                        n_cores);
}

/* ddnd_conv2d_s8_y8 with int16 output. */
DDND_KERNEL void ddnd_conv2d_s8_y16(const int8_t *x, int32_t x_zp, const int8_t *weight,
                                      const int32_t *bias_fold, const int32_t *multiplier,
                                      const int32_t *shift, int32_t y_zp, int32_t stride_h,
                                      int32_t stride_w, int32_t dil_h, int32_t dil_w,
                                      int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                                      int32_t qmin, int32_t qmax, const int8_t *lut, int32_t cin, int32_t h,
                                      int32_t w, int32_t cout, int32_t kh, int32_t kw,
                                      int32_t k_pad, int32_t grouped, int32_t reflect, int8_t *scratch,
                                      int16_t *y, int32_t core, int32_t n_cores)
{
    ddnd_conv2d_s8_body(x, x_zp, weight, bias_fold, multiplier, shift, y_zp, stride_h, stride_w,
                        dil_h, dil_w, pad_t, pad_l, pad_b, pad_r, qmin, qmax, lut, cin, h, w, cout,
                        kh, kw, k_pad, grouped, reflect, scratch, y, 1, lut != NULL, 0, core,
                        n_cores);
}

/* One border output of a depthwise window at (iy0, ix0): x inside, x_zp on padded taps. One
 * copy (not inlined: the few border columns call it). */
#if defined(__GNUC__)
__attribute__((noinline, unused))
#endif
static int32_t ddnd_dw_border(const int8_t *xp, int32_t x_zp, const int8_t *wk,
                                     int32_t h, int32_t w, int32_t kh, int32_t kw,
                                     int32_t dil_h, int32_t dil_w, int32_t iy0, int32_t ix0)
{
    int32_t acc = 0, ky, kx;
    for (ky = 0; ky < kh; ++ky) {
        const int32_t iy = iy0 + ky * dil_h;
        for (kx = 0; kx < kw; ++kx) {
            const int32_t ix = ix0 + kx * dil_w;
            acc += wk[ky * kw + kx]
                   * ((iy >= 0 && iy < h && ix >= 0 && ix < w) ? xp[(int64_t)iy * w + ix] : x_zp);
        }
    }
    return acc;
}

/* The word of the 4 int8 at p (any alignment: the GAP8 loads it misaligned in one lw) and
 * acc + the dot product of two such words (pv.sdotsp.b on the GAP8; bytes elsewhere). */
#if defined(DDND_TARGET_GAP8)
#define DDND_LDW(p) (*(const uint32_t *)(const void *)(p))
#define DDND_WDOT(acc, a, b) ddnd_sdot4((acc), (a), (b))
#else
static inline uint32_t ddnd_ldw(const int8_t *p)
{
    return (uint32_t)(uint8_t)p[0] | (uint32_t)(uint8_t)p[1] << 8 | (uint32_t)(uint8_t)p[2] << 16
           | (uint32_t)(uint8_t)p[3] << 24;
}
static inline int32_t ddnd_wdot(int32_t acc, uint32_t a, uint32_t b)
{
    int32_t j;
    for (j = 0; j < 32; j += 8) {
        acc += (int32_t)(int8_t)(uint8_t)(a >> j) * (int32_t)(int8_t)(uint8_t)(b >> j);
    }
    return acc;
}
#define DDND_LDW(p) ddnd_ldw(p)
#define DDND_WDOT(acc, a, b) ddnd_wdot((acc), (a), (b))
#endif

/* The usual requantization (as ddnd_rows_put's fast branch: lsh = 0, rsh = -1 - shift in
 * [1, 30], symmetric [qmin, qmax]) of the int32 accumulator t. */
DDND_INLINE int32_t ddnd_rq_usual(int32_t t, int32_t m, int32_t rsh, int32_t zp, int32_t qmax)
{
    t = ddnd_rshift_rn(ddnd_mulh(ddnd_max_lim(t), m), rsh);
    return ddnd_clip_sym(t + zp, qmax);
}

/* ddnd_dwconv2d for int8 input (weight (c, kh kw), bias_fold per channel). Core's slice:
 * channels. Padded taps read x_zp (folded as in ddnd_dot.h). Overflow: |acc| <= kh kw 2^14.
 * The common case (3x3, stride_w 1, dilation 1 or 2, int8 out, no table, the usual
 * multiplier) goes two outputs at a time: each tap row one or two words (misaligned) times
 * the row's weights packed in words (zero bytes between the dilated taps), a tap row off
 * the image zero weights and its x_zp sum(w) in the bias (the same integer sum); the
 * columns whose window crosses the left or right edge take ddnd_dw_border, as every output
 * of the other cases does. */
#if defined(DDND_DOT_SSE2)
/* Eight interior outputs o .. o + 7 of a depthwise 3x3 row (dilation d, stride 1): s[j] = b +
 * sum over ky, kx of w[3 ky + kx] rp[ky][o + j + kx d], exactly (int8 taps widened to int16, pairs of
 * products summed into int32 by pmaddwd; each product below 2^14). Reads rp[ky][o .. o + 7 + 2d]. */
static inline void ddnd_dw3_row8(const int8_t *const *rp, int32_t o, int32_t d, const int16_t *w,
                                 int32_t b, int32_t *s)
{
    const __m128i zero = _mm_setzero_si128();
    __m128i lo = _mm_set1_epi32(b), hi = lo;
    int32_t ky;
    for (ky = 0; ky < 3; ++ky) {
        const int8_t *r = rp[ky] + o;
        __m128i x0 = _mm_loadl_epi64((const __m128i *)(const void *)r);
        __m128i x1 = _mm_loadl_epi64((const __m128i *)(const void *)(r + d));
        __m128i x2 = _mm_loadl_epi64((const __m128i *)(const void *)(r + 2 * d));
        const __m128i w01 = _mm_set1_epi32((int32_t)((uint32_t)(uint16_t)w[3 * ky + 1] << 16
                                                     | (uint16_t)w[3 * ky]));
        const __m128i w2 = _mm_set1_epi32((int32_t)(uint16_t)w[3 * ky + 2]);
        x0 = _mm_srai_epi16(_mm_unpacklo_epi8(x0, x0), 8);
        x1 = _mm_srai_epi16(_mm_unpacklo_epi8(x1, x1), 8);
        x2 = _mm_srai_epi16(_mm_unpacklo_epi8(x2, x2), 8);
        lo = _mm_add_epi32(lo, _mm_add_epi32(_mm_madd_epi16(_mm_unpacklo_epi16(x0, x1), w01),
                                             _mm_madd_epi16(_mm_unpacklo_epi16(x2, zero), w2)));
        hi = _mm_add_epi32(hi, _mm_add_epi32(_mm_madd_epi16(_mm_unpackhi_epi16(x0, x1), w01),
                                             _mm_madd_epi16(_mm_unpackhi_epi16(x2, zero), w2)));
    }
    _mm_storeu_si128((__m128i *)(void *)s, lo);
    _mm_storeu_si128((__m128i *)(void *)(s + 4), hi);
}
#endif

DDND_INLINE void ddnd_dwconv2d_s8_body(const int8_t *x, int32_t x_zp, const int8_t *weight,
                                       const int32_t *bias_fold, const int32_t *multiplier,
                                       const int32_t *shift, int32_t y_zp, int32_t stride_h,
                                       int32_t stride_w, int32_t dil_h, int32_t dil_w,
                                       int32_t pad_t, int32_t pad_l, int32_t pad_b,
                                       int32_t pad_r, int32_t qmin, int32_t qmax, const int8_t *lut, int32_t c,
                                       int32_t h, int32_t w, int32_t kh, int32_t kw, void *y,
                                       int32_t out16, int32_t core, int32_t n_cores)
{
    const int32_t ho = (h + pad_t + pad_b - dil_h * (kh - 1) - 1) / stride_h + 1;
    const int32_t wo = (w + pad_l + pad_r - dil_w * (kw - 1) - 1) / stride_w + 1;
    const int8_t *lut0 = lut != NULL ? lut - qmin : NULL; /* the table's entry for v = 0 */
    int32_t ch, ch_begin, ch_end, oy, ox, ox_lo, ox_hi;
    ddnd_interior(wo, w, stride_w, pad_l, dil_w * (kw - 1), &ox_lo, &ox_hi);
    ddnd_split(c, core, n_cores, &ch_begin, &ch_end);
    for (ch = ch_begin; ch < ch_end; ++ch) {
        const int8_t *xp = x + (int64_t)ch * h * w;
        const int8_t *wk = weight + (int64_t)ch * kh * kw;
        /* bias_fold + acc is the oracle's accumulator, an int32 (|acc| <= kh kw 2^14 + |bias|,
         * below 2^31: the lowering's bound) */
        const int32_t bias = bias_fold[ch];
        const int32_t m = multiplier[ch], sh = shift[ch];
        if (!out16 && lut == NULL && kh == 3 && kw == 3 && stride_w == 1 && dil_w == dil_h
            && (dil_w == 1 || dil_w == 2) && ddnd_rq_fast(m, sh, qmin, qmax)) {
            const int32_t d = dil_w, rsh = -1 - sh;
            int32_t ky;
            /* the pairs' columns [plo, phi): ox_lo .. ox_hi, none when fewer than two */
            const int32_t plo = ox_lo, phi = ox_hi - ox_lo >= 2 ? ox_hi : ox_lo;
            int8_t *yc = (int8_t *)y + ch * ho * wo;
            for (oy = 0; oy < ho; ++oy, yc += wo) {
                const int32_t iy0 = oy * stride_h - pad_t;
                const int8_t *rp[3];
                uint32_t wa[3], wb[3];
                int32_t b = bias;
                for (ky = 0; ky < 3; ++ky) {
                    const int32_t iy = iy0 + ky * d;
                    const int32_t w0 = wk[3 * ky], w1 = wk[3 * ky + 1], w2 = wk[3 * ky + 2];
                    if (iy >= 0 && iy < h) {
                        rp[ky] = xp + iy * w - pad_l;
                        if (d == 1) {  /* (w0, w1, w2, 0) at ix0; ix0 + 1: shifted a byte */
                            wa[ky] = (uint32_t)(uint8_t)w0 | (uint32_t)(uint8_t)w1 << 8
                                     | (uint32_t)(uint8_t)w2 << 16;
                            wb[ky] = 0;
                        } else {  /* (w0, 0, w1, 0) at ix0 and (0, 0, w2, 0) at ix0 + 2 */
                            wa[ky] = (uint32_t)(uint8_t)w0 | (uint32_t)(uint8_t)w1 << 16;
                            wb[ky] = (uint32_t)(uint8_t)w2 << 16;
                        }
                    } else {  /* a row of x_zp: a constant of the row */
                        rp[ky] = xp - pad_l;
                        wa[ky] = wb[ky] = 0;
                        b += x_zp * (w0 + w1 + w2);
                    }
                }
                ox = plo;
#if defined(DDND_DOT_SSE2)
                {   /* x86 hosts: eight outputs a step, the taps' exact sums by pmaddwd */
                    int16_t wr[9];
                    int32_t sv[8], j;
                    for (ky = 0; ky < 3; ++ky) {
                        const int32_t live = wa[ky] != 0 || wb[ky] != 0;
                        for (j = 0; j < 3; ++j) {
                            wr[3 * ky + j] = (int16_t)(live ? wk[3 * ky + j] : 0);
                        }
                    }
                    for (; ox + 8 <= phi; ox += 8) {
                        ddnd_dw3_row8(rp, ox, d, wr, b, sv);
                        for (j = 0; j < 8; ++j) {
                            yc[ox + j] = (int8_t)ddnd_rq_usual(sv[j], m, rsh, y_zp, qmax);
                        }
                    }
                }
#endif
                if (d == 1) {
                    for (; ox < phi; ox += 2) {
                        const int32_t o = ox + 1 < phi ? ox : phi - 2; /* odd: the last pair again */
                        const uint32_t u0 = DDND_LDW(rp[0] + o), u1 = DDND_LDW(rp[1] + o);
                        const uint32_t u2 = DDND_LDW(rp[2] + o);
                        int32_t s0 = DDND_WDOT(b, u0, wa[0]), s1 = DDND_WDOT(b, u0, wa[0] << 8);
                        s0 = DDND_WDOT(s0, u1, wa[1]);
                        s1 = DDND_WDOT(s1, u1, wa[1] << 8);
                        s0 = DDND_WDOT(s0, u2, wa[2]);
                        s1 = DDND_WDOT(s1, u2, wa[2] << 8);
                        yc[o] = (int8_t)ddnd_rq_usual(s0, m, rsh, y_zp, qmax);
                        yc[o + 1] = (int8_t)ddnd_rq_usual(s1, m, rsh, y_zp, qmax);
                    }
                } else {
                    for (; ox < phi; ox += 2) {
                        const int32_t o = ox + 1 < phi ? ox : phi - 2;
                        int32_t s0 = b, s1 = b;
                        for (ky = 0; ky < 3; ++ky) {
                            const uint32_t u = DDND_LDW(rp[ky] + o), v = DDND_LDW(rp[ky] + o + 2);
                            s0 = DDND_WDOT(DDND_WDOT(s0, u, wa[ky]), v, wb[ky]);
                            s1 = DDND_WDOT(DDND_WDOT(s1, u, wa[ky] << 8), v, wb[ky] << 8);
                        }
                        yc[o] = (int8_t)ddnd_rq_usual(s0, m, rsh, y_zp, qmax);
                        yc[o + 1] = (int8_t)ddnd_rq_usual(s1, m, rsh, y_zp, qmax);
                    }
                }
                /* the other columns, [0, plo) and [phi, wo) */
                for (ox = plo > 0 ? 0 : phi; ox < wo; ox = ox + 1 == plo ? phi : ox + 1) {
                    yc[ox] = (int8_t)ddnd_rq_usual(
                        bias + ddnd_dw_border(xp, x_zp, wk, h, w, 3, 3, d, d, iy0, ox - pad_l), m,
                        rsh, y_zp, qmax);
                }
            }
            continue;
        }
        {  /* any other channel: every output by ddnd_dw_border (shorter code) */
            const ddnd_rq_t q = ddnd_rq_make(multiplier[ch], shift[ch]);
            for (oy = 0; oy < ho; ++oy) {
                const int64_t yrow = ((int64_t)ch * ho + oy) * wo;
                for (ox = 0; ox < wo; ++ox) {
                    const int32_t acc = ddnd_dw_border(xp, x_zp, wk, h, w, kh, kw, dil_h, dil_w,
                                                       oy * stride_h - pad_t, ox * stride_w - pad_l);
                    ddnd_put(y, yrow + ox, out16, ddnd_rq_apply(&q, bias + acc, y_zp, qmin, qmax),
                             lut0);
                }
            }
        }
    }
}

/* ddnd_dwconv2d, int8 input and output (arguments as the generic kernel, plus the split). */
DDND_KERNEL void ddnd_dwconv2d_s8_y8(const int8_t *x, int32_t x_zp, const int8_t *weight,
                                       const int32_t *bias_fold, const int32_t *multiplier,
                                       const int32_t *shift, int32_t y_zp, int32_t stride_h,
                                       int32_t stride_w, int32_t dil_h, int32_t dil_w,
                                       int32_t pad_t, int32_t pad_l, int32_t pad_b,
                                       int32_t pad_r, int32_t qmin, int32_t qmax, const int8_t *lut, int32_t c,
                                       int32_t h, int32_t w, int32_t kh, int32_t kw, int8_t *y,
                                       int32_t core, int32_t n_cores)
{
    ddnd_dwconv2d_s8_body(x, x_zp, weight, bias_fold, multiplier, shift, y_zp, stride_h,
                          stride_w, dil_h, dil_w, pad_t, pad_l, pad_b, pad_r, qmin, qmax, lut, c, h,
                          w, kh, kw, y, 0, core, n_cores);
}

/* ddnd_dwconv2d_s8_y8 with int16 output. */
DDND_KERNEL void ddnd_dwconv2d_s8_y16(const int8_t *x, int32_t x_zp, const int8_t *weight,
                                        const int32_t *bias_fold, const int32_t *multiplier,
                                        const int32_t *shift, int32_t y_zp, int32_t stride_h,
                                        int32_t stride_w, int32_t dil_h, int32_t dil_w,
                                        int32_t pad_t, int32_t pad_l, int32_t pad_b,
                                        int32_t pad_r, int32_t qmin, int32_t qmax, const int8_t *lut, int32_t c,
                                        int32_t h, int32_t w, int32_t kh, int32_t kw, int16_t *y,
                                        int32_t core, int32_t n_cores)
{
    ddnd_dwconv2d_s8_body(x, x_zp, weight, bias_fold, multiplier, shift, y_zp, stride_h,
                          stride_w, dil_h, dil_w, pad_t, pad_l, pad_b, pad_r, qmin, qmax, lut, c, h,
                          w, kh, kw, y, 1, core, n_cores);
}

/* The k_pad-byte row r of a (rows, k) int8 matrix: a itself when k == k_pad, else a copy
 * zero-padded from k into col. */
static inline const int8_t *ddnd_padded_row(const int8_t *a, int32_t r, int32_t k,
                                            int32_t k_pad, int8_t *col)
{
    int32_t i;
    if (k == k_pad) {
        return a + (int64_t)r * k;
    }
    for (i = 0; i < k_pad; ++i) {
        col[i] = i < k ? a[(int64_t)r * k + i] : 0;
    }
    return col;
}

/* ddnd_matmul for int8 a (rows, k): weight_t is the transposed weight (n, k_pad), bias_fold
 * = bias - a_zp sum_i weight[i][j]. Core's slice: rows, two at a time. Overflow: ddnd_dot2x2. */
DDND_INLINE void ddnd_matmul_s8_body(const int8_t *a, const int8_t *weight_t,
                                     const int32_t *bias_fold, const int32_t *multiplier,
                                     const int32_t *shift, int32_t y_zp, int32_t qmin,
                                     int32_t qmax, const int8_t *lut, int32_t rows, int32_t k, int32_t n,
                                     int32_t k_pad, int8_t *scratch, void *y, int32_t out16,
                                     int32_t core, int32_t n_cores)
{
    ddnd_rows_t r;
    int32_t row, begin, end;
    r.weight = weight_t;
    r.bias = bias_fold;
    r.multiplier = multiplier;
    r.shift = shift;
    r.n_out = n;
    r.k = k_pad;
    r.k_dot = DDND_KDOT(k, k_pad);
    r.grouped = 1;
    r.y_zp = y_zp;
    r.qmin = qmin;
    r.qmax = qmax;
    r.lut = lut != NULL ? lut - qmin : NULL; /* the table's entry for v = 0 */
    r.out_stride = 1;
    r.fast = ddnd_rows_fast(&r);
    ddnd_split(rows, core, n_cores, &begin, &end);
    for (row = begin; row < end; row += 2) {
        const int8_t *c0 = ddnd_padded_row(a, row, k, k_pad, scratch);
        if (row + 1 < end) {
            const int8_t *c1 = ddnd_padded_row(a, row + 1, k, k_pad, scratch + k_pad);
            ddnd_rows_apply(&r, c0, c1, y, row * n, (row + 1) * n, out16);
        } else {
            ddnd_rows_apply(&r, c0, c0, y, row * n, -1, out16);
        }
    }
}

/* ddnd_matmul, int8 in and out (the generic arguments but a_zp, which bias_fold holds). */
DDND_KERNEL void ddnd_matmul_s8_y8(const int8_t *a, const int8_t *weight_t,
                                     const int32_t *bias_fold, const int32_t *multiplier,
                                     const int32_t *shift, int32_t y_zp, int32_t qmin,
                                     int32_t qmax, const int8_t *lut, int32_t rows, int32_t k, int32_t n,
                                     int32_t k_pad, int8_t *scratch, int8_t *y, int32_t core,
                                     int32_t n_cores)
{
    ddnd_matmul_s8_body(a, weight_t, bias_fold, multiplier, shift, y_zp, qmin, qmax, lut, rows, k,
                        n, k_pad, scratch, y, 0, core, n_cores);
}

/* ddnd_matmul_s8_y8 with int16 output. */
DDND_KERNEL void ddnd_matmul_s8_y16(const int8_t *a, const int8_t *weight_t,
                                      const int32_t *bias_fold, const int32_t *multiplier,
                                      const int32_t *shift, int32_t y_zp, int32_t qmin,
                                      int32_t qmax, const int8_t *lut, int32_t rows, int32_t k, int32_t n,
                                      int32_t k_pad, int8_t *scratch, int16_t *y, int32_t core,
                                      int32_t n_cores)
{
    ddnd_matmul_s8_body(a, weight_t, bias_fold, multiplier, shift, y_zp, qmin, qmax, lut, rows, k,
                        n, k_pad, scratch, y, 1, core, n_cores);
}

/* The rows [begin, end) of ddnd_matmul_act_s8_y8 for any k: rows of y accumulated
 * DDND_JBLOCK columns at a time (b's rows are contiguous), each term (a - a_zp)(b - b_zp). */
DDND_INLINE void ddnd_matmul_act_rows(const int8_t *a, int32_t a_zp, const int8_t *b,
                                      int32_t b_zp, int32_t multiplier, int32_t shift,
                                      int32_t y_zp, int32_t qmin, int32_t qmax, int32_t m,
                                      int32_t k, int32_t n, int32_t begin, int32_t end, int8_t *y)
{
    int32_t row, j0, j, t;
    for (row = begin; row < end; ++row) {
        const int8_t *arow = a + (int64_t)row * k;
        const int8_t *bmat = b + (int64_t)(row / m) * k * n;
        for (j0 = 0; j0 < n; j0 += DDND_JBLOCK) {
            const int32_t jn = n - j0 < DDND_JBLOCK ? n - j0 : DDND_JBLOCK;
            int32_t acc[DDND_JBLOCK] = {0};
            for (t = 0; t < k; ++t) {
                const int32_t av = arow[t] - a_zp;
                const int8_t *brow = bmat + (int64_t)t * n + j0;
                if (jn == DDND_JBLOCK) {
                    for (j = 0; j < DDND_JBLOCK; ++j) { /* fixed trip count: vectorised */
                        acc[j] += av * (brow[j] - b_zp);
                    }
                } else {
                    for (j = 0; j < jn; ++j) {
                        acc[j] += av * (brow[j] - b_zp);
                    }
                }
            }
            for (j = 0; j < jn; ++j) {
                y[(int64_t)row * n + j0 + j] =
                    (int8_t)ddnd_requantize(acc[j], multiplier, shift, y_zp, qmin, qmax);
            }
        }
    }
}

/* The 4 bytes at p as a word (p 4-byte aligned on the GAP8). */
DDND_INLINE uint32_t ddnd_ld32(const int8_t *p)
{
#if defined(DDND_TARGET_GAP8)
    return *(const uint32_t *)(const void *)p;
#else
    uint32_t w;
    memcpy(&w, p, 4);
    return w;
#endif
}

/* acc + the dot product of the 4 int8 of the words a and b (pv.sdotsp.b on the GAP8; byte i
 * of a word is the int8 at address + i, both stored the same way). */
DDND_INLINE int32_t ddnd_sdot4w(int32_t acc, uint32_t a, uint32_t b)
{
#if defined(DDND_TARGET_GAP8)
    return ddnd_sdot4(acc, a, b);
#else
    int8_t x[4], y[4];
    memcpy(x, &a, 4);
    memcpy(y, &b, 4);
    return acc + x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3];
#endif
}

/* The sum of the k int8 at p (k a multiple of 4). */
DDND_INLINE int32_t ddnd_sum_s8(const int8_t *p, int32_t k)
{
    int32_t s = 0, t;
    for (t = 0; t < k; t += 4) {
        s = ddnd_sdot4w(s, ddnd_ld32(p + t), 0x01010101u);
    }
    return s;
}

/* s[r] = a_r.c for the 4 rows a0 + r k over k int8 (k a multiple of 4), raw products, from
 * byte t0 to k then from 0 to t0 (a multiple of 4: the cores start apart, in other L1 banks);
 * with sums, sum[r] = the sum of row r in the same loop. */
DDND_INLINE void ddnd_act_dot4x1(const int8_t *a0, int32_t k, const int8_t *c, int32_t sums,
                                 int32_t t0, int32_t s[4], int32_t sum[4])
{
    const int8_t *a1 = a0 + k, *a2 = a1 + k, *a3 = a2 + k;
    int32_t s0 = 0, s1 = 0, s2 = 0, s3 = 0, u0 = 0, u1 = 0, u2 = 0, u3 = 0, t, lo, hi, part;
    for (part = 0; part < 2; ++part) {
        lo = part == 0 ? t0 : 0;
        hi = part == 0 ? k : t0;
        if (sums) {
            for (t = lo; t < hi; t += 4) {
                const uint32_t w0 = ddnd_ld32(a0 + t), w1 = ddnd_ld32(a1 + t);
                const uint32_t w2 = ddnd_ld32(a2 + t), w3 = ddnd_ld32(a3 + t), wc = ddnd_ld32(c + t);
                s0 = ddnd_sdot4w(s0, w0, wc);
                s1 = ddnd_sdot4w(s1, w1, wc);
                s2 = ddnd_sdot4w(s2, w2, wc);
                s3 = ddnd_sdot4w(s3, w3, wc);
                u0 = ddnd_sdot4w(u0, w0, 0x01010101u);
                u1 = ddnd_sdot4w(u1, w1, 0x01010101u);
                u2 = ddnd_sdot4w(u2, w2, 0x01010101u);
                u3 = ddnd_sdot4w(u3, w3, 0x01010101u);
            }
        } else {
            for (t = lo; t < hi; t += 4) {
                const uint32_t wc = ddnd_ld32(c + t);
                s0 = ddnd_sdot4w(s0, ddnd_ld32(a0 + t), wc);
                s1 = ddnd_sdot4w(s1, ddnd_ld32(a1 + t), wc);
                s2 = ddnd_sdot4w(s2, ddnd_ld32(a2 + t), wc);
                s3 = ddnd_sdot4w(s3, ddnd_ld32(a3 + t), wc);
            }
        }
    }
    s[0] = s0;
    s[1] = s1;
    s[2] = s2;
    s[3] = s3;
    sum[0] = u0;
    sum[1] = u1;
    sum[2] = u2;
    sum[3] = u3;
}

/* The dot product of a and c over k int8 (k a multiple of 4), raw products, and the sum of a. */
DDND_INLINE int32_t ddnd_act_dot1(const int8_t *a, const int8_t *c, int32_t k, int32_t *sum)
{
    int32_t d = 0, u = 0, t;
    for (t = 0; t < k; t += 4) {
        const uint32_t w = ddnd_ld32(a + t);
        d = ddnd_sdot4w(d, w, ddnd_ld32(c + t));
        u = ddnd_sdot4w(u, w, 0x01010101u);
    }
    *sum = u;
    return d;
}

/* The requantization of ddnd_matmul_act_s8_y8's one multiplier: q made once, and the constants
 * of its usual form (ddnd_rq_fast: rsh = -1 - shift, as in ddnd_rows_put). */
typedef struct {
    ddnd_rq_t q;
    int32_t m, rsh, rnd, y_zp, qmin, qmax;
} ddnd_act_rq_t;

/* acc requantized; fast (a constant where inlined): the usual form, y = (mulh(acc, m) +
 * 2^(rsh - 1)) >> rsh, + y_zp, clipped, ddnd_rq_gap8's with its lower clamp to -(2^31 - 1)
 * left out: the accumulators here are the oracle's, |acc| <= k 255^2 < 2^31 - 1. */
DDND_INLINE int32_t ddnd_act_rq(const ddnd_act_rq_t *r, int32_t fast, int32_t acc)
{
    if (fast) {
        const int32_t v = ((int32_t)(((int64_t)acc * r->m) >> 32) + r->rnd) >> r->rsh;
        return ddnd_clip_sym(v + r->y_zp, r->qmax);
    }
    return ddnd_rq_apply(&r->q, acc, r->y_zp, r->qmin, r->qmax);
}

/* Column j of the (k, n) int8 matrix b (b points at its first element) as k bytes at dst. */
DDND_INLINE void ddnd_act_gather(const int8_t *b, int32_t k, int32_t n, int8_t *dst)
{
    const int8_t *src = b;
    int32_t t;
    for (t = 0; t + 4 <= k; t += 4, src += 4 * n) {
        const int8_t v0 = src[0], v1 = src[n], v2 = src[2 * n], v3 = src[3 * n];
        dst[t] = v0;
        dst[t + 1] = v1;
        dst[t + 2] = v2;
        dst[t + 3] = v3;
    }
    for (; t < k; ++t, src += n) {
        dst[t] = src[0];
    }
}

/* (int32)(a + b + c) modulo 2^32. */
DDND_INLINE int32_t ddnd_add3(int32_t a, int32_t b, int32_t c)
{
    return (int32_t)((uint32_t)a + (uint32_t)b + (uint32_t)c);
}

/* ddnd_matmul_act_s8_y8's packed path on the core's columns [begin, end) (see there); fast is
 * a constant where this is inlined. */
DDND_INLINE void ddnd_act_body(const ddnd_act_rq_t *r, int32_t fast, const int8_t *a,
                               int32_t a_zp, const int8_t *b, int32_t b_zp, int32_t batch,
                               int32_t m, int32_t k, int32_t n, int32_t cols, int32_t begin,
                               int32_t end, int32_t core, int8_t *scratch, int8_t *y)
{
    int32_t *rsum = (int32_t *)(void *)scratch;
    int8_t *packed = scratch + 4 * m;
    /* where each core starts along k: 8 bytes (2 L1 banks) apart */
    const int32_t t0 = (core * 8) % k;
    int32_t s, j0, jj, i, q;
    for (s = 0; s < batch; ++s) {
        const int8_t *as = a + (int64_t)s * m * k, *bs = b + (int64_t)s * k * n;
        int8_t *ys = y + (int64_t)s * m * n;
        /* the row terms: k a_zp b_zp - b_zp sum_t a[i][t] (modulo 2^32) */
        const uint32_t kzz = (uint32_t)k * (uint32_t)a_zp * (uint32_t)b_zp;
        if (cols == 1) {     /* long rows: 4 rows x 1 column, the row sums in the same loop */
            for (j0 = begin; j0 < end; ++j0) {
                int32_t cs;
                ddnd_act_gather(bs + j0, k, n, packed);
                cs = a_zp == 0 ? 0 : (int32_t)(0u - (uint32_t)a_zp * (uint32_t)ddnd_sum_s8(packed, k));
                for (i = 0; i + 4 <= m; i += 4) {
                    int32_t d[4], u[4];
                    ddnd_act_dot4x1(as + (int64_t)i * k, k, packed, b_zp != 0, t0, d, u);
                    for (q = 0; q < 4; ++q) {
                        const int32_t row = (int32_t)(kzz - (uint32_t)b_zp * (uint32_t)u[q]);
                        ys[(int64_t)(i + q) * n + j0] = (int8_t)ddnd_act_rq(r, fast, ddnd_add3(d[q], row, cs));
                    }
                }
                for (; i < m; ++i) {
                    int32_t u;
                    const int32_t d = ddnd_act_dot1(as + (int64_t)i * k, packed, k, &u);
                    const int32_t row = (int32_t)(kzz - (uint32_t)b_zp * (uint32_t)u);
                    ys[(int64_t)i * n + j0] = (int8_t)ddnd_act_rq(r, fast, ddnd_add3(d, row, cs));
                }
            }
            continue;
        }
        for (i = 0; i < m; ++i) {
            rsum[i] = b_zp == 0 ? (int32_t)kzz
                      : (int32_t)(kzz - (uint32_t)b_zp * (uint32_t)ddnd_sum_s8(as + (int64_t)i * k, k));
        }
        for (j0 = begin; j0 < end; j0 += cols) {
            const int32_t jn = end - j0 < cols ? end - j0 : cols;
            /* the block's columns from the core's own first one on (4 columns, one L1 bank of
             * each row of b and y, apart), so that the cores' strided reads and stores of one
             * step fall in other banks */
            const int32_t jr = (4 * core) % jn;
            for (q = 0, jj = jr; q < jn; ++q, jj = jj + 1 == jn ? 0 : jj + 1) {
                ddnd_act_gather(bs + j0 + jj, k, n, packed + (int64_t)jj * k);
            }
            for (q = 0, jj = jr; q < jn; q += 2) {     /* two columns with every row */
                const int32_t j1 = jj + 1 == jn ? 0 : jj + 1, two = q + 1 < jn;
                const int8_t *c0 = packed + (int64_t)jj * k, *c1 = packed + (int64_t)j1 * k;
                const int32_t cs0 = a_zp == 0 ? 0 : (int32_t)(0u - (uint32_t)a_zp * (uint32_t)ddnd_sum_s8(c0, k));
                const int32_t cs1 = a_zp == 0 ? 0 : (int32_t)(0u - (uint32_t)a_zp * (uint32_t)ddnd_sum_s8(c1, k));
                int8_t *y0 = ys + j0 + jj, *y1 = ys + j0 + j1;
                const int8_t *ar = as;
                if (k == 8 && two) {   /* the attention's short rows: the columns in registers */
                    const uint32_t w0 = ddnd_ld32(c0), w1 = ddnd_ld32(c0 + 4);
                    const uint32_t w2 = ddnd_ld32(c1), w3 = ddnd_ld32(c1 + 4);
                    for (i = 0; i < m; ++i, ar += 8, y0 += n, y1 += n) {
                        const uint32_t x0 = ddnd_ld32(ar), x1 = ddnd_ld32(ar + 4);
                        const int32_t rs = rsum[i];
                        const int32_t d0 = ddnd_sdot4w(ddnd_sdot4w(0, x0, w0), x1, w1);
                        const int32_t d1 = ddnd_sdot4w(ddnd_sdot4w(0, x0, w2), x1, w3);
                        *y0 = (int8_t)ddnd_act_rq(r, fast, ddnd_add3(d0, rs, cs0));
                        *y1 = (int8_t)ddnd_act_rq(r, fast, ddnd_add3(d1, rs, cs1));
                    }
                } else {
                    for (i = 0; i < m; ++i, ar += k, y0 += n, y1 += n) {
                        int32_t d0 = 0, d1 = 0, t;
                        for (t = 0; t < k; t += 4) {
                            const uint32_t x = ddnd_ld32(ar + t);
                            d0 = ddnd_sdot4w(d0, x, ddnd_ld32(c0 + t));
                            d1 = ddnd_sdot4w(d1, x, ddnd_ld32(c1 + t));
                        }
                        *y0 = (int8_t)ddnd_act_rq(r, fast, ddnd_add3(d0, rsum[i], cs0));
                        if (two) {
                            *y1 = (int8_t)ddnd_act_rq(r, fast, ddnd_add3(d1, rsum[i], cs1));
                        }
                    }
                }
                jj = j1 + 1 == jn ? 0 : j1 + 1;
            }
        }
    }
}

/* ddnd_matmul_act for int8 a (batch, m, k) and b (batch, k, n), int8 output.
 * k a multiple of 4 (a's rows 4-byte aligned): the core's share of the columns of b
 * (ddnd_split of n), cols at a time, is packed into its scratch as rows of k bytes (the
 * columns transposed), then dotted with the rows of a by 4-byte dot products on the raw int8.
 * The zero points come in after:
 *   acc = sum a b - b_zp sum_t a - a_zp sum_t b + k a_zp b_zp.
 * cols > 1: each column with every row, the row sums of a made once per batch (at the start
 * of the scratch); cols == 1 (long rows): 4 rows x 1 column a step, the row sums in the same
 * loop. scratch: 4 m + cols k bytes, 4-byte aligned. Overflow: |a b| <= 2^14, so the raw dot
 * stays below 2^29 for k <= 2^15, each correction below 2^30 in magnitude; they are added
 * modulo 2^32 (uint32), and the sum is the oracle's accumulator, |acc| <= k 255^2 < 2^31,
 * exactly. Any other k: rows of y over the cores (ddnd_matmul_act_rows), DDND_JBLOCK columns
 * at a time. The emitter's condition for this kernel is k <= 2^15. */
DDND_KERNEL void ddnd_matmul_act_s8_y8(const int8_t *a, int32_t a_zp, const int8_t *b,
                                         int32_t b_zp, int32_t multiplier, int32_t shift,
                                         int32_t y_zp, int32_t qmin, int32_t qmax,
                                         int32_t batch, int32_t m, int32_t k, int32_t n,
                                         int32_t cols, int8_t *scratch, int8_t *y,
                                         int32_t core, int32_t n_cores)
{
    int32_t begin, end;
    ddnd_act_rq_t r;
    if ((k & 3) != 0 || cols < 1) {
        ddnd_split(batch * m, core, n_cores, &begin, &end);
        ddnd_matmul_act_rows(a, a_zp, b, b_zp, multiplier, shift, y_zp, qmin, qmax, m, k, n,
                             begin, end, y);
        return;
    }
    ddnd_split(n, core, n_cores, &begin, &end);
    if (begin >= end) {
        return;
    }
    r.q = ddnd_rq_make(multiplier, shift);
    r.m = multiplier;
    r.rsh = -1 - shift;
    r.y_zp = y_zp;
    r.qmin = qmin;
    r.qmax = qmax;
    if (ddnd_rq_fast(multiplier, shift, qmin, qmax)) {
        r.rnd = (int32_t)1 << (r.rsh - 1);
        ddnd_act_body(&r, 1, a, a_zp, b, b_zp, batch, m, k, n, cols, begin, end, core, scratch, y);
    } else {
        r.rnd = 0;
        ddnd_act_body(&r, 0, a, a_zp, b, b_zp, batch, m, k, n, cols, begin, end, core, scratch, y);
    }
}

#endif /* DDND_KERNELS_FAST_H */
