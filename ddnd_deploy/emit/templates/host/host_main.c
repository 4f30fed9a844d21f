/* host_main.c: the host (and qemu) harness of the emitted network.
 *
 * usage: host_main OUT_DIR FRAME.pgm [FRAME.pgm ...]
 * A frame is a binary PGM; for a model of DDND_IN_CHANNELS > 1 its DDND_IN_CHANNELS planes stacked
 * top to bottom (a W x (C * H) PGM: R, then G, then B for RGB).
 * For frame k it runs ddnd_app_step (crop/resize, network, control), prints the setpoint (yaw
 * rate and forward speed), and writes OUT_DIR/frame<k>_out<i>.raw (graph output i, raw
 * integers) and OUT_DIR/frame<k>_disp.pgm (the disparity shifted to 0..255 for viewing).
 * Exit status: 0, or 1 on a bad argument or an unreadable frame.
 */
#include <stdio.h>

#include "ddnd_app.h"
#include "ddnd_control.h"
#include "ddnd_pgm.h"
#include "ddnd_port.h"

static uint8_t g_file[DDND_PGM_MAX_BYTES];
static uint8_t g_frame[DDND_PGM_MAX_SIDE * DDND_PGM_MAX_SIDE];
static ddnd_disp_t g_disp[DDND_OUT_HEIGHT * DDND_OUT_WIDTH];
static uint8_t g_view[DDND_OUT_HEIGHT * DDND_OUT_WIDTH];
static uint8_t g_view_file[DDND_OUT_HEIGHT * DDND_OUT_WIDTH + 64];

static int write_outputs(const char *dir, int k)
{
    char path[512];
    int i;
    long n;
    for (i = 0; i < DDND_N_OUTPUTS; ++i) {
        const char *name = NULL;
        int32_t nbytes = 0;
        const void *data = ddnd_network_output(i, &name, &nbytes);
        snprintf(path, sizeof path, "%s/frame%d_out%d.raw", dir, k, i);
        if (ddnd_port_write_file(path, data, (size_t)nbytes) != 0) {
            return -1;
        }
    }
    for (i = 0; i < DDND_OUT_HEIGHT * DDND_OUT_WIDTH; ++i) {
        const int32_t v = (int32_t)g_disp[i] - DDND_OUT_ZERO_POINT;
        g_view[i] = (uint8_t)(v < 0 ? 0 : (v > 255 ? 255 : v));
    }
    n = ddnd_pgm_encode(g_view, DDND_OUT_WIDTH, DDND_OUT_HEIGHT, g_view_file, sizeof g_view_file);
    snprintf(path, sizeof path, "%s/frame%d_disp.pgm", dir, k);
    return n < 0 ? -1 : ddnd_port_write_file(path, g_view_file, (size_t)n);
}

int main(int argc, char **argv)
{
    int k;
    if (argc < 3) {
        ddnd_port_print("usage: host_main OUT_DIR FRAME.pgm [FRAME.pgm ...]\n");
        return 1;
    }
    for (k = 2; k < argc; ++k) {
        int32_t w = 0, h = 0, yaw = 0, speed = 0, omap[DDND_CONTROL_MAX_BINS];
        size_t n = 0, offset = 0;
        char line[600];
        if (ddnd_port_read_file(argv[k], g_file, sizeof g_file, &n) != 0 ||
            ddnd_pgm_header(g_file, n, &w, &h, &offset) != 0 ||
            ddnd_pgm_decode(g_file, n, w, h, g_frame) != 0) {
            snprintf(line, sizeof line, "error: cannot read PGM frame %s\n", argv[k]);
            ddnd_port_print(line);
            return 1;
        }
        if (h % DDND_IN_CHANNELS != 0) {
            snprintf(line, sizeof line, "error: PGM frame %s is %d rows, not %d planes of equal height\n",
                     argv[k], (int)h, (int)DDND_IN_CHANNELS);
            ddnd_port_print(line);
            return 1;
        }
        snprintf(line, sizeof line, "frame %d %s\n", k - 2, argv[k]);
        ddnd_port_print(line);
        if (ddnd_app_step(g_frame, w, h / DDND_IN_CHANNELS, g_disp, omap, &yaw, &speed) != 0 ||
            write_outputs(argv[1], k - 2) != 0) {
            ddnd_port_print("error: control or output writing failed\n");
            return 1;
        }
        {
            /* the bytes this frame moved through the memory hierarchy (ddnd_port.h) */
            uint32_t moved[3] = {0, 0, 0};
            int32_t layer, j;
            for (layer = 0; layer < DDND_N_LAYERS_TOTAL; ++layer) {
                for (j = 0; j < 3; ++j) {
                    moved[j] += ddnd_layer_traffic[layer][j];
                }
            }
            snprintf(line, sizeof line, "dma_bytes %d %lu %lu %lu\n", k - 2, (unsigned long)moved[0],
                     (unsigned long)moved[1], (unsigned long)moved[2]);
            ddnd_port_print(line);
        }
    }
    return 0;
}
