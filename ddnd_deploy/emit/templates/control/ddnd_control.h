/* ddnd_control.h: obstacle map, behaviour arbitration and the flying law in fixed point (no floats).
 *
 * The C twin of ddnd_deploy/control/{obstacle_map,arbitration,law}.py. Every real number is an
 * integer with a stated binary point: Qn means value * 2^n. The parameters (bearings, gains,
 * the disparity's quantization) are computed once on the host by
 * ddnd_deploy.control.fixedpoint.control_params and written into ddnd_control_params.h.
 */
#ifndef DDND_CONTROL_H
#define DDND_CONTROL_H

#include <stdint.h>

#define DDND_CONTROL_MAX_BINS 64

enum { DDND_DISP_INT8 = 0, DDND_DISP_UINT8 = 1, DDND_DISP_INT16 = 2 };

/* Option bits of ddnd_control_params.options (0: the paper's arbitration exactly). */
enum { DDND_CONTROL_SPEED = 1, DDND_CONTROL_TIE = 2, DDND_CONTROL_LOWPASS = 4, DDND_CONTROL_COMMIT = 8 };

typedef struct {
    int32_t height, width;      /* disparity map size */
    int32_t window;             /* pooling window (rows of the band and columns per bin) */
    int32_t n_bins, row0, col0; /* band layout: first row, first column, number of bins */
    int32_t dtype;              /* DDND_DISP_* of the disparity map */
    int32_t zero_point;         /* disparity = scale * (q - zero_point), sigmoid in (0, 1) */
    int32_t disp_mult;          /* (max_disp - min_disp) * scale = disp_mult * 2^-disp_shift */
    int32_t disp_shift;         /* in [25, 62] so that the Q24 product rounds once */
    int32_t min_disp_q24;       /* 1 / max_depth, Q24 */
    int32_t max_disp_q24;       /* 1 / min_depth, Q24 */
    int32_t c_avoid_q16;        /* c_avoid (1/m), Q16 */
    int32_t lambda_q16;         /* lambda_avoid (1/s), Q16 */
    int32_t phi_q16;            /* current bearing (rad), Q16 */
    int32_t inv_two_sigma2_q16; /* 1 / (2 sigma^2) (1/rad^2), Q16 */
    int32_t options;            /* DDND_CONTROL_* bits */
    int32_t center_lo, center_hi; /* central bins [lo, hi): d_near is their minimum */
    int32_t stop_depth_q16;     /* speed 0 at or below this d_near (m), Q16 */
    int32_t slow_depth_q16;     /* full speed at or above this d_near (m), Q16; > stop */
    int32_t tie_depth_q16;      /* tie-break weight 0 at this d_near (m), 1 at stop; > stop */
    int32_t tie_rate_q16;       /* turn rate the tie-break raises |phi_dot| towards (rad/s), Q16, <= 10 */
    int32_t tie_sharpness_q16;  /* gain on (L - R) / (L + R) of the side choice, Q16, <= 64 */
    int32_t alpha_q16;          /* low-pass weight of the new command, Q16 in (0, 2^16] */
    int32_t release_depth_q16;  /* commit: the latched turn ends at this d_near (m), Q16; > stop */
    int32_t psi_q16[DDND_CONTROL_MAX_BINS]; /* bearing of each bin (rad, + left), Q16 */
} ddnd_control_params;

/* State carried between control steps (the low-pass, the commit); zero it before the first step. */
typedef struct {
    int32_t phi_dot_q16; /* the last command */
    int32_t turn_side;   /* the committed turn: +1 left, -1 right, 0 none */
} ddnd_control_state;

/* exp(-x) for x >= 0 given in Q16, result in Q30 (relative error below 2e-6). */
int32_t ddnd_exp_neg_q30(int64_t x_q16);

/* Depth (m, Q16) of one disparity level q (the integer of the map). */
int32_t ddnd_depth_q16(int32_t q, const ddnd_control_params *p);

/* Obstacle map: mean depth (m, Q16) of each bin of the centre band. disp is the H x W map of
 * p->dtype. Returns 0, or -1 for parameters that do not describe a valid band. */
int ddnd_obstacle_map(const void *disp, const ddnd_control_params *p, int32_t *omap_q16);

/* The obstacle map of ddnd_obstacle_map, pooled by a team of n_cores (the GAP8's cluster):
 *   ddnd_obstacle_check    0, or -1 for parameters that do not describe a valid band;
 *   ddnd_obstacle_levels   for an 8-bit map, core's share of the depth (m, Q16) of every level:
 *                          depth_q16[q + 128] (int8) or depth_q16[q] (uint8), of
 *                          DDND_CONTROL_LEVELS entries, ddnd_depth_q16's values;
 *   ddnd_obstacle_part     core's share of the band's pixels summed into sums[n_bins]: their
 *                          depths looked up in depth_q16 (every level filled in by then) or,
 *                          with depth_q16 NULL (an int16 map), computed;
 *   ddnd_obstacle_reduce   the map from the n_cores sums (core k's at sums + k * n_bins).
 * Integer sums in any order: omap_q16 is ddnd_obstacle_map's, bit for bit, for any n_cores. */
#define DDND_CONTROL_LEVELS 256
int ddnd_obstacle_check(const ddnd_control_params *p);
void ddnd_obstacle_levels(const ddnd_control_params *p, int32_t core, int32_t n_cores,
                          int32_t *depth_q16);
void ddnd_obstacle_part(const void *disp, const ddnd_control_params *p, const int32_t *depth_q16,
                        int32_t core, int32_t n_cores, int64_t *sums);
void ddnd_obstacle_reduce(const int64_t *sums, int32_t n_cores, const ddnd_control_params *p,
                          int32_t *omap_q16);

/* Yaw rate phi_dot (rad/s, Q16) of the avoid behaviour from the obstacle map. */
int32_t ddnd_arbitrate(const int32_t *omap_q16, const ddnd_control_params *p);

/* The flying law (ddnd_deploy/control/law.py): arbitration, then the tie-break, commit, low-pass
 * and speed law that p->options enables. phi_dot (rad/s, Q16), speed factor of the cruise speed
 * (Q16 in [0, 2^16]), d_near (m, Q16); updates *s. With options 0, *phi_dot_q16 is
 * ddnd_arbitrate's result exactly and *speed_q16 is 2^16. */
void ddnd_control_command(const int32_t *omap_q16, const ddnd_control_params *p,
                          ddnd_control_state *s, int32_t *phi_dot_q16, int32_t *speed_q16,
                          int32_t *d_near_q16);

/* Obstacle map then the flying law with the caller's state; omap_q16, speed_q16 may be NULL.
 * Returns 0, or -1 for invalid parameters. */
int ddnd_control_run(const void *disp, const ddnd_control_params *p, ddnd_control_state *s,
                     int32_t *omap_q16, int32_t *phi_dot_q16, int32_t *speed_q16);

/* ddnd_control_run with one static state (the single control loop of the application);
 * omap_q16 and speed_q16 may be NULL. ddnd_control_reset zeroes that state. */
int ddnd_control_step(const void *disp, const ddnd_control_params *p, int32_t *omap_q16,
                      int32_t *phi_dot_q16, int32_t *speed_q16);
void ddnd_control_reset(void);

/* The flying law of ddnd_control_step on an obstacle map already pooled (ddnd_obstacle_reduce),
 * with the same static state. 0, or -1 for invalid parameters. */
int ddnd_control_step_map(const int32_t *omap_q16, const ddnd_control_params *p,
                          int32_t *phi_dot_q16, int32_t *speed_q16);

#endif /* DDND_CONTROL_H */
