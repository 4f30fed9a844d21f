/* ddnd_app.h: one step of the application, shared by the GAP8 main and the host harness:
 * camera frame -> crop/resize -> network -> obstacle map + control law -> setpoint (yaw rate
 * and forward speed). */
#ifndef DDND_APP_H
#define DDND_APP_H

#include <stdint.h>

#include "ddnd_control.h"
#include "ddnd_network.h"

/* Process one camera frame (cam_w x cam_h grey; for a model of DDND_IN_CHANNELS > 1, that many
 * planes of cam_w x cam_h one after another, each cropped and resized as a grey frame). disp receives the disparity map, omap_q16
 * the obstacle map (DDND_CONTROL_MAX_BINS entries at most), *yaw_deg_q16 the yaw rate (deg/s,
 * Q16) and *speed_m_s_q16 the forward speed (m/s, Q16), both also sent through
 * ddnd_port_send_setpoint. 0 or negative. */
int ddnd_app_step(const uint8_t *camera, int32_t cam_w, int32_t cam_h, ddnd_disp_t *disp,
                  int32_t *omap_q16, int32_t *yaw_deg_q16, int32_t *speed_m_s_q16);

/* The control half of a step: obstacle map and control law of the disparity disp; the yaw rate
 * in deg/s (Q16) and the forward speed in m/s (Q16: the law's speed factor times
 * DDND_CRUISE_SPEED_Q16). 0 or negative. (The GAP8 main runs the pooled form below on the
 * cluster; the host harness runs this.) */
int ddnd_app_setpoint(const ddnd_disp_t *disp, int32_t *omap_q16, int32_t *yaw_deg_q16,
                      int32_t *speed_m_s_q16);

/* The control half with the obstacle map pooled by a team of n_cores <= DDND_APP_MAX_CORES
 * (the GAP8 main runs it on the cluster, in the L1 block the network is done with): scratch is
 * DDND_APP_POOL_BYTES, 8-byte aligned. Every core runs ddnd_app_pool_levels, then (after a
 * barrier) ddnd_app_pool_part; then one core runs ddnd_app_setpoint_pooled, which reduces the
 * map into omap_q16 (DDND_CONTROL_MAX_BINS entries) and applies the law as
 * ddnd_app_setpoint does: the same setpoint, bit for bit. 0 or negative. */
#define DDND_APP_MAX_CORES 8
#define DDND_APP_POOL_BYTES (8 * DDND_APP_MAX_CORES * DDND_CONTROL_MAX_BINS + 4 * DDND_CONTROL_LEVELS)
void ddnd_app_pool_levels(uint8_t *scratch, int32_t core, int32_t n_cores);
void ddnd_app_pool_part(const ddnd_disp_t *disp, uint8_t *scratch, int32_t core, int32_t n_cores);
int ddnd_app_setpoint_pooled(uint8_t *scratch, int32_t n_cores, int32_t *omap_q16,
                             int32_t *yaw_deg_q16, int32_t *speed_m_s_q16);

#endif /* DDND_APP_H */
