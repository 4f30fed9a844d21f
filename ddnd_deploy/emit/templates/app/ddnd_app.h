/* ddnd_app.h: one step of the application, shared by the GAP8 main and the host harness:
 * camera frame -> crop/resize -> network -> obstacle map + control law -> setpoint (yaw rate
 * and forward speed). */
#ifndef DDND_APP_H
#define DDND_APP_H

#include <stdint.h>

#include "ddnd_network.h"

/* Process one camera frame (cam_w x cam_h grey). disp receives the disparity map, omap_q16
 * the obstacle map (DDND_CONTROL_MAX_BINS entries at most), *yaw_deg_q16 the yaw rate (deg/s,
 * Q16) and *speed_m_s_q16 the forward speed (m/s, Q16), both also sent through
 * ddnd_port_send_setpoint. 0 or negative. */
int ddnd_app_step(const uint8_t *camera, int32_t cam_w, int32_t cam_h, ddnd_disp_t *disp,
                  int32_t *omap_q16, int32_t *yaw_deg_q16, int32_t *speed_m_s_q16);

/* The control half of a step: obstacle map and control law of the disparity disp; the yaw rate
 * in deg/s (Q16) and the forward speed in m/s (Q16: the law's speed factor times
 * DDND_CRUISE_SPEED_Q16). 0 or negative. (The GAP8 main runs the network on the cluster, then
 * this on the FC.) */
int ddnd_app_setpoint(const ddnd_disp_t *disp, int32_t *omap_q16, int32_t *yaw_deg_q16,
                      int32_t *speed_m_s_q16);

#endif /* DDND_APP_H */
