/* ddnd_tiles.c: see ddnd_tiles.h. The box arithmetic is program.py's, line for line. */
#include "ddnd_tiles.h"

#include "ddnd_port.h"

#define DDND_MAX_XFER (DDND_MAX_IN + 1)

#if defined(__SANITIZE_ADDRESS__) && !defined(DDND_TARGET_GAP8)
/* Under ASan the host build poisons all of L1 but the current tile's boxes, parameters and
 * scratch while the kernels run, so a kernel that reads outside its tile is caught. */
#include <sanitizer/asan_interface.h>
#define DDND_L1_GUARD 1
extern const uint32_t ddnd_l1_bytes;

static void guard_tile(const ddnd_layer_t *L, const ddnd_tile_t *t, uint8_t *l1)
{
    int32_t i;
    uint32_t par_end = 0, whole_end = 0;
    const int32_t nc = t->c1 - t->c0;
    ASAN_POISON_MEMORY_REGION(l1, ddnd_l1_bytes);
    for (i = 0; i < L->n_in; ++i) {
        ASAN_UNPOISON_MEMORY_REGION(t->in[i], (size_t)t->in_nc[i] * (size_t)t->in_rows[i] * (size_t)L->in[i].wb);
    }
    ASAN_UNPOISON_MEMORY_REGION(t->out, (size_t)(L->out.c_mode == DDND_C_ALL ? L->out.c : nc) *
                                (size_t)(L->out.r_mode == DDND_R_ALL ? L->out.h : t->r1 - t->r0) * (size_t)L->out.wb);
    for (i = 0; i < L->n_params; ++i) {
        const ddnd_param_t *p = &L->params[i];
        const uint32_t end = p->l1 + (p->chunked ? p->bytes * (uint32_t)nc : p->bytes);
        uint32_t *top = p->chunked ? &par_end : &whole_end;
        *top = end > *top ? end : *top;
    }
    ASAN_UNPOISON_MEMORY_REGION(t->par, par_end);
    ASAN_UNPOISON_MEMORY_REGION(t->whole, whole_end);
    ASAN_UNPOISON_MEMORY_REGION(t->scratch, (size_t)L->scratch_bytes * DDND_SCRATCH_SLOTS);
}
#endif

void ddnd_band(int32_t r0, int32_t r1, int32_t stride, int32_t pad_t, int32_t keff, int32_t h,
               int32_t *lo, int32_t *rows, int32_t *pt, int32_t *pb)
{
    const int32_t a = r0 * stride - pad_t;
    const int32_t b = (r1 - 1) * stride - pad_t + keff;
    const int32_t l = a > 0 ? a : 0;
    const int32_t e = b < h ? b : h;
    *lo = l;
    *rows = e > l ? e - l : 0;
    *pt = l - a;
    *pb = b - e;
}

/* The two input rows output row o of a bilinear x2 reads (program._taps). */
static void up2_taps(int32_t o, int32_t h, int32_t *i1, int32_t *i2)
{
    int32_t in4 = 2 * o - 1;
    in4 = in4 < 0 ? 0 : (in4 > 4 * (h - 1) ? 4 * (h - 1) : in4);
    *i1 = in4 / 4;
    *i2 = *i1 + 1 < h ? *i1 + 1 : h - 1;
}

/* The geometry of tile number `index` (row bands inside channel chunks). */
static void tile_geometry(const ddnd_layer_t *L, int32_t index, ddnd_tile_t *t)
{
    const int32_t n_r = (L->r_total + L->r_chunk - 1) / L->r_chunk;
    int32_t i;
    t->c0 = (index / n_r) * L->c_chunk;
    t->c1 = t->c0 + L->c_chunk < L->c_total ? t->c0 + L->c_chunk : L->c_total;
    t->r0 = (index % n_r) * L->r_chunk;
    t->r1 = t->r0 + L->r_chunk < L->r_total ? t->r0 + L->r_chunk : L->r_total;
    for (i = 0; i < L->n_in; ++i) {
        const ddnd_operand_t *op = &L->in[i];
        int32_t lo = 0, rows = op->h, pt = 0, pb = 0;
        t->in_c0[i] = op->c_mode == DDND_C_ALL ? 0 : t->c0;
        t->in_nc[i] = op->c_mode == DDND_C_ALL ? op->c : t->c1 - t->c0;
        if (op->r_mode == DDND_R_SAME) {
            lo = t->r0;
            rows = t->r1 - t->r0;
        } else if (op->r_mode == DDND_R_UP2) {
            int32_t i1, i2;
            up2_taps(t->r0, op->h, &lo, &i2);
            up2_taps(t->r1 - 1, op->h, &i1, &i2);
            rows = i2 + 1 - lo;
        } else if (op->r_mode == DDND_R_CONV) {
            ddnd_band(t->r0, t->r1, op->stride, op->pad_t, op->keff, op->h, &lo, &rows, &pt, &pb);
        }
        t->in_r0[i] = lo;
        t->in_rows[i] = rows;
        t->in_pt[i] = pt;
        t->in_pb[i] = pb;
    }
}

/* The bounce buffer of the boxes of tensors held in L3 (core 0 only). */
static uint8_t *g_bounce;

void ddnd_l3_bounce_set(uint8_t *bounce)
{
    g_bounce = bounce;
}

/* A box of a tensor held in L3 between L3 and the bounce buffer (packed: nc lines of `line`
 * bytes), blocking: one HyperRAM copy when the box is whole channels, else one per channel. */
static void l3_box(const ddnd_operand_t *op, int32_t c0, int32_t nc, int32_t r0, int32_t rows, int32_t out)
{
    const uint32_t line = (uint32_t)(rows * op->wb), plane = (uint32_t)(op->h * op->wb);
    const uint32_t first = op->offset + (uint32_t)c0 * plane + (uint32_t)r0 * (uint32_t)op->wb;
    const int32_t whole = rows == op->h;
    const int32_t n = whole ? 1 : nc;
    const uint32_t bytes = whole ? line * (uint32_t)nc : line;
    int32_t i;
    for (i = 0; i < n; ++i) {
        if (out) {
            ddnd_port_l3_write(first + (uint32_t)i * plane, g_bounce + (uint32_t)i * line, bytes);
        } else {
            ddnd_port_l3_read(g_bounce + (uint32_t)i * line, first + (uint32_t)i * plane, bytes);
        }
    }
}

/* Start the DMA of a box of `op` (channels c0 .. c0 + nc, rows r0 .. r0 + rows) into L1: the
 * DMAs left to wait for (0: a box of a tensor held in L3, copied through the bounce buffer and
 * done on return, so that the buffer is free again). */
static int32_t box_in(ddnd_dma_t *d, const ddnd_operand_t *op, uint8_t *arena, uint8_t *l1,
                      int32_t c0, int32_t nc, int32_t r0, int32_t rows)
{
    const uint32_t line = (uint32_t)(rows * op->wb);
    if (op->mem == DDND_MEM_L3) {
        l3_box(op, c0, nc, r0, rows, 0);
        ddnd_port_dma_in(d, l1, g_bounce, 1, line * (uint32_t)nc, line * (uint32_t)nc);
        ddnd_port_dma_wait(d);
        return 0;
    }
    const uint8_t *src = arena + op->offset + ((uint32_t)c0 * (uint32_t)op->h + (uint32_t)r0) * (uint32_t)op->wb;
    ddnd_port_dma_in(d, l1, src, (uint32_t)nc, line, (uint32_t)(op->h * op->wb));
    return 1;
}

/* The frame's L3 read stream (core 0 only): read g_l3_next is under way in request
 * g_l3_req[g_l3_next & 1]. */
static const ddnd_l3_read_t *g_l3_reads;
static int32_t g_l3_n, g_l3_next;
static uint8_t *g_l3_staging;
static DDND_SHARED ddnd_l3_req_t g_l3_req[2];

static void l3_start(int32_t k)
{
    if (k < g_l3_n) {
        const ddnd_l3_read_t *r = &g_l3_reads[k];
        ddnd_port_l3_read_start(&g_l3_req[k & 1], g_l3_staging + r->staging, r->l3_addr, r->bytes);
    }
}

void ddnd_l3_stream_begin(const ddnd_l3_read_t *reads, int32_t n, uint8_t *staging)
{
    g_l3_reads = reads;
    g_l3_n = n;
    g_l3_next = 0;
    g_l3_staging = staging;
    l3_start(0);
}

/* The next read of the stream, which must be (l3_addr, bytes): waits for it, starts the one
 * after it (its staging place does not overlap this one's) and returns where it is in L2. */
static const uint8_t *l3_take(uint32_t l3_addr, uint32_t bytes)
{
    const int32_t k = g_l3_next;
    if (k >= g_l3_n || g_l3_reads[k].l3_addr != l3_addr || g_l3_reads[k].bytes != bytes) {
        __builtin_trap();      /* the program and its read stream disagree: a generator bug */
    }
    ddnd_port_l3_read_wait(&g_l3_req[k & 1]);
    g_l3_next = k + 1;
    l3_start(k + 1);
    return g_l3_staging + g_l3_reads[k].staging;
}

/* The parameters of channel chunk `chunk`: the chunked ones' rows into its buffer, and with the
 * first chunk the whole ones into the layer's whole region (every tile reads that one copy). */
static int32_t params_in(const ddnd_layer_t *L, ddnd_dma_t *d, uint8_t *par, uint8_t *whole,
                         uint8_t *staging, int32_t chunk, int32_t c0, int32_t nc)
{
    int32_t i, n = 0;
    (void)staging;              /* the L3 stream keeps its own pointer to it */
    for (i = 0; i < L->n_params; ++i) {
        const ddnd_param_t *p = &L->params[i];
        if (!p->chunked && chunk >= 1) {
            continue;
        }
        const uint32_t skip = p->chunked ? p->bytes * (uint32_t)c0 : 0;
        const uint32_t bytes = p->chunked ? p->bytes * (uint32_t)nc : p->bytes;
        uint8_t *dst = (p->chunked ? par : whole) + p->l1;
        if (p->src != NULL) {
            ddnd_port_dma_in(&d[n++], dst, (const uint8_t *)p->src + skip, 1, bytes, bytes);
        } else {
            /* L3: HyperRAM -> L2 staging (started by the read before), then L2 -> L1; its
             * staging place is free again once this DMA is done */
            const uint8_t *l2 = l3_take(p->l3_addr + skip, bytes);
            ddnd_port_dma_in(&d[n], dst, l2, 1, bytes, bytes);
            ddnd_port_dma_wait(&d[n]);
        }
        if (n == DDND_MAX_XFER) {
            while (n > 0) {
                ddnd_port_dma_wait(&d[--n]);
            }
        }
    }
    return n;
}

/* The loads of tile `t` into buffer t->buf: its parameters when its chunk starts, its inputs. */
static int32_t tile_in(const ddnd_layer_t *L, const ddnd_tile_t *t, int32_t index, uint8_t *arena,
                       uint8_t *l1, uint8_t *staging, ddnd_dma_t *d)
{
    const int32_t n_r = (L->r_total + L->r_chunk - 1) / L->r_chunk;
    int32_t i, n = 0;
    if (index % n_r == 0 && L->n_params > 0) {
        const int32_t chunk = index / n_r;
        n = params_in(L, d, l1 + L->par_l1[chunk & 1], l1 + L->whole_l1, staging, chunk, t->c0,
                      t->c1 - t->c0);
    }
    for (i = 0; i < L->n_in; ++i) {
        if (n == DDND_MAX_XFER) {
            while (n > 0) {
                ddnd_port_dma_wait(&d[--n]);
            }
        }
        n += box_in(&d[n], &L->in[i], arena, l1 + L->in[i].l1[t->buf], t->in_c0[i], t->in_nc[i],
                    t->in_r0[i], t->in_rows[i]);
    }
    return n;
}

/* The output box of tile `t`: whether a DMA is left to wait for (not for a tensor held in L3:
 * its box goes through the bounce buffer to L3 before this returns). */
static int32_t tile_out(const ddnd_layer_t *L, const ddnd_tile_t *t, uint8_t *arena, uint8_t *l1,
                        ddnd_dma_t *d)
{
    const ddnd_operand_t *op = &L->out;
    const int32_t c0 = op->c_mode == DDND_C_ALL ? 0 : t->c0;
    const int32_t nc = op->c_mode == DDND_C_ALL ? op->c : t->c1 - t->c0;
    const int32_t r0 = op->r_mode == DDND_R_ALL ? 0 : t->r0;
    const int32_t rows = op->r_mode == DDND_R_ALL ? op->h : t->r1 - t->r0;
    const uint32_t line = (uint32_t)(rows * op->wb);
    if (op->mem == DDND_MEM_L3) {
        ddnd_port_dma_out(d, g_bounce, l1 + op->l1[t->buf], 1, line * (uint32_t)nc, line * (uint32_t)nc);
        ddnd_port_dma_wait(d);
        l3_box(op, c0, nc, r0, rows, 1);
        return 0;
    }
    uint8_t *dst = arena + op->offset + ((uint32_t)c0 * (uint32_t)op->h + (uint32_t)r0) * (uint32_t)op->wb;
    ddnd_port_dma_out(d, dst, l1 + op->l1[t->buf], (uint32_t)nc, line, (uint32_t)(op->h * op->wb));
    return 1;
}

static void tile_pointers(const ddnd_layer_t *L, ddnd_tile_t *t, int32_t index, uint8_t *l1)
{
    const int32_t n_r = (L->r_total + L->r_chunk - 1) / L->r_chunk;
    int32_t i;
    for (i = 0; i < L->n_in; ++i) {
        t->in[i] = l1 + L->in[i].l1[t->buf];
    }
    t->out = l1 + L->out.l1[t->buf];
    t->par = l1 + L->par_l1[(index / n_r) & 1];
    t->whole = l1 + L->whole_l1;
    t->scratch = l1 + L->scratch_l1;
}

static DDND_SHARED ddnd_tile_t g_tiles[2];
static DDND_SHARED ddnd_dma_t g_dma_in[2][DDND_MAX_XFER];
static DDND_SHARED ddnd_dma_t g_dma_out[2];
static DDND_SHARED int32_t g_n_in[2];
static DDND_SHARED int32_t g_out_busy[2];

static void wait_all(ddnd_dma_t *d, int32_t n)
{
    while (n > 0) {
        ddnd_port_dma_wait(&d[--n]);
    }
}

/* The tile loop. Core 0 drives the DMA: while the other cores compute tile t, it first starts
 * the output DMA of tile t - 1 and the loads of tile t + 1 (into the buffers tiles t - 1 used),
 * then computes its own share, the last one of the split (DDND_LOOP_CORE: the kernels' splits
 * give the last share the fewest outputs). Before tile t starts, core 0 waits for its loads and
 * for the output DMA of tile t - 2, whose buffer tile t writes. */
void ddnd_run_layer(const ddnd_layer_t *L, uint8_t *arena, uint8_t *l1, uint8_t *staging,
                    int32_t core)
{
    const int32_t n_c = (L->c_total + L->c_chunk - 1) / L->c_chunk;
    const int32_t n_t = n_c * ((L->r_total + L->r_chunk - 1) / L->r_chunk);
    int32_t t;
    if (core == 0) {
        tile_geometry(L, 0, &g_tiles[0]);
        g_tiles[0].buf = 0;
        tile_pointers(L, &g_tiles[0], 0, l1);
        g_n_in[0] = tile_in(L, &g_tiles[0], 0, arena, l1, staging, g_dma_in[0]);
        g_out_busy[0] = g_out_busy[1] = 0;
    }
    for (t = 0; t < n_t; ++t) {
        const int32_t b = t & 1;
        if (core == 0) {
            wait_all(g_dma_in[b], g_n_in[b]);
            if (g_out_busy[b]) {
                ddnd_port_dma_wait(&g_dma_out[b]);
                g_out_busy[b] = 0;
            }
        }
        DDND_BARRIER();
        if (core == 0) {
            if (t > 0) {
                g_out_busy[b ^ 1] = tile_out(L, &g_tiles[b ^ 1], arena, l1, &g_dma_out[b ^ 1]);
            }
            if (t + 1 < n_t) {
                ddnd_tile_t *nx = &g_tiles[b ^ 1];
                tile_geometry(L, t + 1, nx);
                nx->buf = b ^ 1;
                tile_pointers(L, nx, t + 1, l1);
                g_n_in[b ^ 1] = tile_in(L, nx, t + 1, arena, l1, staging, g_dma_in[b ^ 1]);
            }
        }
#if defined(DDND_L1_GUARD)
        guard_tile(L, &g_tiles[b], l1);
#endif
        DDND_FOR_MY_CORES(core) {
            L->compute(&g_tiles[b], DDND_LOOP_CORE(core), DDND_N_CORES);
        }
#if defined(DDND_L1_GUARD)
        ASAN_UNPOISON_MEMORY_REGION(l1, ddnd_l1_bytes);
#endif
        DDND_BARRIER();
    }
    if (core == 0 && n_t > 0) {
        const int32_t last = (n_t - 1) & 1;
        g_out_busy[last] = tile_out(L, &g_tiles[last], arena, l1, &g_dma_out[last]);
        if (g_out_busy[last ^ 1]) {
            ddnd_port_dma_wait(&g_dma_out[last ^ 1]);
        }
        if (g_out_busy[last]) {
            ddnd_port_dma_wait(&g_dma_out[last]);
        }
        g_out_busy[0] = g_out_busy[1] = 0;
    }
    DDND_BARRIER();
}
