/* ddnd_kernels.h: the integer kernels of the sq8 scheme, one per IntGraph op.
 *
 * One to one with ddnd_deploy/intops/kernels.py: the same name with a ddnd_ prefix and the
 * numpy arguments in the same order; the shapes, the element types (DDND_INT8...) and the
 * output follow, then (core, n_cores). All arithmetic is integer (int32 and int64), rounding
 * is in ddnd_arith.h, every result is saturated to [qmin, qmax]; the one exception is the ort
 * form's ddnd_layernorm_f32 (ORT's float32 LayerNorm, ddnd_kernels_f32.c, ort builds only,
 * soft float on the GAP8). Tensors are contiguous
 * row-major (NCHW with batch 1). The overflow argument of each accumulator is in
 * ddnd_kernels.c (ddnd_requantize follows the network's DDND_ROUNDING_ORT; the *_gap8 kernels
 * are the gap8 forms of the ops whose ort form emulates float32).
 *
 * Parallelism: every kernel takes (core, n_cores) and computes only core's share of the
 * output (ddnd_share: flat output elements, or rows for the row-wise LayerNorm, L2 norm and
 * softmax); the shares of cores 0 .. n_cores - 1 cover the output exactly once and every
 * element is computed as by one core, so the result does not depend on n_cores (the host and
 * qemu builds run the cores one after another, the GAP8 all at once). A core writes only its
 * share of y and reads only x, so x and y must not overlap (except ddnd_reshape's x == y, and
 * an element-wise kernel's x == y).
 *
 * Type signatures: the generic entry points take the element types as arguments; the hot
 * signatures have their own entry points (suffix _s8_y8: int8 operands and output; _s16_y8;
 * _b8: data movement of any 8-bit type), the same body compiled with the types fixed, so
 * they read and write without a per-element type switch. The emitter (emit/calls.py) picks
 * them by the node's types. The fast convolution and matmul paths are in
 * ddnd_kernels_fast.h; they give the same bits as the generic ones here.
 */
#ifndef DDND_KERNELS_H
#define DDND_KERNELS_H

#include <stdint.h>

enum { DDND_INT8 = 0, DDND_UINT8 = 1, DDND_INT16 = 2, DDND_INT32 = 3 };

/* [*begin, *end): core's share of n items split into n_cores runs of whole grains of `grain`
 * items (the last run ends at n) whose grain counts differ by at most one (32-bit division
 * only: the GAP8 has no 64-bit divide). */
static inline void ddnd_share(int32_t n, int32_t grain, int32_t core, int32_t n_cores,
                              int32_t *begin, int32_t *end)
{
    const int32_t units = n / grain + (n % grain != 0);
    const int32_t q = units / n_cores, r = units % n_cores;
    const int32_t a = (core * q + (core < r ? core : r)) * grain;
    const int32_t b = a + (q + (core < r)) * grain;
    *begin = a < n ? a : n;
    *end = b < n ? b : n;
}

/* core's share of a (rows, c) row-wise op: rows [*r0, *r1), and in each of them the elements
 * [*j0, *j1). With rows >= n_cores, whole rows; with fewer rows, every row gets a run of
 * cores that split its elements (each of them computes the row's statistics itself). */
static inline void ddnd_share_rows(int32_t rows, int32_t c, int32_t core, int32_t n_cores,
                                   int32_t *r0, int32_t *r1, int32_t *j0, int32_t *j1)
{
    if (rows >= n_cores || rows == 0) {
        ddnd_share(rows, 1, core, n_cores, r0, r1);
        *j0 = 0;
        *j1 = c;
    } else {
        const int32_t r = core * rows / n_cores;          /* cores g0 .. g1 - 1 share row r */
        const int32_t g0 = (r * n_cores + rows - 1) / rows;
        const int32_t g1 = ((r + 1) * n_cores + rows - 1) / rows;
        *r0 = r;
        *r1 = r + 1;
        ddnd_share(c, 1, core - g0, g1 - g0, j0, j1);
    }
}

/* Grouped conv, weight (cout, cin/groups, kh, kw); pads top, left, bottom, right. */
void ddnd_conv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                 const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                 int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w,
                 int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, int32_t groups,
                 int32_t qmin, int32_t qmax,
                 int32_t x_dtype, int32_t cin, int32_t h, int32_t w, int32_t cout, int32_t kh,
                 int32_t kw, void *y, int32_t y_dtype, int32_t core, int32_t n_cores);

/* Depthwise conv, weight (c, 1, kh, kw): ddnd_conv2d with groups = c. */
void ddnd_dwconv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                   const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                   int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w,
                   int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                   int32_t qmin, int32_t qmax,
                   int32_t x_dtype, int32_t c, int32_t h, int32_t w, int32_t kh, int32_t kw,
                   void *y, int32_t y_dtype, int32_t core, int32_t n_cores);

/* 1x1 conv, weight (cout, cin); hw = H * W. */
void ddnd_pointwise(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias,
                    const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                    int32_t qmin, int32_t qmax,
                    int32_t x_dtype, int32_t cin, int32_t hw, int32_t cout, void *y,
                    int32_t y_dtype, int32_t core, int32_t n_cores);

/* (rows, k) activation times int8 weight (k, n) plus bias (n), per-n requantization. */
void ddnd_matmul(const void *a, int32_t a_zp, const int8_t *weight, const int32_t *bias,
                 const int32_t *multiplier, const int32_t *shift, int32_t y_zp,
                 int32_t qmin, int32_t qmax,
                 int32_t a_dtype, int32_t rows, int32_t k, int32_t n, void *y, int32_t y_dtype,
                 int32_t core, int32_t n_cores);

/* (batch, m, k) @ (batch, k, n) of two activations, one multiplier. */
void ddnd_matmul_act(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                     int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                     int32_t a_dtype, int32_t b_dtype, int32_t batch, int32_t m, int32_t k,
                     int32_t n, void *y, int32_t y_dtype, int32_t core, int32_t n_cores);

/* ddnd_matmul_act on a slice of k (a: (batch, m, k), b: (batch, k, n) of the slice): acc[e] (one
 * int64 per output element, zeroed when `first`) adds the slice's products and y[e] gets it
 * requantized, so that after the last slice y is ddnd_matmul_act's of the whole k. */
void ddnd_matmul_act_acc(const void *a, int32_t a_zp, const void *b, int32_t b_zp,
                         int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                         int32_t a_dtype, int32_t b_dtype, int32_t batch, int32_t m, int32_t k,
                         int32_t n, int32_t first, int64_t *acc, void *y, int32_t y_dtype,
                         int32_t core, int32_t n_cores);

/* y = table[x - in_min] for n elements; the table has the output's type. */
void ddnd_lut(const void *x, const void *table, int32_t in_min,
              int32_t x_dtype, int32_t n, void *y, int32_t y_dtype, int32_t core,
              int32_t n_cores);
void ddnd_lut_s8_y8(const int8_t *x, const int8_t *table, int32_t in_min, int32_t n, int8_t *y,
                    int32_t core, int32_t n_cores);
void ddnd_lut_u8_y8(const uint8_t *x, const int8_t *table, int32_t in_min, int32_t n, int8_t *y,
                    int32_t core, int32_t n_cores);

/* A monotone 16-bit-input table kept as its n_steps sorted thresholds (see intops/kernels.py
 * lut_steps): y = y0 + number of thresholds <= x. */
void ddnd_lut_steps(const void *x, const int16_t *thresholds, int32_t n_steps, int32_t y0,
                    int32_t x_dtype, int32_t n, void *y, int32_t y_dtype, int32_t core,
                    int32_t n_cores);
void ddnd_lut_steps_s16_y8(const int16_t *x, const int16_t *thresholds, int32_t n_steps,
                           int32_t y0, const uint8_t *first, int32_t bucket_shift, int32_t n,
                           int8_t *y, int32_t core, int32_t n_cores);

/* A 16-bit table as linear interpolation between knots 2^shift codes apart, the input clipped
 * to [in_min, in_min + span], the output to [qmin, qmax] (see intops/kernels.py lut_interp). */
void ddnd_lut_interp_s16_y16(const int16_t *x, const int32_t *knots, int32_t in_min, int32_t span,
                             int32_t shift, int32_t qmin, int32_t qmax, int32_t n, int16_t *y,
                             int32_t core, int32_t n_cores);

/* Elementwise add on raw operands (zero points folded into fixed, see intops/kernels.py add);
 * a has the output's 4-D shape dims, b is read with b_strides (0 where it broadcasts). */
void ddnd_add(const void *a, const void *b, int32_t a_mant, int32_t b_mant, int32_t a_shift,
              int32_t b_shift, int64_t fixed, int32_t right, int32_t qmin, int32_t qmax,
              int32_t b_scalar, int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
              const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
              int32_t n_cores);
void ddnd_add_s8_y8(const int8_t *a, const int8_t *b, int32_t a_mant, int32_t b_mant,
                    int32_t a_shift, int32_t b_shift, int64_t fixed, int32_t right,
                    int32_t qmin, int32_t qmax, int32_t b_scalar, const int32_t dims[4],
                    const int32_t b_strides[4], int8_t *y, int32_t core, int32_t n_cores);

/* Elementwise multiply, b broadcast as in ddnd_add. */
void ddnd_mul(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t multiplier,
              int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
              int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
              const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
              int32_t n_cores);
void ddnd_mul_s8_y8(const int8_t *a, int32_t a_zp, const int8_t *b, int32_t b_zp,
                    int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                    const int32_t dims[4], const int32_t b_strides[4], int8_t *y, int32_t core,
                    int32_t n_cores);

/* Change scale, zero point and type of n elements. */
void ddnd_requant(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift, int32_t y_zp,
                  int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t n, void *y,
                  int32_t y_dtype, int32_t core, int32_t n_cores);

/* Concatenate n_inputs tensors seen as (outer, inner[i]) along their inner part, each
 * requantized to the output; an input with copy[i] != 0 has the output's type and its
 * requantization is the identity (the emitter checks it on every input value), so its
 * elements are copied. */
void ddnd_concat(const void *const *xs, const int32_t *x_zps, const int32_t *multipliers,
                 const int32_t *shifts, const int32_t *copy, int32_t y_zp, int32_t qmin,
                 int32_t qmax, int32_t n_inputs, const int32_t *x_dtypes, int32_t outer,
                 const int32_t *inner, void *y, int32_t y_dtype, int32_t core, int32_t n_cores);
void ddnd_concat_s8_y8(const void *const *xs, const int32_t *x_zps, const int32_t *multipliers,
                       const int32_t *shifts, const int32_t *copy, int32_t y_zp, int32_t qmin,
                       int32_t qmax, int32_t n_inputs, int32_t outer, const int32_t *inner,
                       int8_t *y, int32_t core, int32_t n_cores);

/* Bilinear x2 (half-pixel, edge clamped) of planes x h x w (one core: the tiled program
 * splits ddnd_upsample2x_rows over the cores by output rows). */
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

/* The table form banded as ddnd_upsample2x_rows (the tiled program's ort table upsample). */
void ddnd_upsample2x_table_rows(const void *x, const int64_t *table, int32_t in_min,
                                int32_t out_mant, int32_t exp, int32_t y_zp, int32_t qmin,
                                int32_t qmax, int32_t x_dtype, int32_t planes, int32_t band_h,
                                int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                int32_t y_row0, int32_t y_rows, void *y, int32_t y_dtype);

/* Bilinear by integer factors sh, sw (half-pixel, edge clamped) of planes x h x w, ORT's float32
 * emulated for power-of-two factors (one core: the tiled program splits
 * ddnd_upsample_bilinear_rows over the cores by output rows). */
void ddnd_upsample_bilinear(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                            int32_t exp, int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                            int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h, int32_t w,
                            void *y, int32_t y_dtype);
/* The same with each input's float32 value (as an integer on one 2^exp grid) from a table. */
void ddnd_upsample_bilinear_table(const void *x, const int64_t *table, int32_t in_min,
                                  int32_t out_mant, int32_t exp, int32_t sh, int32_t sw,
                                  int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                  int32_t planes, int32_t h, int32_t w, void *y, int32_t y_dtype);
/* Output rows oy0 .. oy1 of either, banded as ddnd_upsample2x_rows (the rows they read). */
void ddnd_upsample_bilinear_rows(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant,
                                 int32_t exp, int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                 int32_t qmax, int32_t x_dtype, int32_t planes, int32_t band_h,
                                 int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1,
                                 int32_t y_row0, int32_t y_rows, void *y, int32_t y_dtype);
void ddnd_upsample_bilinear_table_rows(const void *x, const int64_t *table, int32_t in_min,
                                       int32_t out_mant, int32_t exp, int32_t sh, int32_t sw,
                                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                       int32_t planes, int32_t band_h, int32_t w, int32_t row0,
                                       int32_t h, int32_t oy0, int32_t oy1, int32_t y_row0,
                                       int32_t y_rows, void *y, int32_t y_dtype);

/* x as (outer, n_in, inner_bytes): y = rows [start, start + n_out) of each outer index. */
void ddnd_slice(const void *x, int32_t outer, int32_t n_in, int32_t start, int32_t n_out,
                int32_t inner_bytes, void *y, int32_t core, int32_t n_cores);
/* Nearest-neighbour upsampling of planes x h x w by integer factors sh, sw; y has x's type. */
void ddnd_upsample_nearest(const void *x, int32_t sh, int32_t sw, int32_t dtype, int32_t planes,
                           int32_t h, int32_t w, void *y, int32_t core, int32_t n_cores);
/* A transposed convolution's input for its stride-1 convolution: planes x h x w spread sh, sw
 * apart, the gaps and borders (pad_t, pad_l, pad_b, pad_r) the code value; y has x's type. */
void ddnd_zero_insert(const void *x, int32_t sh, int32_t sw, int32_t pad_t, int32_t pad_l,
                      int32_t pad_b, int32_t pad_r, int32_t value, int32_t dtype, int32_t planes,
                      int32_t h, int32_t w, void *y, int32_t core, int32_t n_cores);
/* Sub-pixel phases interleaved (ONNX DepthToSpace DCR): planes output planes of ho x wo from
 * sh * sw * planes input planes of h x w, pixel (oy, ox) from phase (oy % sh, ox % sw). */
void ddnd_depth_to_space(const void *x, int32_t sh, int32_t sw, int32_t dtype, int32_t planes,
                         int32_t h, int32_t w, int32_t ho, int32_t wo, void *y, int32_t core,
                         int32_t n_cores);
/* Reflection padding of planes x h x w; y has the same type as x (_b8: any 8-bit type). */
void ddnd_pad_reflect(const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                      int32_t pad_r, int32_t dtype, int32_t planes, int32_t h, int32_t w,
                      void *y, int32_t core, int32_t n_cores);
void ddnd_pad_reflect_b8(const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                         int32_t pad_r, int32_t planes, int32_t h, int32_t w, void *y,
                         int32_t core, int32_t n_cores);

/* Max pool: the largest code of each window, padded taps ignored; y has x's type (_s8: int8). */
void ddnd_maxpool(const void *x, int32_t kh, int32_t kw, int32_t stride_h, int32_t stride_w,
                  int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, int32_t dtype,
                  int32_t c, int32_t h, int32_t w, void *y, int32_t core, int32_t n_cores);
void ddnd_maxpool_s8(const int8_t *x, int32_t kh, int32_t kw, int32_t stride_h,
                     int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b,
                     int32_t pad_r, int32_t c, int32_t h, int32_t w, int8_t *y, int32_t core,
                     int32_t n_cores);

/* Average pool, count_include_pad (multiplier encodes 1 / (kh kw)). */
void ddnd_avgpool(const void *x, int32_t x_zp, int32_t kh, int32_t kw, int32_t stride_h,
                  int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r,
                  int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                  int32_t x_dtype, int32_t c, int32_t h, int32_t w, void *y, int32_t y_dtype,
                  int32_t core, int32_t n_cores);
void ddnd_avgpool_s8_y8(const int8_t *x, int32_t x_zp, int32_t kh, int32_t kw,
                        int32_t stride_h, int32_t stride_w, int32_t pad_t, int32_t pad_l,
                        int32_t pad_b, int32_t pad_r, int32_t multiplier, int32_t shift,
                        int32_t y_zp, int32_t qmin, int32_t qmax, int32_t c, int32_t h,
                        int32_t w, int8_t *y, int32_t core, int32_t n_cores);

/* Integer LayerNorm over the last axis of (rows, c). */
void ddnd_layernorm(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                    int64_t eps_q, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                    int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype,
                    int32_t core, int32_t n_cores);
void ddnd_layernorm_s8_y8(const int8_t *x, int32_t x_zp, const int32_t *gamma,
                          const int32_t *beta, int64_t eps_q, int32_t shift, int32_t y_zp,
                          int32_t qmin, int32_t qmax, int32_t rows, int32_t c, int8_t *y,
                          int32_t core, int32_t n_cores);

/* ORT's float32 DequantizeLinear -> LayerNormalization -> QuantizeLinear over the last axis of
 * (rows, c) (the ort form): gamma, beta and scales (s_x, s_y, epsilon) are float32 bit patterns.
 * Float arithmetic (soft float on the GAP8), in ddnd_kernels_f32.c: ort builds only. */
void ddnd_layernorm_f32(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                        const int32_t *scales, int32_t y_zp, int32_t qmin, int32_t qmax,
                        int32_t x_dtype, int32_t rows, int32_t c, void *y, int32_t y_dtype,
                        int32_t core, int32_t n_cores);

/* Softmax over the last axis of (rows, c), exp by the int32 table exp_lut. */
void ddnd_softmax(const void *x, const int32_t *exp_lut, int32_t multiplier, int32_t shift,
                  int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                  int32_t c, void *y, int32_t y_dtype, int32_t core, int32_t n_cores);
void ddnd_softmax_s8_y8(const int8_t *x, const int32_t *exp_lut, int32_t multiplier,
                        int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t rows,
                        int32_t c, int8_t *y, int32_t core, int32_t n_cores);

/* L2 normalisation over the last axis of (rows, c). */
void ddnd_l2norm(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier, int32_t shift,
                 int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                 int32_t c, void *y, int32_t y_dtype, int32_t core, int32_t n_cores);
void ddnd_l2norm_s8_y8(const int8_t *x, int32_t x_zp, int64_t eps_q, int32_t multiplier,
                       int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t rows,
                       int32_t c, int8_t *y, int32_t core, int32_t n_cores);

/* Permute the axes of a rank <= 4 tensor of dims (y's axis i is x's axis perm[i]). */
void ddnd_transpose(const void *x, const int32_t perm[4], int32_t dtype, int32_t rank,
                    const int32_t dims[4], void *y, int32_t core, int32_t n_cores);
void ddnd_transpose_b8(const void *x, const int32_t perm[4], int32_t rank,
                       const int32_t dims[4], void *y, int32_t core, int32_t n_cores);

/* Take n_indices entries along an axis of x seen as (outer, axis_len, inner). */
void ddnd_gather(const void *x, const int32_t *indices, int32_t n_indices, int32_t dtype,
                 int32_t outer, int32_t axis_len, int32_t inner, void *y, int32_t core,
                 int32_t n_cores);

/* Reshape is a copy when the buffers differ (none when they are the same). */
void ddnd_reshape(const void *x, int32_t dtype, int32_t n, void *y, int32_t core,
                  int32_t n_cores);

/* ---- the gap8 forms (intops/kernels.py *_gap8): exact integer sums, one 32-bit
 * requantization per element; emitted for graphs lowered with the gap8 rounding. ---------- */

/* acc = a_mult (a - a_zp) + b_mult (b - b_zp), y = round(acc / 2^shift) + y_zp (b broadcast as in
 * ddnd_add). */
void ddnd_add_gap8(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t a_mult,
                   int32_t b_mult, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax,
                   int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                   const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);

/* y = (a_mult a + table[b - b_min]) >> shift, saturated: ORT's QLinearAdd tabulated per b code. */
void ddnd_add_table_gap8(const void *a, const void *b, int32_t a_mult, const int32_t *table,
                         int32_t b_min, int32_t shift, int32_t qmin, int32_t qmax,
                         int32_t a_dtype, int32_t b_dtype, const int32_t dims[4],
                         const int32_t b_strides[4], void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);

/* Bilinear x2: the exact weighted sum of four taps (weights k / 16), one requantization by
 * (multiplier, shift) = s_x / (16 s_y). */
void ddnd_upsample2x_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift,
                          int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                          int32_t planes, int32_t h, int32_t w, void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);
/* The same with each input's value d from an int32 table (on its own scale, zero point 0). */
void ddnd_upsample2x_table_gap8(const void *x, const int32_t *table, int32_t in_min,
                                int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin,
                                int32_t qmax, int32_t x_dtype, int32_t planes, int32_t h,
                                int32_t w, void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);
/* Output rows oy0 .. oy1 of either (table NULL: d = x - x_zp), banded as ddnd_upsample2x_rows. */
void ddnd_upsample2x_gap8_rows(const void *x, int32_t x_zp, const int32_t *table,
                               int32_t in_min, int32_t multiplier, int32_t shift, int32_t y_zp,
                               int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t planes,
                               int32_t band_h, int32_t w, int32_t row0, int32_t h, int32_t oy0,
                               int32_t oy1, int32_t y_row0, int32_t y_rows, void *y,
                               int32_t y_dtype);

/* Bilinear by integer factors sh, sw: the exact weighted sum of four taps (weights
 * ky kx / (4 sh sw)), one requantization by (multiplier, shift) = s_x / (4 sh sw s_y). */
void ddnd_upsample_bilinear_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift,
                                 int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin, int32_t qmax,
                                 int32_t x_dtype, int32_t planes, int32_t h, int32_t w, void *y,
                                 int32_t y_dtype, int32_t core, int32_t n_cores);
/* The same with each input's value d from an int32 table (on its own scale, zero point 0). */
void ddnd_upsample_bilinear_table_gap8(const void *x, const int32_t *table, int32_t in_min,
                                       int32_t multiplier, int32_t shift, int32_t sh, int32_t sw,
                                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                                       int32_t planes, int32_t h, int32_t w, void *y,
                                       int32_t y_dtype, int32_t core, int32_t n_cores);
/* Output rows oy0 .. oy1 of either (table NULL: d = x - x_zp), banded as ddnd_upsample2x_rows. */
void ddnd_upsample_bilinear_gap8_rows(const void *x, int32_t x_zp, const int32_t *table,
                                      int32_t in_min, int32_t multiplier, int32_t shift,
                                      int32_t sh, int32_t sw, int32_t y_zp, int32_t qmin,
                                      int32_t qmax, int32_t x_dtype, int32_t planes,
                                      int32_t band_h, int32_t w, int32_t row0, int32_t h,
                                      int32_t oy0, int32_t oy1, int32_t y_row0, int32_t y_rows,
                                      void *y, int32_t y_dtype);

/* Integer LayerNorm over the last axis of (rows, c), 32-bit per element. */
void ddnd_layernorm_gap8(const void *x, int32_t x_zp, const int32_t *gamma, const int32_t *beta,
                         int64_t eps_q, int32_t q_bits, int32_t shift, int32_t y_zp,
                         int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows, int32_t c,
                         void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);

/* Softmax over the last axis of (rows, c), one requantization per element. */
void ddnd_softmax_gap8(const void *x, const int32_t *exp_lut, int32_t multiplier, int32_t shift,
                       int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t rows,
                       int32_t c, void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);

/* L2 normalisation over the last axis of (rows, c), one requantization per element. */
void ddnd_l2norm_gap8(const void *x, int32_t x_zp, int64_t eps_q, int32_t multiplier,
                      int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype,
                      int32_t rows, int32_t c, void *y, int32_t y_dtype, int32_t core,
                   int32_t n_cores);

#endif /* DDND_KERNELS_H */
