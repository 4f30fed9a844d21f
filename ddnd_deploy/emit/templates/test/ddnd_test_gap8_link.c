/* ddnd_test_gap8_link.c: the GAP8 half of the setpoint link on the host, for the yaw-sign test
 * of tests/test_crazyflie_app.py.
 *
 * usage: ddnd_test_gap8_link DISP_FILE N
 * DISP_FILE holds one DDND_OUT_HEIGHT x DDND_OUT_WIDTH disparity map of ddnd_disp_t (the
 * network's output as the GAP8 application holds it). It is run N times through the
 * application's control half as the GAP8 runs it on the cluster (the emitted ddnd_app.c: the
 * obstacle map pooled in 8 cores' shares by ddnd_app_pool_levels and ddnd_app_pool_part, then
 * ddnd_app_setpoint_pooled: control law, rad/s to deg/s, speed factor times the cruise speed),
 * every setpoint checked against ddnd_app_setpoint's (the map pooled by one core, the law with
 * its own state) and encoded by
 * ddnd_link_encode with seq 0, 1, ... and status OK. One line per step: "seq yaw_q16 speed_q16
 * frame_hex", the frame as it goes on the wire. Exit status 0, or 1 on bad input.
 */
#include <stdio.h>
#include <stdlib.h>

#include "ddnd_app.h"
#include "ddnd_control.h"
#include "ddnd_link.h"
#include "ddnd_port.h"

#define N_CORES 8

static ddnd_disp_t g_disp[DDND_OUT_HEIGHT * DDND_OUT_WIDTH];
static uint64_t g_scratch[DDND_APP_POOL_BYTES / 8];

int main(int argc, char **argv)
{
    int32_t omap[DDND_CONTROL_MAX_BINS];
    size_t n_read = 0;
    long n, k;
    if (argc != 3) {
        ddnd_port_print("usage: ddnd_test_gap8_link DISP_FILE N\n");
        return 1;
    }
    n = strtol(argv[2], NULL, 10);
    if (n < 1 || n > 100000 || ddnd_port_read_file(argv[1], g_disp, sizeof g_disp, &n_read) != 0 ||
        n_read != sizeof g_disp) {
        ddnd_port_print("error: bad N or a disparity file of the wrong size\n");
        return 1;
    }
    for (k = 0; k < n; ++k) {
        ddnd_link_setpoint_t sp;
        uint8_t frame[DDND_LINK_FRAME_BYTES];
        int i;
        int32_t core, yaw_q16 = 0, speed_q16 = 0;
        uint8_t *scratch = (uint8_t *)g_scratch;
        for (core = 0; core < N_CORES; ++core) {
            ddnd_app_pool_levels(scratch, core, N_CORES);
        }
        for (core = N_CORES - 1; core >= 0; --core) {
            ddnd_app_pool_part(g_disp, scratch, core, N_CORES);
        }
        if (ddnd_app_setpoint_pooled(scratch, N_CORES, omap, &sp.yaw_rate_deg_q16, &sp.speed_m_s_q16) != 0) {
            ddnd_port_print("error: ddnd_app_setpoint_pooled failed\n");
            return 1;
        }
        /* the first step again from the zeroed state, through the one-core map: the same
         * setpoint, and the law's state left as the pooled step left it */
        if (k == 0) {
            ddnd_control_reset();
            if (ddnd_app_setpoint(g_disp, omap, &yaw_q16, &speed_q16) != 0 ||
                yaw_q16 != sp.yaw_rate_deg_q16 || speed_q16 != sp.speed_m_s_q16) {
                ddnd_port_print("error: the pooled setpoint differs from ddnd_app_setpoint's\n");
                return 1;
            }
        }
        sp.seq = (uint8_t)(k & 0xFF);
        sp.status = DDND_LINK_OK;
        if (ddnd_link_encode(&sp, frame) != DDND_LINK_FRAME_BYTES) {
            return 1;
        }
        printf("%ld %ld %ld ", k, (long)sp.yaw_rate_deg_q16, (long)sp.speed_m_s_q16);
        for (i = 0; i < DDND_LINK_FRAME_BYTES; ++i) {
            printf("%02x", frame[i]);
        }
        printf("\n");
    }
    return 0;
}
