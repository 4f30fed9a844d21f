/* ddnd_pgm.h: binary PGM (P5, maxval 255) in memory, and the camera-frame preprocessing. */
#ifndef DDND_PGM_H
#define DDND_PGM_H

#include <stddef.h>
#include <stdint.h>

#define DDND_PGM_MAX_SIDE 1024
#define DDND_PGM_MAX_BYTES (DDND_PGM_MAX_SIDE * DDND_PGM_MAX_SIDE + 64)

/* Parse a P5 header: *width, *height and the offset of the first pixel. 0 or negative. */
int ddnd_pgm_header(const uint8_t *file, size_t n, int32_t *width, int32_t *height,
                    size_t *offset);

/* Copy the pixels of a P5 file that must be width x height into pixels. 0 or negative. */
int ddnd_pgm_decode(const uint8_t *file, size_t n, int32_t width, int32_t height,
                    uint8_t *pixels);

/* Write a P5 file of width x height pixels into out (cap bytes); returns its length or -1. */
long ddnd_pgm_encode(const uint8_t *pixels, int32_t width, int32_t height, uint8_t *out,
                     size_t cap);

/* Centre-crop src (sw x sh) to the aspect ratio of dst (dw x dh) and resize it there by
 * area-weighted nearest sampling of pixel centres (integer only). Identity when sizes match. */
void ddnd_crop_resize(const uint8_t *src, int32_t sw, int32_t sh, uint8_t *dst, int32_t dw,
                      int32_t dh);

/* ddnd_crop_resize as two steps, for a fixed frame size: _plan computes once the source column
 * of every destination column (src_x[dw]) and the source row of every destination row
 * (src_y[dh]); _apply then copies the pixels (a table look-up each, no division). The same
 * pixels as ddnd_crop_resize. */
void ddnd_crop_resize_plan(int32_t sw, int32_t sh, int32_t dw, int32_t dh, uint16_t *src_x,
                           uint16_t *src_y);
void ddnd_crop_resize_apply(const uint8_t *src, int32_t sw, const uint16_t *src_x,
                            const uint16_t *src_y, uint8_t *dst, int32_t dw, int32_t dh);

/* _apply over the destination rows [y0, y1) only: a team of cores splits the rows between
 * them (each row reads the frame and writes its own row of dst). */
void ddnd_crop_resize_rows(const uint8_t *src, int32_t sw, const uint16_t *src_x,
                           const uint16_t *src_y, uint8_t *dst, int32_t dw, int32_t y0, int32_t y1);

/* The grey input of a Bayer (RGGB) frame, sw and sh even: each destination pixel is the
 * rounded mean (R + G + G + B + 2) / 4 of the 2x2 quad that holds the source pixel
 * ddnd_crop_resize_plan picks for it (the quad at the even row and column at or below it).
 * _rows takes the tables of ddnd_crop_resize_plan(sw, sh, ...); ddnd_bayer_resize plans them
 * into src_x[dw], src_y[dh] and converts the whole frame. */
void ddnd_bayer_resize_rows(const uint8_t *src, int32_t sw, const uint16_t *src_x,
                            const uint16_t *src_y, uint8_t *dst, int32_t dw, int32_t y0, int32_t y1);
void ddnd_bayer_resize(const uint8_t *src, int32_t sw, int32_t sh, uint8_t *dst, int32_t dw,
                       int32_t dh, uint16_t *src_x, uint16_t *src_y);

/* The RGB input of a Bayer (RGGB) frame, sw and sh even: each 2x2 quad (R G1 / G2 B) is one pixel
 * (R, (G1 + G2 + 1) / 2, B) of the sw / 2 x sh / 2 RGB frame, which is cropped and resized as
 * ddnd_crop_resize does; dst receives three planes of dw x dh (R, G, B). _rows takes the tables
 * of ddnd_crop_resize_plan(sw / 2, sh / 2, dw, dh, ...) and writes the destination rows [y0, y1)
 * of each plane; ddnd_bayer_rgb plans them into src_x[dw], src_y[dh] and converts the whole
 * frame. (The GAP8 main calls them for an RGB model's application only, DDND_CAMERA_RGB; the
 * link drops them from any other.) */
void ddnd_bayer_rgb_rows(const uint8_t *src, int32_t sw, const uint16_t *src_x, const uint16_t *src_y,
                         uint8_t *dst, int32_t dw, int32_t dh, int32_t y0, int32_t y1);
void ddnd_bayer_rgb(const uint8_t *src, int32_t sw, int32_t sh, uint8_t *dst, int32_t dw, int32_t dh,
                    uint16_t *src_x, uint16_t *src_y);

#endif /* DDND_PGM_H */
