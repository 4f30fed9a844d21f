/* ddnd_kernels.h: the integer kernels of the sq8 scheme, one per IntGraph op.
 *
 * One to one with ddnd_deploy/quant/kernels.py: the same name with a ddnd_ prefix and the
 * numpy arguments in the same order; the shapes, the element types (DDND_INT8...) and the
 * output follow. All arithmetic is integer (int32 and int64), rounding is in ddnd_arith.h
 * (ddnd_requantize follows the network's DDND_ROUNDING_ORT; the *_gap8 kernels below are the
 * gap8 forms of the ops whose ort form emulates float32), every result is saturated to
 * [qmin, qmax]. Tensors are contiguous row-major (NCHW with
 * batch 1). The overflow argument of each accumulator is in ddnd_kernels.c.
 *
 * These are the generic kernels (any element type, one core). The hot ops' specialised,
 * multi-core fast paths, chosen by the emitter where the types allow, are in
 * ddnd_kernels_fast.h; they give the same bits.
 */
#ifndef DDND_KERNELS_H
#define DDND_KERNELS_H

#include <stdint.h>

enum { DDND_INT8 = 0, DDND_UINT8 = 1, DDND_INT16 = 2, DDND_INT32 = 3 };

/* Grouped conv, weight (cout, cin/groups, kh, kw); pads top, left, bottom, right. */
void ddnd_conv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                 const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                 int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w,
                 int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, int32_t groups,
                 int32_t qmin, int32_t qmax,
                 int32_t x_dtype, int32_t cin, int32_t h, int32_t w, int32_t cout, int32_t kh,
                 int32_t kw, void *y, int32_t y_dtype);

/* Depthwise conv, weight (c, 1, kh, kw): ddnd_conv2d with groups = c. */
void ddnd_dwconv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                   const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                   int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w,
                   int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                   int32_t qmin, int32_t qmax,
                   int32_t x_dtype, int32_t c, int32_t h, int32_t w, int32_t kh, int32_t kw,
                   void *y, int32_t y_dtype);

/* 1x1 conv, weight (cout, cin); hw = H * W. */
void ddnd_pointwise(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                    const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                    int32_t qmin, int32_t qmax,
                    int32_t x_dtype, int32_t cin, int32_t hw, int32_t cout, void *y,
                    int32_t y_dtype);

/* (rows, k) activation times int8 weight (k, n) plus bias (n), per-n requantization. */
void ddnd_matmul(const void *a, int32_t a_zp, const int8_t *weight, const int32_t *bias,
                 const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                 int32_t qmin, int32_t qmax,
                 int32_t a_dtype, int32_t rows, int32_t k, int32_t n, void *y, int32_t y_dtype);

/* (batch, m, k) @ (batch, k, n) of two activations, one multiplier. */
void ddnd_matmul_act(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                     int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                     int32_t a_dtype, int32_t b_dtype, int32_t batch, int32_t m, int32_t k,
                     int32_t n, void *y, int32_t y_dtype);

/* y = table[x - in_min] for n elements; the table has the output's type. */
void ddnd_lut(const void *x, const void *table, int32_t in_min,
              int32_t x_dtype, int32_t n, void *y, int32_t y_dtype);

/* A monotone 16-bit-input table kept as its n_steps sorted thresholds (see quant/kernels.py
 * lut_steps): y = y0 + number of thresholds <= x. */
void ddnd_lut_steps(const void *x, const int16_t *thresholds, int32_t n_steps, int32_t y0,
                    int32_t x_dtype, int32_t n, void *y, int32_t y_dtype);

/* Elementwise add on raw operands (zero points folded into fixed, see quant/kernels.py add);
 * a has the output's 4-D shape dims, b is read with b_strides (0 where it broadcasts). */
void ddnd_add(const void *a, const void *b, int32_t a_mant, int32_t b_mant, int32_t a_shift,
              int32_t b_shift, int64_t fixed, int32_t right, int32_t qmin, int32_t qmax,
              int32_t b_scalar, int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
              const int32_t b_strides[4], void *y, int32_t y_dtype);

/* Elementwise multiply, b broadcast as in ddnd_add. */
void ddnd_mul(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t multiplier,
              int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
              int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
              const int32_t b_strides[4], void *y, int32_t y_dtype);

/* Change scale, zero point and type of n elements. */
void ddnd_requant(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift, int32_t y_zp,
                  int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t n, void *y,
                  int32_t y_dtype);

/* Concatenate n_inputs tensors seen as (outer, inner[i]) along their inner part, each
 * requantized to the output. */
void ddnd_concat(const void *const *xs, const int32_t *x_zps, const int32_t *multipliers,
                 const int32_t *shifts, int32_t y_zp, int32_t qmin, int32_t qmax,
                 int32_t n_inputs, const int32_t *x_dtypes, int32_t outer,
                 const int32_t *inner, void *y, int32_t y_dtype);

/* Bilinear x2 (half-pixel, edge clamped) of planes x h x w. */
void ddnd_upsample2x(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                     int32_t exp, int32_t y_zp, int32_t qmin, int32_t qmax,
                     int32_t x_dtype, int32_t planes, int32_t h, int32_t w, void *y,
                     int32_t y_dtype);
/* The same with each input's float32 value (as an integer on one 2^exp grid) from a table. */
void ddnd_upsample2x_table(const void *x, const int64_t *table, int32_t in_min,
                           int32_t out_mant, int32_t exp, int32_t y_zp, int32_t qmin,
                           int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h, int32_t w,
                           void *y, int32_t y_dtype);

/* Output rows oy0 .. oy1 of the bilinear x2 of planes x h x w, from a band of band_h input
 * rows starting at row0 (the rows those outputs read, program.up2_band), into y, which holds
 * rows y_row0 .. y_row0 + y_rows of every plane (cores split a tile's rows this way). */
void ddnd_upsample2x_rows(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                          int32_t exp, int32_t y_zp, int32_t qmin, int32_t qmax,
                          int32_t x_dtype, int32_t planes, int32_t band_h, int32_t w,
                          int32_t row0, int32_t h, int32_t oy0, int32_t oy1, int32_t y_row0,
                          int32_t y_rows, void *y, int32_t y_dtype);

/* Reflection padding of planes x h x w; y has the same type as x. */
void ddnd_pad_reflect(const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                      int32_t pad_r, int32_t dtype, int32_t planes, int32_t h, int32_t w,
                      void *y);

/* Average pool, count_include_pad (multiplier encodes 1 / (kh kw)). */
void ddnd_avgpool(const void *x, int32_t x_zp, int32_t kh, int32_t kw, int32_t stride_h,
                  int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                  int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                  int32_t x_dtype, int32_t c, int32_t h, int32_t w, void *y, int32_t y_dtype);

/* Integer LayerNorm over the last axis of (rows, c). */
void ddnd_layernorm(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                    int64_t eps_q, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                    int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype);

/* Softmax over the last axis of (rows, c), exp by the int32 table exp_lut. */
void ddnd_softmax(const void *x, const int32_t *exp_lut, int32_t multiplier, int32_t shift,
                  int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                  int32_t c, void *y, int32_t y_dtype);

/* L2 normalisation over the last axis of (rows, c). */
void ddnd_l2norm(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier, int32_t shift,
                 int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                 int32_t c, void *y, int32_t y_dtype);

/* Permute the axes of a rank <= 4 tensor of dims (y's axis i is x's axis perm[i]). */
void ddnd_transpose(const void *x, const int32_t perm[4], int32_t dtype, int32_t rank,
                    const int32_t dims[4], void *y);

/* Take n_indices entries along an axis of x seen as (outer, axis_len, inner). */
void ddnd_gather(const void *x, const int32_t *indices, int32_t n_indices, int32_t dtype,
                 int32_t outer, int32_t axis_len, int32_t inner, void *y);

/* Reshape is a copy when the buffers differ (none when they are the same). */
void ddnd_reshape(const void *x, int32_t dtype, int32_t n, void *y);

/* ---- the gap8 forms (quant/kernels.py *_gap8): exact integer sums, one 32-bit
 * requantization per element; emitted for graphs lowered with the gap8 rounding. ---------- */

/* acc = a_mult (a - a_zp) + b_mult (b - b_zp), y = round(acc / 2^shift) + y_zp (b broadcast as in
 * ddnd_add). */
void ddnd_add_gap8(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t a_mult,
                   int32_t b_mult, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                   int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                   const int32_t b_strides[4], void *y, int32_t y_dtype);

/* y = (a_mult a + table[b - b_min]) >> shift, saturated: ORT's QLinearAdd tabulated per b code. */
void ddnd_add_table_gap8(const void *a, const void *b, int32_t a_mult, const int32_t *table,
                         int32_t b_min, int32_t shift, int32_t qmin, int32_t qmax,
                         int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                         const int32_t b_strides[4], void *y, int32_t y_dtype);

/* Bilinear x2: the exact weighted sum of four taps (weights k / 16), one requantization by
 * (multiplier, shift) = s_x / (16 s_y). */
void ddnd_upsample2x_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift,
                          int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                          int32_t planes, int32_t h, int32_t w, void *y, int32_t y_dtype);
/* The same with each input's value d from an int32 table (on its own scale, zero point 0). */
void ddnd_upsample2x_table_gap8(const void *x, const int32_t *table, int32_t in_min,
                                int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin,
                                int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h,
                                int32_t w, void *y, int32_t y_dtype);
/* Output rows oy0 .. oy1 of either (table NULL: d = x - x_zp), banded as ddnd_upsample2x_rows. */
void ddnd_upsample2x_gap8_rows(const void *x, int32_t x_zp, const int32_t *table,
                               int32_t in_min, int32_t multiplier, int32_t shift, int32_t y_zp,
                               int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t planes,
                               int32_t band_h, int32_t w, int32_t row0, int32_t h, int32_t oy0,
                               int32_t oy1, int32_t y_row0, int32_t y_rows, void *y,
                               int32_t y_dtype);

/* Integer LayerNorm over the last axis of (rows, c), 32-bit per element. */
void ddnd_layernorm_gap8(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                         int64_t eps_q, int32_t q_bits, int32_t shift, int32_t y_zp,
                         int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows, int32_t c,
                         void *y, int32_t y_dtype);

/* Softmax over the last axis of (rows, c), one requantization per element. */
void ddnd_softmax_gap8(const void *x, const int32_t *exp_lut, int32_t multiplier, int32_t shift,
                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                       int32_t c, void *y, int32_t y_dtype);

/* L2 normalisation over the last axis of (rows, c), one requantization per element. */
void ddnd_l2norm_gap8(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier,
                      int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                      int32_t rows, int32_t c, void *y, int32_t y_dtype);

#endif /* DDND_KERNELS_H */
