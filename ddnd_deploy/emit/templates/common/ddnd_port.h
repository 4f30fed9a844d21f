/* ddnd_port.h: the thin platform layer under the application, kernels and test drivers.
 *
 * Implementations: ddnd_port_host.c (stdio) or ddnd_port_rv32.c (qemu-riscv32 user mode:
 * Linux system calls, no libc stdio), each with ddnd_port_files.c (PGM files as the camera,
 * the yaw-rate command printed); and ddnd_port_gap8.c (PMSIS: HM01B0 camera, UART to the
 * Crazyflie).
 * Every function returns 0 on success and a negative value on failure.
 */
#ifndef DDND_PORT_H
#define DDND_PORT_H

#include <stddef.h>
#include <stdint.h>

/* Cluster parallelism and SIMD, used by ddnd_network.c and the fast kernels.
 *   DDND_N_CORES        cores that share each layer (the kernels take core, n_cores);
 *   DDND_CORE_ID()      this core's index, DDND_BARRIER() waits for the whole team;
 *   DDND_TEAM_FORK(f, a) runs void f(void *a) on every core;
 *   DDND_SDOT4(acc, a, b) acc + the dot product of 4 int8 at a and b (4-byte aligned);
 *   DDND_DOT_BY4        defined where the dot products should go 4 bytes a step (by
 *                       DDND_SDOT4) rather than by a loop left to the compiler's vectoriser.
 * The GAP8 (DDND_TARGET_GAP8) runs the 8 cluster cores under pi_cl_team_fork and uses the
 * RI5CY dot-product instruction. Elsewhere there is no team: ddnd_network.c runs the
 * DDND_SIM_CORES (default 1) slices of each layer one after another on the one thread, a
 * test that the output does not depend on the split (-DDDND_SIM_CORES=8). */
#if defined(DDND_TARGET_GAP8)
#include "pmsis.h"
#define DDND_N_CORES 8
#define DDND_CORE_ID() ((int32_t)pi_core_id())
#define DDND_BARRIER() pi_cl_team_barrier()
#define DDND_TEAM_FORK(f, a) pi_cl_team_fork(DDND_N_CORES, (f), (a))
/* pv.sdotsp.b rd, rs1, rs2 (rd += 4 int8 x int8 products), written with .insn: Debian's
 * binutils do not know the Xpulp mnemonics (encoding: gvsoc's isa_riscv_gen.py). */
static inline int32_t ddnd_sdot4(int32_t acc, uint32_t a, uint32_t b)
{
    __asm__(".insn r 0x57, 1, 0x5C, %0, %1, %2" : "+r"(acc) : "r"(a), "r"(b));
    return acc;
}
#define DDND_SDOT4(acc, a, b) \
    ddnd_sdot4((acc), *(const uint32_t *)(const void *)(a), *(const uint32_t *)(const void *)(b))
#define DDND_DOT_BY4 1
#else
#ifndef DDND_SIM_CORES
#define DDND_SIM_CORES 1
#endif
#define DDND_N_CORES DDND_SIM_CORES
/* The portable DDND_SDOT4. Scalar RISC-V cores (rv32imc) take the dot products 4 bytes a
 * step through it (an unrolled loop); vector hosts take a plain loop that gcc vectorises. */
#define DDND_SDOT4(acc, a, b) \
    ((acc) + (a)[0] * (b)[0] + (a)[1] * (b)[1] + (a)[2] * (b)[2] + (a)[3] * (b)[3])
#if defined(__riscv)
#define DDND_DOT_BY4 1
#endif
#endif

/* The memory hierarchy (ddnd_tiles.c moves every tile through it).
 *   ddnd_port_dma_in / _out  start a 2-D copy L2 -> L1 / L1 -> L2 of `lines` lines of
 *                            line_bytes bytes, `stride` bytes apart in L2 and packed in L1;
 *   ddnd_port_dma_wait       waits for one of them;
 *   ddnd_port_l3_read        copies bytes of the L3 image (HyperRAM) into L2 (blocking);
 *   ddnd_port_l3_read_start  starts such a copy (on the GAP8 the FC's HyperRAM driver runs it
 *                            while the cluster computes), ddnd_port_l3_read_wait waits for it
 *                            and counts its bytes (in the layer that uses them);
 *   ddnd_port_l3_write       copies bytes of L2 to L3 after the image (an activation the plan
 *                            spills there; blocking);
 *   ddnd_port_traffic        bytes moved: [0] L3 -> L2, [1] L2 -> L1, [2] L1 -> L2, [3] L2 -> L3.
 * The GAP8 uses the cluster DMA and the HyperRAM driver; the host and qemu copy with memcpy
 * (ddnd_port_mem.c), so the same tiled program runs everywhere. DDND_FOR_MY_CORES runs the
 * compute step of a tile for the calling core on the GAP8, for every core in turn elsewhere
 * (last to first with -DDDND_SIM_REVERSE). */
#if defined(DDND_TARGET_GAP8)
#include "bsp/ram.h"
typedef pi_cl_dma_cmd_t ddnd_dma_t;
typedef struct { pi_cl_ram_req_t req; uint32_t bytes; } ddnd_l3_req_t;
#define DDND_CYCLES() ((uint32_t)pi_perf_read(PI_PERF_CYCLES))
#define DDND_FOR_MY_CORES(core) for (int32_t ddnd_k_ = (core); ddnd_k_ <= (core); ++ddnd_k_)
#else
typedef struct { uint32_t bytes; } ddnd_dma_t;
typedef struct { uint32_t bytes; } ddnd_l3_req_t;
#define DDND_CYCLES() 0u
#define DDND_CORE_ID() 0
#if defined(DDND_SIM_REVERSE)
/* the cores in reverse order: a kernel that read another core's share of its output (a race
 * on the GAP8, where they run at once) would give other bits than in order */
#define DDND_FOR_MY_CORES(core) for (int32_t ddnd_k_ = DDND_N_CORES - 1 + 0 * (core); ddnd_k_ >= 0; --ddnd_k_)
#else
#define DDND_FOR_MY_CORES(core) for (int32_t ddnd_k_ = 0; ddnd_k_ < DDND_N_CORES + 0 * (core); ++ddnd_k_)
#endif
#define DDND_BARRIER() ((void)0)
#endif
/* The share of a kernel's split that core `core` computes: on the GAP8 core 0, which drives
 * the DMA beside its share, takes the last one (ddnd_tiles.c) */
#if defined(DDND_TARGET_GAP8)
#define DDND_LOOP_CORE(core) (DDND_N_CORES - 1 - ddnd_k_)
#else
#define DDND_LOOP_CORE(core) ddnd_k_
#endif
#define DDND_SHARED

void ddnd_port_dma_in(ddnd_dma_t *d, void *l1, const void *l2, uint32_t lines,
                      uint32_t line_bytes, uint32_t stride);
void ddnd_port_dma_out(ddnd_dma_t *d, void *l2, const void *l1, uint32_t lines,
                       uint32_t line_bytes, uint32_t stride);
void ddnd_port_dma_wait(ddnd_dma_t *d);
void ddnd_port_l3_read(void *l2, uint32_t l3_addr, uint32_t bytes);
void ddnd_port_l3_read_start(ddnd_l3_req_t *r, void *l2, uint32_t l3_addr, uint32_t bytes);
void ddnd_port_l3_read_wait(ddnd_l3_req_t *r);
void ddnd_port_l3_write(uint32_t l3_addr, const void *l2, uint32_t bytes);
extern uint32_t ddnd_port_traffic[4];

/* Write a NUL-terminated string to the console (stdout). */
void ddnd_port_print(const char *text);

/* Read a whole file into buf (at most cap bytes); *n_read receives its length. A file longer
 * than cap is an error. */
int ddnd_port_read_file(const char *path, void *buf, size_t cap, size_t *n_read);

/* Create or replace a file with n bytes. */
int ddnd_port_write_file(const char *path, const void *buf, size_t n);

/* Open the camera for frames of width x height 8-bit grey pixels. */
int ddnd_port_camera_open(int32_t width, int32_t height);

/* Grab one frame (width * height bytes, row-major) into frame. */
int ddnd_port_camera_capture(uint8_t *frame);

/* Open the link to the flight controller. */
int ddnd_port_link_open(void);

/* Send the setpoint to the flight controller: yaw rate (deg/s, Q16, + left) and forward speed
 * (m/s, Q16). */
int ddnd_port_send_setpoint(int32_t yaw_rate_deg_q16, int32_t speed_m_s_q16);

/* Host and qemu only (ddnd_port_files.c): the PGM files the camera returns, in order. */
void ddnd_port_files_set_frames(const char *const *paths, int n);

#endif /* DDND_PORT_H */
