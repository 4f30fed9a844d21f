/* ddnd_port_files.c: the camera and link functions of ddnd_port.h for the host and qemu.
 *
 * The "camera" reads the PGM files named by ddnd_port_files_set_frames one after the other;
 * the setpoint is printed as two lines, "yaw_rate_deg_s <value>" and "forward_speed_m_s <value>".
 * Built on ddnd_port_print and ddnd_port_read_file, so it serves ddnd_port_host.c and ddnd_port_rv32.c.
 */
#include "ddnd_port.h"

#include <stdio.h>

#include "ddnd_pgm.h"

static const char *const *g_frames;
static int g_n_frames, g_next_frame;
static int32_t g_cam_width, g_cam_height;

void ddnd_port_files_set_frames(const char *const *paths, int n)
{
    g_frames = paths;
    g_n_frames = n;
    g_next_frame = 0;
}

int ddnd_port_camera_open(int32_t width, int32_t height)
{
    g_cam_width = width;
    g_cam_height = height;
    return g_n_frames > 0 ? 0 : -1;
}

int ddnd_port_camera_capture(uint8_t *frame)
{
    static uint8_t file[DDND_PGM_MAX_BYTES];
    size_t n = 0;
    if (g_next_frame >= g_n_frames) {
        return -1;
    }
    if (ddnd_port_read_file(g_frames[g_next_frame++], file, sizeof file, &n) != 0) {
        return -2;
    }
    return ddnd_pgm_decode(file, n, g_cam_width, g_cam_height, frame);
}

int ddnd_port_link_open(void)
{
    return 0;
}

/* Print "name value" with value = q16 / 65536 to 4 decimals, integer arithmetic only. */
static void print_q16(const char *name, int32_t q16)
{
    const int64_t v = q16;
    const int64_t mag = v < 0 ? -v : v;
    const int64_t frac = ((mag & 0xffff) * 10000 + 32768) >> 16;
    char line[64];
    snprintf(line, sizeof line, "%s %s%ld.%04ld\n", name, v < 0 ? "-" : "",
             (long)((mag >> 16) + frac / 10000), (long)(frac % 10000));
    ddnd_port_print(line);
}

int ddnd_port_send_setpoint(int32_t yaw_rate_deg_q16, int32_t speed_m_s_q16)
{
    print_q16("yaw_rate_deg_s", yaw_rate_deg_q16);
    print_q16("forward_speed_m_s", speed_m_s_q16);
    return 0;
}
