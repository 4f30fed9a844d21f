/* ddnd_pgm.c: see ddnd_pgm.h. */
#include "ddnd_pgm.h"

#include <string.h>

static int is_space(uint8_t c)
{
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

/* Read one decimal field after whitespace and # comments; -1 on malformed input. */
static long read_field(const uint8_t *file, size_t n, size_t *pos)
{
    long value = 0;
    int digits = 0;
    while (*pos < n && (is_space(file[*pos]) || file[*pos] == '#')) {
        if (file[*pos] == '#') {
            while (*pos < n && file[*pos] != '\n') {
                ++*pos;
            }
        } else {
            ++*pos;
        }
    }
    while (*pos < n && file[*pos] >= '0' && file[*pos] <= '9' && digits < 7) {
        value = value * 10 + (file[*pos] - '0');
        ++*pos;
        ++digits;
    }
    return digits > 0 ? value : -1;
}

int ddnd_pgm_header(const uint8_t *file, size_t n, int32_t *width, int32_t *height,
                    size_t *offset)
{
    size_t pos = 2;
    long w, h, maxval;
    if (n < 2 || file[0] != 'P' || file[1] != '5') {
        return -1;
    }
    w = read_field(file, n, &pos);
    h = read_field(file, n, &pos);
    maxval = read_field(file, n, &pos);
    if (w < 1 || h < 1 || w > DDND_PGM_MAX_SIDE || h > DDND_PGM_MAX_SIDE || maxval != 255 ||
        pos >= n || !is_space(file[pos])) {
        return -2;
    }
    ++pos; /* the single whitespace byte before the raster */
    if (n - pos < (size_t)(w * h)) {
        return -3;
    }
    *width = (int32_t)w;
    *height = (int32_t)h;
    *offset = pos;
    return 0;
}

int ddnd_pgm_decode(const uint8_t *file, size_t n, int32_t width, int32_t height,
                    uint8_t *pixels)
{
    int32_t w = 0, h = 0;
    size_t offset = 0;
    if (ddnd_pgm_header(file, n, &w, &h, &offset) != 0 || w != width || h != height) {
        return -1;
    }
    memcpy(pixels, file + offset, (size_t)w * (size_t)h);
    return 0;
}

/* Write the decimal digits of v >= 0 at out; returns their count. */
static size_t put_uint(uint8_t *out, long v)
{
    uint8_t digits[12];
    size_t k = 0, i;
    do {
        digits[k++] = (uint8_t)('0' + v % 10);
        v /= 10;
    } while (v > 0);
    for (i = 0; i < k; ++i) {
        out[i] = digits[k - 1 - i];
    }
    return k;
}

long ddnd_pgm_encode(const uint8_t *pixels, int32_t width, int32_t height, uint8_t *out,
                     size_t cap)
{
    size_t pos = 0;
    const size_t raster = (size_t)width * (size_t)height;
    if (cap < raster + 32) {
        return -1;
    }
    out[pos++] = 'P';
    out[pos++] = '5';
    out[pos++] = '\n';
    pos += put_uint(out + pos, width);
    out[pos++] = ' ';
    pos += put_uint(out + pos, height);
    out[pos++] = '\n';
    pos += put_uint(out + pos, 255);
    out[pos++] = '\n';
    memcpy(out + pos, pixels, raster);
    return (long)(pos + raster);
}

/* the largest centred window of dst's aspect ratio (cw / ch = dw / dh) in a sw x sh frame */
static void crop_window(int32_t sw, int32_t sh, int32_t dw, int32_t dh, int32_t *cw, int32_t *ch,
                        int32_t *x0, int32_t *y0)
{
    *cw = sw;
    *ch = sh;
    if ((int64_t)sw * dh > (int64_t)sh * dw) {
        *cw = (int32_t)(((int64_t)sh * dw) / dh);
    } else {
        *ch = (int32_t)(((int64_t)sw * dh) / dw);
    }
    *x0 = (sw - *cw) / 2;
    *y0 = (sh - *ch) / 2;
}

/* nearest: the source of destination pixel i of n over a window of c from off, its centre
 * (i + 1/2) * c / n floored */
static int32_t crop_source(int32_t i, int32_t n, int32_t c, int32_t off)
{
    return off + (int32_t)(((2 * (int64_t)i + 1) * c) / (2 * (int64_t)n));
}

void ddnd_crop_resize(const uint8_t *src, int32_t sw, int32_t sh, uint8_t *dst, int32_t dw,
                      int32_t dh)
{
    int32_t cw, ch, x0, y0, x, y;
    crop_window(sw, sh, dw, dh, &cw, &ch, &x0, &y0);
    for (y = 0; y < dh; ++y) {
        const uint8_t *row = src + crop_source(y, dh, ch, y0) * sw;
        for (x = 0; x < dw; ++x) {
            dst[y * dw + x] = row[crop_source(x, dw, cw, x0)];
        }
    }
}

void ddnd_crop_resize_plan(int32_t sw, int32_t sh, int32_t dw, int32_t dh, uint16_t *src_x,
                           uint16_t *src_y)
{
    int32_t cw, ch, x0, y0, x, y;
    crop_window(sw, sh, dw, dh, &cw, &ch, &x0, &y0);
    for (y = 0; y < dh; ++y) {
        src_y[y] = (uint16_t)crop_source(y, dh, ch, y0);
    }
    for (x = 0; x < dw; ++x) {
        src_x[x] = (uint16_t)crop_source(x, dw, cw, x0);
    }
}

void ddnd_crop_resize_rows(const uint8_t *src, int32_t sw, const uint16_t *src_x,
                           const uint16_t *src_y, uint8_t *dst, int32_t dw, int32_t y0, int32_t y1)
{
    int32_t x, y;
    for (y = y0; y < y1; ++y) {
        const uint8_t *row = src + (int32_t)src_y[y] * sw;
        uint8_t *out = dst + y * dw;
        for (x = 0; x < dw; ++x) {
            out[x] = row[src_x[x]];
        }
    }
}

void ddnd_crop_resize_apply(const uint8_t *src, int32_t sw, const uint16_t *src_x,
                            const uint16_t *src_y, uint8_t *dst, int32_t dw, int32_t dh)
{
    ddnd_crop_resize_rows(src, sw, src_x, src_y, dst, dw, 0, dh);
}

void ddnd_bayer_resize_rows(const uint8_t *src, int32_t sw, const uint16_t *src_x,
                            const uint16_t *src_y, uint8_t *dst, int32_t dw, int32_t y0, int32_t y1)
{
    int32_t x, y;
    for (y = y0; y < y1; ++y) {
        /* the 2x2 quad (R G / G B) that holds the nearest source pixel: its top row is even */
        const uint8_t *top = src + (int32_t)(src_y[y] & ~1u) * sw;
        const uint8_t *bottom = top + sw;
        uint8_t *out = dst + y * dw;
        for (x = 0; x < dw; ++x) {
            const int32_t c = (int32_t)(src_x[x] & ~1u);
            out[x] = (uint8_t)(((uint32_t)top[c] + top[c + 1] + bottom[c] + bottom[c + 1] + 2u) >> 2);
        }
    }
}

void ddnd_bayer_resize(const uint8_t *src, int32_t sw, int32_t sh, uint8_t *dst, int32_t dw,
                       int32_t dh, uint16_t *src_x, uint16_t *src_y)
{
    ddnd_crop_resize_plan(sw, sh, dw, dh, src_x, src_y);
    ddnd_bayer_resize_rows(src, sw, src_x, src_y, dst, dw, 0, dh);
}

void ddnd_bayer_rgb_rows(const uint8_t *src, int32_t sw, const uint16_t *src_x, const uint16_t *src_y,
                         uint8_t *dst, int32_t dw, int32_t dh, int32_t y0, int32_t y1)
{
    const int32_t plane = dw * dh;
    int32_t x, y;
    for (y = y0; y < y1; ++y) {
        /* row src_y[y] of the half-resolution frame: the quad rows 2 src_y, 2 src_y + 1 */
        const uint8_t *top = src + 2 * (int32_t)src_y[y] * sw;
        const uint8_t *bottom = top + sw;
        uint8_t *r = dst + y * dw, *g = r + plane, *b = g + plane;
        for (x = 0; x < dw; ++x) {
            const int32_t c = 2 * (int32_t)src_x[x];
            r[x] = top[c];
            g[x] = (uint8_t)(((uint32_t)top[c + 1] + bottom[c] + 1u) >> 1);
            b[x] = bottom[c + 1];
        }
    }
}

void ddnd_bayer_rgb(const uint8_t *src, int32_t sw, int32_t sh, uint8_t *dst, int32_t dw, int32_t dh,
                    uint16_t *src_x, uint16_t *src_y)
{
    ddnd_crop_resize_plan(sw / 2, sh / 2, dw, dh, src_x, src_y);
    ddnd_bayer_rgb_rows(src, sw, src_x, src_y, dst, dw, dh, 0, dh);
}
