/* ddnd_port_gap8.c: the memory hierarchy of ddnd_port.h on the GAP8 (PMSIS).
 *
 * L2 <-> L1: the cluster DMA (pi_cl_dma_cmd / _2d, issued by cluster core 0). L3: the L3
 * image (ddnd_l3.bin) sits in HyperRAM at ddnd_port_l3_base, where main.c copied it at boot;
 * the cluster reaches it through the FC's HyperRAM driver (pi_cl_ram_read, into an L2
 * staging buffer: the micro-DMA writes L2 only), started one read ahead (ddnd_tiles.c). Byte counters as on the host. */
#include "pmsis.h"
#include "bsp/ram.h"

#include "ddnd_port.h"

uint32_t ddnd_port_traffic[4];
struct pi_device *ddnd_port_ram;
uint32_t ddnd_port_l3_base;

/* One cluster-DMA command: 1-D when the L2 lines are contiguous, 2-D otherwise. */
static uint32_t dma(ddnd_dma_t *d, uint32_t l2, uint32_t l1, uint32_t lines, uint32_t line_bytes,
                    uint32_t stride, pi_cl_dma_dir_e dir)
{
    const uint32_t bytes = lines * line_bytes;
    if (lines <= 1 || stride == line_bytes) {
        pi_cl_dma_cmd(l2, l1, bytes, dir, d);
    } else {
        pi_cl_dma_cmd_2d(l2, l1, bytes, stride, line_bytes, dir, d);
    }
    return bytes;
}

void ddnd_port_dma_in(ddnd_dma_t *d, void *l1, const void *l2, uint32_t lines,
                      uint32_t line_bytes, uint32_t stride)
{
    ddnd_port_traffic[1] += dma(d, (uint32_t)l2, (uint32_t)l1, lines, line_bytes, stride,
                                PI_CL_DMA_DIR_EXT2LOC);
}

void ddnd_port_dma_out(ddnd_dma_t *d, void *l2, const void *l1, uint32_t lines,
                       uint32_t line_bytes, uint32_t stride)
{
    ddnd_port_traffic[2] += dma(d, (uint32_t)l2, (uint32_t)l1, lines, line_bytes, stride,
                                PI_CL_DMA_DIR_LOC2EXT);
}

void ddnd_port_dma_wait(ddnd_dma_t *d)
{
    pi_cl_dma_wait(d);
}

void ddnd_port_l3_read(void *l2, uint32_t l3_addr, uint32_t bytes)
{
    pi_cl_ram_req_t req;
    pi_cl_ram_read(ddnd_port_ram, ddnd_port_l3_base + l3_addr, l2, bytes, &req);
    pi_cl_ram_read_wait(&req);
    ddnd_port_traffic[0] += bytes;
}

/* The cluster's remote call to the FC's HyperRAM driver: queued, it runs while the cluster
 * goes on (the FC waits for the cluster task and serves it). */
void ddnd_port_l3_read_start(ddnd_l3_req_t *r, void *l2, uint32_t l3_addr, uint32_t bytes)
{
    pi_cl_ram_read(ddnd_port_ram, ddnd_port_l3_base + l3_addr, l2, bytes, &r->req);
    r->bytes = bytes;
}

void ddnd_port_l3_read_wait(ddnd_l3_req_t *r)
{
    pi_cl_ram_read_wait(&r->req);
    ddnd_port_traffic[0] += r->bytes;
}

/* A spilled activation into HyperRAM after the L3 image (blocking). */
void ddnd_port_l3_write(uint32_t l3_addr, const void *l2, uint32_t bytes)
{
    pi_cl_ram_req_t req;
    pi_cl_ram_write(ddnd_port_ram, ddnd_port_l3_base + l3_addr, (void *)l2, bytes, &req);
    pi_cl_ram_write_wait(&req);
    ddnd_port_traffic[3] += bytes;
}

void ddnd_port_print(const char *text)
{
    printf("%s", text);
}
