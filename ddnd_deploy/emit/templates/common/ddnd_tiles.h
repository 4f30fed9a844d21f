/* ddnd_tiles.h: the tiled layer executor (ddnd_deploy/budget/program.py is its plan).
 *
 * Every operand of a layer is a 3-D box view (c channels, h rows, wb bytes per row) of its
 * tensor in the L2 arena, or of one the plan holds in L3 when L2 is short (its boxes go
 * L3 -> L2 bounce buffer -> L1 and back, one HyperRAM copy per channel of a box, or one for a
 * box of whole channels). The layer's output is cut into tiles on a grid of c_chunk channels
 * x r_chunk rows; each input's box follows from the tile by its modes (c: all or the tile's
 * chunk; rows: all, the same, a conv window's halo band, or the rows a bilinear x2 reads).
 * A box is one 2-D DMA into a packed L1 buffer. Parameters move into L1 once per layer, or
 * per channel chunk (rows of per-channel arrays), from L2 or, through an L2 staging buffer,
 * from L3 (each L3 read started while the previous one is used: ddnd_l3_stream_begin). Tiles are double-buffered: while the cores compute tile t, tile t+1's inputs
 * arrive and tile t-1's output leaves. Kernels read and write L1 only.
 */
#ifndef DDND_TILES_H
#define DDND_TILES_H

#include <stdint.h>

#define DDND_MAX_IN 4
/* The scratch region of a layer holds this many cores' scratch_bytes (plan/tiles.py lays out 8,
 * whatever the build's DDND_N_CORES): a tiling's own scratch (a product's int64 accumulators)
 * spans all of them. */
#define DDND_SCRATCH_SLOTS 8

enum { DDND_C_ALL = 0, DDND_C_CHUNK = 1 };
enum { DDND_R_ALL = 0, DDND_R_SAME = 1, DDND_R_CONV = 2, DDND_R_UP2 = 3 };
enum { DDND_MEM_L2 = 0, DDND_MEM_L3 = 1 };

typedef struct {
    uint32_t offset;          /* byte offset in the arena, or the L3 address (mem DDND_MEM_L3) */
    int32_t c, h, wb;         /* the box view */
    uint8_t c_mode, r_mode;
    int16_t stride, pad_t, keff;   /* DDND_R_CONV window */
    uint32_t l1[2];           /* L1 offsets of the operand's two buffers */
    uint8_t mem;              /* DDND_MEM_L2: in the arena; DDND_MEM_L3: a tensor held in L3, whose
                               * boxes pass through the bounce buffer (blocking HyperRAM copies) */
} ddnd_operand_t;

typedef struct {
    const void *src;          /* L2 array, or NULL for an L3 one */
    uint32_t l3_addr;         /* its address in the L3 image */
    uint32_t bytes;           /* whole: all of it; chunked: bytes per output channel */
    uint32_t l1;              /* offset in the parameter buffer (chunked) or the whole region */
    uint8_t chunked;
} ddnd_param_t;

/* One tile as the compute function sees it: the output box, each input's box, L1 pointers. */
typedef struct {
    int32_t c0, c1, r0, r1;
    int32_t in_c0[DDND_MAX_IN], in_nc[DDND_MAX_IN];
    int32_t in_r0[DDND_MAX_IN], in_rows[DDND_MAX_IN], in_pt[DDND_MAX_IN], in_pb[DDND_MAX_IN];
    void *in[DDND_MAX_IN];
    void *out;
    void *par;                /* the chunk's parameter buffer (chunked parameters' rows) */
    void *whole;              /* the layer's whole parameters (loaded with its first chunk) */
    uint8_t *scratch;         /* core k's im2col scratch: scratch + k * the layer's scratch_bytes */
    int32_t buf;
} ddnd_tile_t;

typedef void (*ddnd_compute_fn)(const ddnd_tile_t *t, int32_t core, int32_t n_cores);

typedef struct {
    int32_t n_in;
    const ddnd_operand_t *in;     /* n_in inputs */
    ddnd_operand_t out;
    int32_t c_total, c_chunk, r_total, r_chunk;
    int32_t n_params;
    const ddnd_param_t *params;
    uint32_t whole_l1;        /* the whole parameters' region, loaded once */
    uint32_t par_l1[2];       /* the chunked parameters' buffers (par_l1[1] used when chunked) */
    uint32_t scratch_l1;      /* per-core im2col scratch */
    uint32_t scratch_bytes;   /* per core */
    ddnd_compute_fn compute;
} ddnd_layer_t;

/* One L3 -> L2 read of the frame's stream (writer.l3_reads): where in the L3 image, how many
 * bytes, where in the staging buffer. */
typedef struct {
    uint32_t l3_addr, bytes, staging;
} ddnd_l3_read_t;

/* The frame's L3 reads, in the order the layers take them (core 0, before the first layer):
 * starts the first. Each read the layers take waits for its data and starts the next one, so
 * that the HyperRAM transfer runs while the cores compute (double-buffered staging). */
void ddnd_l3_stream_begin(const ddnd_l3_read_t *reads, int32_t n, uint8_t *staging);

/* The L2 buffer the boxes of tensors held in L3 pass through (core 0, before the first layer;
 * NULL when the program holds none there). */
void ddnd_l3_bounce_set(uint8_t *bounce);

/* Input rows of output rows [r0, r1) through a window (program.band). */
void ddnd_band(int32_t r0, int32_t r1, int32_t stride, int32_t pad_t, int32_t keff, int32_t h,
               int32_t *lo, int32_t *rows, int32_t *pt, int32_t *pb);

/* Run one layer; called by every core of the team (core 0 drives the DMA), or on a host once
 * with the cores' slices computed one after another. */
void ddnd_run_layer(const ddnd_layer_t *layer, uint8_t *arena, uint8_t *l1, uint8_t *staging,
                    int32_t core);

#endif /* DDND_TILES_H */
