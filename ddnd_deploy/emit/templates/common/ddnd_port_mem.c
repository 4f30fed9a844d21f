/* ddnd_port_mem.c: the memory hierarchy of ddnd_port.h on the host and under qemu.
 *
 * L1 is a static array of the target's size (ddnd_network.c), L2 the arena, L3 the image
 * ddnd_l3_image.c holds; DMA transfers are synchronous copies that count their bytes, and the
 * L3 image is reached only through ddnd_port_l3_read. */
#include "ddnd_port.h"
#include "ddnd_arith.h"

#include <string.h>

extern const uint8_t ddnd_l3_image[];
extern const uint32_t ddnd_l3_image_bytes;
extern uint8_t ddnd_l3_act[];            /* L3 after the image: spilled activations */
extern const uint32_t ddnd_l3_act_bytes;

uint32_t ddnd_port_traffic[4];

/* L3 bytes [l3_addr, l3_addr + bytes) for reading: in the image or in the activations after it */
static const uint8_t *l3_at(uint32_t l3_addr, uint32_t bytes)
{
    if (l3_addr + bytes <= ddnd_l3_image_bytes) {
        return ddnd_l3_image + l3_addr;
    }
    if (l3_addr >= ddnd_l3_image_bytes && l3_addr - ddnd_l3_image_bytes + bytes <= ddnd_l3_act_bytes) {
        return ddnd_l3_act + (l3_addr - ddnd_l3_image_bytes);
    }
    return NULL;
}

#if defined(__riscv)
/* rv32 under qemu: picolibc's memcpy goes a byte at a time (6 instructions a byte) */
#define memcpy(dst, src, n) ddnd_copy_bytes((dst), (src), (int32_t)(n))
#endif

/* lines x line_bytes bytes from src (lines src_stride apart) to dst (dst_stride apart) */
static uint32_t copy_2d(uint8_t *dst, uint32_t dst_stride, const uint8_t *src, uint32_t src_stride,
                        uint32_t lines, uint32_t line_bytes)
{
    uint32_t i;
    for (i = 0; i < lines; ++i) {
        memcpy(dst + i * dst_stride, src + i * src_stride, line_bytes);
    }
    return lines * line_bytes;
}

void ddnd_port_dma_in(ddnd_dma_t *d, void *l1, const void *l2, uint32_t lines,
                      uint32_t line_bytes, uint32_t stride)
{
    d->bytes = copy_2d((uint8_t *)l1, line_bytes, (const uint8_t *)l2, stride, lines, line_bytes);
    ddnd_port_traffic[1] += d->bytes;
}

void ddnd_port_dma_out(ddnd_dma_t *d, void *l2, const void *l1, uint32_t lines,
                       uint32_t line_bytes, uint32_t stride)
{
    d->bytes = copy_2d((uint8_t *)l2, stride, (const uint8_t *)l1, line_bytes, lines, line_bytes);
    ddnd_port_traffic[2] += d->bytes;
}

void ddnd_port_dma_wait(ddnd_dma_t *d)
{
    d->bytes = 0;
}

void ddnd_port_l3_read(void *l2, uint32_t l3_addr, uint32_t bytes)
{
    const uint8_t *src = l3_at(l3_addr, bytes);
    if (src != NULL) {
        memcpy(l2, src, bytes);
    }
    ddnd_port_traffic[0] += bytes;
}

void ddnd_port_l3_write(uint32_t l3_addr, const void *l2, uint32_t bytes)
{
    if (l3_addr >= ddnd_l3_image_bytes && l3_addr - ddnd_l3_image_bytes + bytes <= ddnd_l3_act_bytes) {
        memcpy(ddnd_l3_act + (l3_addr - ddnd_l3_image_bytes), l2, bytes);
    }
    ddnd_port_traffic[3] += bytes;
}

/* Synchronous here: the copy is done when it starts; its bytes count when it is waited for. */
void ddnd_port_l3_read_start(ddnd_l3_req_t *r, void *l2, uint32_t l3_addr, uint32_t bytes)
{
    const uint8_t *src = l3_at(l3_addr, bytes);
    if (src != NULL) {
        memcpy(l2, src, bytes);
    }
    r->bytes = bytes;
}

void ddnd_port_l3_read_wait(ddnd_l3_req_t *r)
{
    ddnd_port_traffic[0] += r->bytes;
    r->bytes = 0;
}
