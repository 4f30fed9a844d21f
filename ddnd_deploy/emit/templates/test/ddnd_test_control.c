/* ddnd_test_control.c: run ddnd_control on a batch of disparity maps from a file.
 *
 * usage: ddnd_test_control BATCH_FILE COUNT HEIGHT WIDTH WINDOW N_BINS ROW0 COL0 DTYPE ZP
 *            DISP_MULT DISP_SHIFT MIN_DISP_Q24 MAX_DISP_Q24 C_AVOID_Q16 LAMBDA_Q16 PHI_Q16
 *            INV_TWO_SIGMA2_Q16 OPTIONS CENTER_LO CENTER_HI STOP_DEPTH_Q16 SLOW_DEPTH_Q16
 *            TIE_DEPTH_Q16 TIE_RATE_Q16 TIE_SHARPNESS_Q16 ALPHA_Q16 RELEASE_DEPTH_Q16 PSI_Q16...
 * (the order of ddnd_deploy.control.fixedpoint.SCALAR_FIELDS). BATCH_FILE holds COUNT maps
 * of HEIGHT x WIDTH elements of DTYPE back to back, flown as consecutive control steps (one
 * ddnd_control_state, zeroed at the start, carries the low-pass and commit from map to map). For each
 * map one line is printed: the obstacle map (Q16), phi_dot (Q16), then the speed factor
 * (Q16). Every map's obstacle map is also pooled as a team of 1, 3 and 8 cores would pool it
 * (ddnd_obstacle_levels, _part, _reduce: the GAP8's cluster), and must equal ddnd_obstacle_map's.
 * Exit status: 0, or 1 on bad arguments/input or a pooled map that differs.
 */
#include <stdio.h>
#include <stdlib.h>

#include "ddnd_control.h"
#include "ddnd_port.h"

#define BATCH_CAP (4 * 1024 * 1024)
#define N_FIELDS 26

static uint32_t g_batch_words[BATCH_CAP / 4]; /* word-aligned for int16 maps */

/* The obstacle map pooled by n_cores cores (each core's steps one after another, the levels
 * table complete before any core sums), compared with omap: 0 when equal. */
static int pooled_differs(const void *disp, const ddnd_control_params *p, int32_t n_cores,
                          const int32_t *omap)
{
    static int32_t levels[DDND_CONTROL_LEVELS];
    static int64_t sums[8 * DDND_CONTROL_MAX_BINS];
    int32_t pooled[DDND_CONTROL_MAX_BINS];
    const int32_t *table = p->dtype == DDND_DISP_INT16 ? NULL : levels;
    int32_t core, b;
    for (core = 0; table != NULL && core < n_cores; ++core) {
        ddnd_obstacle_levels(p, core, n_cores, levels);
    }
    for (core = n_cores - 1; core >= 0; --core) {
        ddnd_obstacle_part(disp, p, table, core, n_cores, sums + core * p->n_bins);
    }
    ddnd_obstacle_reduce(sums, n_cores, p, pooled);
    for (b = 0; b < p->n_bins; ++b) {
        if (pooled[b] != omap[b]) {
            return 1;
        }
    }
    return 0;
}

int main(int argc, char **argv)
{
    ddnd_control_params p;
    ddnd_control_state state = {0, 0};
    int32_t *fields[N_FIELDS];
    int32_t omap[DDND_CONTROL_MAX_BINS], phi_dot = 0, speed = 0;
    char line[24 * (DDND_CONTROL_MAX_BINS + 3)];
    size_t n = 0, map_bytes, pos;
    long count, i;
    int k, b;
    uint8_t *const g_batch = (uint8_t *)g_batch_words;
    fields[0] = &p.height; fields[1] = &p.width; fields[2] = &p.window; fields[3] = &p.n_bins;
    fields[4] = &p.row0; fields[5] = &p.col0; fields[6] = &p.dtype; fields[7] = &p.zero_point;
    fields[8] = &p.disp_mult; fields[9] = &p.disp_shift; fields[10] = &p.min_disp_q24;
    fields[11] = &p.max_disp_q24; fields[12] = &p.c_avoid_q16; fields[13] = &p.lambda_q16;
    fields[14] = &p.phi_q16; fields[15] = &p.inv_two_sigma2_q16; fields[16] = &p.options;
    fields[17] = &p.center_lo; fields[18] = &p.center_hi; fields[19] = &p.stop_depth_q16;
    fields[20] = &p.slow_depth_q16; fields[21] = &p.tie_depth_q16; fields[22] = &p.tie_rate_q16;
    fields[23] = &p.tie_sharpness_q16; fields[24] = &p.alpha_q16;
    fields[25] = &p.release_depth_q16;
    if (argc < 3 + N_FIELDS) {
        ddnd_port_print("error: too few arguments\n");
        return 1;
    }
    count = strtol(argv[2], NULL, 10);
    for (k = 0; k < N_FIELDS; ++k) {
        *fields[k] = (int32_t)strtol(argv[3 + k], NULL, 10);
    }
    if (p.n_bins < 1 || p.n_bins > DDND_CONTROL_MAX_BINS || argc != 3 + N_FIELDS + p.n_bins) {
        ddnd_port_print("error: bearing count does not match n_bins\n");
        return 1;
    }
    for (b = 0; b < p.n_bins; ++b) {
        p.psi_q16[b] = (int32_t)strtol(argv[3 + N_FIELDS + b], NULL, 10);
    }
    map_bytes = (size_t)p.height * (size_t)p.width * (p.dtype == DDND_DISP_INT16 ? 2u : 1u);
    if (ddnd_port_read_file(argv[1], g_batch, sizeof g_batch_words, &n) != 0 ||
        n != map_bytes * (size_t)count) {
        ddnd_port_print("error: cannot read the batch file or its size is wrong\n");
        return 1;
    }
    for (i = 0; i < count; ++i) {
        if (ddnd_control_run(g_batch + (size_t)i * map_bytes, &p, &state, omap, &phi_dot,
                             &speed) != 0) {
            ddnd_port_print("error: invalid control parameters\n");
            return 1;
        }
        if (pooled_differs(g_batch + (size_t)i * map_bytes, &p, 1, omap) ||
            pooled_differs(g_batch + (size_t)i * map_bytes, &p, 3, omap) ||
            pooled_differs(g_batch + (size_t)i * map_bytes, &p, 8, omap)) {
            ddnd_port_print("error: the obstacle map pooled by a team differs\n");
            return 1;
        }
        pos = 0;
        for (b = 0; b < p.n_bins; ++b) {
            pos += (size_t)snprintf(line + pos, sizeof line - pos, "%ld ", (long)omap[b]);
        }
        snprintf(line + pos, sizeof line - pos, "%ld %ld\n", (long)phi_dot, (long)speed);
        ddnd_port_print(line);
    }
    return 0;
}
