/* ddnd_app.c: see ddnd_app.h. */
#include "ddnd_app.h"

#include "ddnd_control.h"
#include "ddnd_control_params.h"
#include "ddnd_pgm.h"
#include "ddnd_port.h"

#define DDND_RAD_TO_DEG_Q16 INT64_C(3754936) /* round(180 / pi * 2^16) */

/* the law's phi_dot (rad/s, Q16) and speed factor (Q16) as the setpoint's units */
static void setpoint_units(int32_t phi_dot_q16, int32_t factor_q16, int32_t *yaw_deg_q16,
                           int32_t *speed_m_s_q16)
{
    /* rad/s to deg/s: |phi_dot| < 2^31 (Q16) times 2^22 fits int64 */
    *yaw_deg_q16 = (int32_t)((phi_dot_q16 * DDND_RAD_TO_DEG_Q16 + 32768) >> 16);
    /* factor (Q16, in [0, 2^16]) times the cruise speed (Q16, <= 10 m/s < 2^20): below 2^37 */
    *speed_m_s_q16 = (int32_t)(((int64_t)factor_q16 * DDND_CRUISE_SPEED_Q16 + 32768) >> 16);
}

int ddnd_app_setpoint(const ddnd_disp_t *disp, int32_t *omap_q16, int32_t *yaw_deg_q16,
                      int32_t *speed_m_s_q16)
{
    int32_t phi_dot_q16 = 0, factor_q16 = 0;
    if (ddnd_control_step(disp, &ddnd_control_config, omap_q16, &phi_dot_q16, &factor_q16) != 0) {
        return -1;
    }
    setpoint_units(phi_dot_q16, factor_q16, yaw_deg_q16, speed_m_s_q16);
    return 0;
}

/* the pool scratch: the cores' sums (8-byte aligned), then the levels' depths */
#define POOL_SUMS(scratch) ((int64_t *)(void *)(scratch))
#define POOL_LEVELS(scratch) \
    ((int32_t *)(void *)((scratch) + sizeof(int64_t) * DDND_APP_MAX_CORES * DDND_CONTROL_MAX_BINS))

static const int32_t *pool_levels(uint8_t *scratch)
{
    return ddnd_control_config.dtype == DDND_DISP_INT16 ? NULL : POOL_LEVELS(scratch);
}

void ddnd_app_pool_levels(uint8_t *scratch, int32_t core, int32_t n_cores)
{
    if (ddnd_obstacle_check(&ddnd_control_config) == 0 && pool_levels(scratch) != NULL) {
        ddnd_obstacle_levels(&ddnd_control_config, core, n_cores, POOL_LEVELS(scratch));
    }
}

void ddnd_app_pool_part(const ddnd_disp_t *disp, uint8_t *scratch, int32_t core, int32_t n_cores)
{
    if (ddnd_obstacle_check(&ddnd_control_config) == 0) {
        ddnd_obstacle_part(disp, &ddnd_control_config, pool_levels(scratch), core, n_cores,
                           POOL_SUMS(scratch) + core * ddnd_control_config.n_bins);
    }
}

int ddnd_app_setpoint_pooled(uint8_t *scratch, int32_t n_cores, int32_t *omap_q16,
                             int32_t *yaw_deg_q16, int32_t *speed_m_s_q16)
{
    int32_t phi_dot_q16 = 0, factor_q16 = 0;
    if (ddnd_obstacle_check(&ddnd_control_config) != 0) {
        return -1;
    }
    ddnd_obstacle_reduce(POOL_SUMS(scratch), n_cores, &ddnd_control_config, omap_q16);
    if (ddnd_control_step_map(omap_q16, &ddnd_control_config, &phi_dot_q16, &factor_q16) != 0) {
        return -1;
    }
    setpoint_units(phi_dot_q16, factor_q16, yaw_deg_q16, speed_m_s_q16);
    return 0;
}

int ddnd_app_step(const uint8_t *camera, int32_t cam_w, int32_t cam_h, ddnd_disp_t *disp,
                  int32_t *omap_q16, int32_t *yaw_deg_q16, int32_t *speed_m_s_q16)
{
    /* the model input is resized straight into its place in the network's arena */
#if DDND_IN_CHANNELS > 1
    int32_t c;
    for (c = 0; c < DDND_IN_CHANNELS; ++c) {    /* plane by plane */
        ddnd_crop_resize(camera + (int64_t)c * cam_w * cam_h, cam_w, cam_h,
                         ddnd_network_input() + c * DDND_IN_HEIGHT * DDND_IN_WIDTH, DDND_IN_WIDTH,
                         DDND_IN_HEIGHT);
    }
#else
    ddnd_crop_resize(camera, cam_w, cam_h, ddnd_network_input(), DDND_IN_WIDTH, DDND_IN_HEIGHT);
#endif
    ddnd_network_run(ddnd_network_input(), disp);
    if (ddnd_app_setpoint(disp, omap_q16, yaw_deg_q16, speed_m_s_q16) != 0) {
        return -1;
    }
    return ddnd_port_send_setpoint(*yaw_deg_q16, *speed_m_s_q16);
}
