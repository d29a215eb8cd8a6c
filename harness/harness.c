/*
 * harness.c -- the closed-loop C harness: generated reference -> measurement chain -> controller ->
 * saturation -> computation delay -> disturbance -> generated plant, at the scenario's dt, for every
 * controller of a model.
 *
 * One source serves every model: the model's name enters through two macros and the generated folder
 * through the include path,
 *
 *   gcc -std=c99 -O2 -Wall -Wextra -Werror -DHARNESS_MODEL=two_link -DHARNESS_MODEL_UC=TWO_LINK \
 *       -Igenerated/two_link harness/harness.c <every .c file of generated/two_link> -lm -o harness
 *
 * (harness/build.py does exactly this, into build/<name>/harness), and the scenario enters at run
 * time through a small text file:
 *
 *   harness CONFIG OUTDIR
 *
 * Loop semantics (the same in harness/simulate.py, the Python reference simulation)
 * ---------------------------------------------------------------------------------
 *   every reference below is <name>_reference(t) with reference_offset added to its angles q_r
 *   (dq_r, ddq_r unchanged): the same task at another placement of the arm
 *   x(0) = x_r(0) + initial_error;  z = 0;  u_pending = 0 (no command before the first one), or with
 *   first_command = 1 the command at the reference itself, saturated: controller(x_r(0), x_r(0),
 *   dx_r(0), 0, u_pending) (split form: x_fb = x_ff = x_r(0)), the feedforward of the start (a drive
 *   that already holds the arm)
 *   for k = 0 .. steps-1, t = k * dt:
 *     (x_r, dx_r) = the reference at t                  recorded, and the RMSE's reference
 *     measurement y = [q_m; v_m] of the true x (see harness/scenario.py, class Sensing):
 *       q_m = floor(q / D + 1/2) * D  (D = encoder_step; q when D = 0)  + noise[k, 0..n-1]
 *       v   = dq (exact) or (q_m - q_m,prev) / dt (difference; 0 at k = 0)
 *       v_f = a * v_f + (1 - a) * v  (a = velocity_filter_pole; v_f = v at k = 0)
 *       v_m = v_f + noise[k, n..2n-1]
 *     ts_pdc only, the design's own low-pass (velocity_lowpass_pole b > 0; the baselines do not have it):
 *       w = v_m at k = 0, else <name>_velocity_lowpass(b, w, y): w = b w + (1 - b) v_m;  v_m = w
 *     (x_c, dx_c) = the reference at t + dt if delay_steps = 1 and reference_ahead = 1, else (x_r, dx_r)
 *     status      = controller(y, x_c, dx_c, z, c)      evaluated once per dt; ts_pdc is
 *                                                       <name>_integral_controller, pid and ct_pid use
 *                                                       z, pd and computed_torque ignore it
 *       reference_ahead = 2 (split) instead: x_fb = x_r, (x_ff, dx_ff) = the reference at t + dt if
 *       delay_steps = 1, else (x_r, dx_r), and
 *     status      = split_controller(y, x_fb, x_ff, dx_ff, z, c)   the controller's split form
 *                                                       <name>_split_<fn> (ts_pdc:
 *                                                       <name>_split_integral_controller): feedforward
 *                                                       at (x_ff, dx_ff), feedback at y - x_fb; x_c below
 *                                                       is then x_fb
 *     <name>_integrate(y, x_c, c, limit, dt, z)         z_j += dt (q_m,j - q_c,j) if |c_j| < limit_j
 *                                                       (the command before saturation), else held
 *     c_j         = min(max(c_j, -limit_j), limit_j)    saturation
 *     u           = c (delay_steps = 0), or u_pending then u_pending = c (delay_steps = 1)
 *     w           = w[k]                                disturbance sample, held over the step
 *     record row k: t, x, x_r, u (applied), status (of the command computed at k)
 *     repeat substeps times: x = <name>_plant_step(x, u, w, p_plant, dt / substeps)   (u, w held)
 *     (a non-finite x stops the run: the entry says "diverged" and its RMSEs are null)
 *   rmse_q[j]  = sqrt(mean over the recorded rows of (q_j - q_r,j)^2) of the TRUE state, likewise
 *   rmse_dq[j]; max_abs_u[j] = max over the rows of |u_j| (applied, after saturation);
 *   rms_torque_rate[j] = sqrt(mean over rows k >= 1 of ((u_j,k - u_j,k-1) / dt)^2), N m/s;
 *   domain_exits = number of rows whose status has the outside-the-domain bit;
 *   saturated_steps = rows where some applied |u_j| is at its limit; nonfinite_steps = rows with the
 *   non-finite-input bit; after_settle = the same metrics over the rows k >= settle_row.
 *   wall_s = wall time of the loop alone (clock_gettime, CLOCK_MONOTONIC; recording into memory
 *   included, file output excluded), the median over `repeats` runs.
 *
 * The disturbance samples are computed once, in Python (harness/scenario.py), and read here from a
 * binary file, so that C and the Python simulation use bit-identical values (noise included).
 *
 * CONFIG: one "key values..." per line, '#' starts a comment line; numbers in any strtod syntax
 * (harness/run.py writes C99 hexadecimal floats, exact):
 *   nx NX  nu NU  np NP         sizes, checked against the compiled model (a stale binary fails)
 *   steps N                     number of controller steps
 *   dt DT                       s
 *   substeps S                  plant RK4 steps per dt
 *   repeats R                   timing repeats (the trajectory is the same every time)
 *   csv 0|1                     write OUTDIR/trajectory_<controller>.csv
 *   torque_limit L1 .. L_NU     N m (inf = no saturation)
 *   initial_error E1 .. E_NX    rad, rad/s
 *   params P1 .. P_NP           the plant's parameter vector (layout of <name>.h)
 *   disturbance PATH            N*NU doubles, row-major (step, joint), native byte order
 *   controllers NAME ...        any of ts_pdc pd computed_torque pid ct_pid, in the order to run
 *   reference_offset Q1 .. Q_NU rad added to the reference angles q_r (default 0)
 *   optional, the measurement chain (defaults: exact state, no delay):
 *   encoder_step D              rad per count (0 = exact angles)
 *   velocity_difference 0|1     velocity from the measured angles instead of the true dq
 *   velocity_filter_pole A      discrete pole of the first-order velocity filter, in [0, 1)
 *   velocity_lowpass_pole B     discrete pole of the designed controller's own low-pass after it (ts_pdc
 *                               only), in [0, 1) (0 = none)
 *   delay_steps 0|1             periods between the measurement and the application of a command
 *   reference_ahead 0|1|2       with a delay, give the controller the reference at t + dt: 0 = none
 *                               (the sample's reference for everything), 1 = for everything, 2 = split:
 *                               for the feedforward only (x_ff, dx_ff), the sample's for the feedback
 *                               and the integral (x_fb), through the split forms <name>_split_*
 *   meas_noise PATH             N*NX doubles added to the measurement, row-major (step, state)
 *   settle_row K                first row counted in after_settle (default 0)
 *   first_command 0|1           with a delay, what acts in the first period: 0 nothing, 1 the command
 *                               at the reference (the start's feedforward); default 0
 *   pd_delta DKP1.. DKD1..      run the PD baseline with gains Kp + DKP, Kd + DKD instead of the compiled
 *                               ones: u = pd(y, x_c, dx_c) - DKP (q_m - q_c) - DKD (v_m - dq_c) (exact: the
 *                               PD is affine in its gains). With reference_ahead 2 every *_delta is a
 *                               feedback change, taken at x_c = x_fb and added to dx_ff (computed torque)
 *   ct_delta DKP1.. DKD1..      likewise for computed torque, through its reference acceleration:
 *                               ct(y, x_c, dx_c + [0; DKD (dq_c - v_m) + DKP (q_c - q_m)])
 *   pid_delta DKP1.. DKD1.. DKI1..   the PID baseline with Kp + DKP, Kd + DKD, Ki + DKI:
 *                               u = pid(y, x_c, dx_c, z) - DKP (q_m - q_c) - DKD (v_m - dq_c) - DKI z
 *                               (exact: the PID is affine in its gains)
 *   ctpid_delta DKP1.. DKD1.. DKI1.. likewise for computed torque with integral action:
 *                               ctpid(y, x_c, dx_c + [0; DKD (dq_c - v_m) + DKP (q_c - q_m) - DKI z], z)
 *
 * OUTDIR/report.json: {"name": ..., "controllers": [entry, ...]} with, per entry, the keys of
 * docs/design.md section 14 (controller, dt, duration, steps, rmse_q, rmse_dq, max_abs_u, domain_exits, wall_s) and
 * saturated_steps, nonfinite_steps, diverged, diverged_at, repeats, wall_s_min, rms_torque_rate and
 * after_settle {settle_time, rows, rmse_q, rmse_dq, max_abs_u, saturated_steps, rms_torque_rate, max_abs_e_q
 * (rad per joint: the largest |q_j - q_r,j| of those rows)}.
 * OUTDIR/trajectory_<controller>.csv: header t,q1..,dq1..,q1_r..,dq1_r..,u1..,status; one row per
 * step, numbers printed with 17 significant digits (they read back as the same doubles).
 *
 * Exit status: 0 success, 1 bad usage or configuration, 2 I/O error, 3 out of memory.
 */
#define _POSIX_C_SOURCE 199309L

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if !defined(HARNESS_MODEL) || !defined(HARNESS_MODEL_UC)
#error "compile with -DHARNESS_MODEL=<name> -DHARNESS_MODEL_UC=<NAME> -Igenerated/<name>"
#endif

#define H_STR_(s) #s
#define H_STR(s) H_STR_(s)
#define H_CAT_(a, b) a##b
#define H_CAT(a, b) H_CAT_(a, b)
#define H_FN(suffix) H_CAT(HARNESS_MODEL, suffix)
#define H_UC(suffix) H_CAT(HARNESS_MODEL_UC, suffix)

#include H_STR(HARNESS_MODEL.h)

#define NX H_UC(_NX)
#define NU (NX / 2) /* n joints, 2n states */
#define NP H_UC(_NP)
#ifndef HARNESS_STATUS_OUTSIDE
#define HARNESS_STATUS_OUTSIDE H_UC(_STATUS_OUTSIDE)
#endif
#ifndef HARNESS_STATUS_NONFINITE
#define HARNESS_STATUS_NONFINITE H_UC(_STATUS_NONFINITE)
#endif

#define NCOL (1 + 2 * NX + NU + 1) /* t, x, x_r, u, status */
#define LINE_MAX_LEN 8192

typedef int (*controller_fn)(const double *x, const double *xr, const double *dxr, double *u);
typedef int (*integral_fn)(const double *x, const double *xr, const double *dxr, const double *z, double *u);
/* the split forms: (x, x_fb, x_ff, dx_ff[, z], u) */
typedef int (*split_fn)(const double *x, const double *xfb, const double *xff, const double *dxff, double *u);
typedef int (*split_integral_fn)(const double *x, const double *xfb, const double *xff, const double *dxff,
                                 const double *z, double *u);

enum { CTRL_TS_PDC, CTRL_PD, CTRL_CT, CTRL_PID, CTRL_CTPID }; /* the order of CONTROLLERS */
static const struct {
    const char *name;
    controller_fn fn;        /* a controller without integral state, or NULL */
    integral_fn fnz;         /* one with it (z), or NULL */
    split_fn split;          /* the split form of fn (reference_ahead 2), or NULL */
    split_integral_fn splitz; /* the split form of fnz, or NULL */
} CONTROLLERS[] = {
    {"ts_pdc", NULL, H_FN(_integral_controller), NULL, H_FN(_split_integral_controller)},
    {"pd", H_FN(_pd_controller), NULL, H_FN(_split_pd_controller), NULL},
    {"computed_torque", H_FN(_ct_controller), NULL, H_FN(_split_ct_controller), NULL},
    {"pid", NULL, H_FN(_pid_controller), NULL, H_FN(_split_pid_controller)},
    {"ct_pid", NULL, H_FN(_ctpid_controller), NULL, H_FN(_split_ctpid_controller)},
};
#define NCTRL ((int)(sizeof CONTROLLERS / sizeof CONTROLLERS[0]))

typedef struct {
    long steps, settle_row;
    double dt, enc_step, filt_a, lowpass_b;
    int substeps, repeats, csv, vel_diff, delay, ref_ahead, first_cmd;
    double limit[NU], e0[NX], p[NP], pd_delta[NX], ct_delta[NX]; /* [dKp; dKd] per joint */
    double pid_delta[3 * NU], ctpid_delta[3 * NU];               /* [dKp; dKd; dKi] per joint */
    double q_offset[NU];                                         /* reference_offset, rad */
    char wpath[LINE_MAX_LEN], npath[LINE_MAX_LEN];
    int order[NCTRL], nctrl;
} config;

/* Sums over one set of rows (the whole run, or the rows after settling). */
typedef struct {
    double sq_q[NU], sq_dq[NU], max_u[NU], sq_du[NU], max_eq[NU];
    long rows, rate_rows, saturated;
} sums;

typedef struct {
    sums all, settled;
    long rows, exits, nonfinite;
    int diverged;
    double diverged_at, wall_s, wall_s_min;
} stats;

static int fail(int code, const char *what, const char *detail) {
    fprintf(stderr, "harness: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    return code;
}

static int parse_doubles(char *rest, double *out, int count) {
    int i;
    for (i = 0; i < count; ++i) {
        char *tok = strtok(i == 0 ? rest : NULL, " \t\r\n");
        char *end;
        if (!tok) return -1;
        out[i] = strtod(tok, &end);
        if (*end != '\0') return -1;
    }
    return strtok(NULL, " \t\r\n") ? -1 : 0;
}

static int parse_long(char *rest, long *out) {
    double v;
    if (parse_doubles(rest, &v, 1) != 0 || v != floor(v) || v < 0 || v > 1e12) return -1;
    *out = (long)v;
    return 0;
}

static int read_config(const char *path, config *c) {
    char line[LINE_MAX_LEN];
    FILE *f = fopen(path, "r");
    long nx = -1, nu = -1, np = -1, v;
    int seen_limit = 0, seen_e0 = 0, seen_p = 0;
    if (!f) return fail(2, "cannot open the configuration", path);
    memset(c, 0, sizeof *c);
    c->steps = -1; c->dt = -1; c->substeps = 1; c->repeats = 1; c->csv = 1;  /* the chain: 0 = ideal */
    while (fgets(line, sizeof line, f)) {
        char *key = strtok(line, " \t\r\n"), *rest = strtok(NULL, "");
        int bad = 0;
        if (!key || key[0] == '#') continue;
        if (!rest) rest = line + strlen(line); /* empty: every parse below fails */
        if (!strcmp(key, "nx")) bad = parse_long(rest, &nx);
        else if (!strcmp(key, "nu")) bad = parse_long(rest, &nu);
        else if (!strcmp(key, "np")) bad = parse_long(rest, &np);
        else if (!strcmp(key, "steps")) bad = parse_long(rest, &c->steps) || c->steps < 1;
        else if (!strcmp(key, "dt")) bad = parse_doubles(rest, &c->dt, 1) || !(c->dt > 0);
        else if (!strcmp(key, "substeps")) { bad = parse_long(rest, &v) || v < 1 || v > 1000; c->substeps = (int)v; }
        else if (!strcmp(key, "repeats")) { bad = parse_long(rest, &v) || v < 1 || v > 10000; c->repeats = (int)v; }
        else if (!strcmp(key, "csv")) { bad = parse_long(rest, &v) || v > 1; c->csv = (int)v; }
        else if (!strcmp(key, "torque_limit")) { bad = parse_doubles(rest, c->limit, NU); seen_limit = 1; }
        else if (!strcmp(key, "initial_error")) { bad = parse_doubles(rest, c->e0, NX); seen_e0 = 1; }
        else if (!strcmp(key, "params")) { bad = parse_doubles(rest, c->p, NP); seen_p = 1; }
        else if (!strcmp(key, "encoder_step")) bad = parse_doubles(rest, &c->enc_step, 1) || !(c->enc_step >= 0);
        else if (!strcmp(key, "velocity_difference")) { bad = parse_long(rest, &v) || v > 1; c->vel_diff = (int)v; }
        else if (!strcmp(key, "velocity_filter_pole"))
            bad = parse_doubles(rest, &c->filt_a, 1) || !(c->filt_a >= 0 && c->filt_a < 1);
        else if (!strcmp(key, "velocity_lowpass_pole"))
            bad = parse_doubles(rest, &c->lowpass_b, 1) || !(c->lowpass_b >= 0 && c->lowpass_b < 1);
        else if (!strcmp(key, "delay_steps")) { bad = parse_long(rest, &v) || v > 1; c->delay = (int)v; }
        else if (!strcmp(key, "reference_ahead")) { bad = parse_long(rest, &v) || v > 2; c->ref_ahead = (int)v; }
        else if (!strcmp(key, "first_command")) { bad = parse_long(rest, &v) || v > 1; c->first_cmd = (int)v; }
        else if (!strcmp(key, "settle_row")) bad = parse_long(rest, &c->settle_row);
        else if (!strcmp(key, "pd_delta")) bad = parse_doubles(rest, c->pd_delta, NX);
        else if (!strcmp(key, "ct_delta")) bad = parse_doubles(rest, c->ct_delta, NX);
        else if (!strcmp(key, "pid_delta")) bad = parse_doubles(rest, c->pid_delta, 3 * NU);
        else if (!strcmp(key, "ctpid_delta")) bad = parse_doubles(rest, c->ctpid_delta, 3 * NU);
        else if (!strcmp(key, "reference_offset")) {
            int j;
            bad = parse_doubles(rest, c->q_offset, NU);
            for (j = 0; j < NU && !bad; ++j) bad = !isfinite(c->q_offset[j]);
        }
        else if (!strcmp(key, "disturbance") || !strcmp(key, "meas_noise")) {
            char *tok = strtok(rest, "\r\n");
            bad = !tok;
            if (tok) strncpy(key[0] == 'd' ? c->wpath : c->npath, tok, LINE_MAX_LEN - 1);
        } else if (!strcmp(key, "controllers")) {
            char *tok;
            for (tok = strtok(rest, " \t\r\n"); tok && !bad; tok = strtok(NULL, " \t\r\n")) {
                int i, found = -1;
                for (i = 0; i < NCTRL; ++i)
                    if (!strcmp(tok, CONTROLLERS[i].name)) found = i;
                if (found < 0 || c->nctrl >= NCTRL) bad = 1;
                else c->order[c->nctrl++] = found;
            }
        } else {
            fclose(f);
            return fail(1, "unknown configuration key", key);
        }
        if (bad) {
            fclose(f);
            return fail(1, "bad value for configuration key", key);
        }
    }
    fclose(f);
    if (nx != NX || nu != NU || np != NP)
        return fail(1, "the configuration's nx, nu, np differ from the compiled model (stale binary?)", path);
    if (c->steps < 1 || !(c->dt > 0) || !seen_limit || !seen_e0 || !seen_p || !c->wpath[0] || !c->nctrl)
        return fail(1, "configuration incomplete (steps dt torque_limit initial_error params disturbance controllers)", path);
    return 0;
}

/* Reads exactly steps x width doubles from path into a new array *out. */
static int read_samples(const char *path, long steps, int width, double **out) {
    FILE *f = fopen(path, "rb");
    size_t count = (size_t)steps * (size_t)width, got;
    int extra;
    if (!f) return fail(2, "cannot open the samples", path);
    *out = malloc(count * sizeof **out);
    if (!*out) { fclose(f); return fail(3, "out of memory", NULL); }
    got = fread(*out, sizeof **out, count, f);
    extra = fgetc(f);
    fclose(f);
    if (got != count || extra != EOF) return fail(1, "the file does not hold steps x width doubles", path);
    return 0;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Adds row k (true state x, reference xr, applied u, previous applied u) to the sums. */
static void add_row(sums *m, long k, const double *x, const double *xr, const double *u, const double *u_last,
                    double dt, int sat) {
    int j;
    m->rows++;
    m->saturated += sat;
    if (k > 0) m->rate_rows++;
    for (j = 0; j < NU; ++j) {
        const double eq = x[j] - xr[j], edq = x[NU + j] - xr[NU + j], au = fabs(u[j]);
        m->sq_q[j] += eq * eq;
        m->sq_dq[j] += edq * edq;
        if (au > m->max_u[j] || isnan(au)) m->max_u[j] = au;
        if (fabs(eq) > m->max_eq[j] || isnan(eq)) m->max_eq[j] = fabs(eq);
        if (k > 0) {
            const double du = (u[j] - u_last[j]) / dt;
            m->sq_du[j] += du * du;
        }
    }
}

/* The measurement chain: y from the true x at row k (st = [previous measured angles; filter state]).
 * The velocity by difference is the generated estimate, the one the loop certificate assumes. */
static void measure(const config *c, long k, const double *x, const double *noise, double *st, double *y) {
    double q[NU];
    int j;
    for (j = 0; j < NU; ++j) {
        q[j] = c->enc_step > 0 ? floor(x[j] / c->enc_step + 0.5) * c->enc_step : x[j];
        if (noise) q[j] += noise[j];
    }
    if (c->vel_diff) {
        if (k == 0) H_FN(_measure_init)(q, st);
        H_FN(_velocity_estimate)(q, c->filt_a, c->dt, st, y);
    } else {
        for (j = 0; j < NU; ++j) {
            const double v = x[NU + j];
            st[NU + j] = k > 0 ? c->filt_a * st[NU + j] + (1.0 - c->filt_a) * v : v;
            st[j] = y[j] = q[j];
            y[NU + j] = st[NU + j];
        }
    }
    if (noise)
        for (j = 0; j < NU; ++j) y[NU + j] += noise[NU + j];
}

/* The reference at t with the angle offset (reference_offset) added to q_r. */
static void reference(const config *c, double t, double *xr, double *dxr) {
    int j;
    H_FN(_reference)(t, xr, dxr);
    for (j = 0; j < NU; ++j) xr[j] += c->q_offset[j];
}

/* Controller `which` at (y, xc, dxc) and the integral state z, with the run-time gain change of a
 * baseline (see pd_delta). */
/* The run-time gain change of a baseline at joint j, d = [dKp; dKd; dKi] (pd_delta ... ctpid_delta; dKi only
 * with z): dKp (q_m - q_c) + dKd (v_m - dq_c) + dKi z. The PD and PID subtract it from the command, computed
 * torque with and without integral action from the reference acceleration it is given (exact: each is
 * affine in its gains). */
static double gain_change(const double *d, const double *y, const double *xc, const double *z, int j) {
    const double t = d[j] * (y[j] - xc[j]) + d[NU + j] * (y[NU + j] - xc[NU + j]);
    return z ? t + d[2 * NU + j] * z[j] : t;
}

/* Controller `which` at (y, xc, dxc) with the integral state z, with the run-time gain change of a baseline
 * (see pd_delta). With xff (reference_ahead 2) its split form: feedback at xc, feedforward at (xff, dxc);
 * xff = NULL: the plain form at (xc, dxc). */
static int command(int which, const config *c, const double *y, const double *xc, const double *xff,
                   const double *dxc, const double *z, double *cmd) {
    const int ct = which == CTRL_CT || which == CTRL_CTPID, pd = which == CTRL_PD || which == CTRL_PID;
    const double *d = which == CTRL_CT ? c->ct_delta : which == CTRL_CTPID ? c->ctpid_delta
                      : which == CTRL_PD ? c->pd_delta : c->pid_delta;
    const double *zd = which == CTRL_CTPID || which == CTRL_PID ? z : NULL; /* the baselines with an integral */
    double dxm[NX];
    int j, status;
    memcpy(dxm, dxc, sizeof dxm);
    if (ct)
        for (j = 0; j < NU; ++j) dxm[NU + j] -= gain_change(d, y, xc, zd, j);
    if (xff)
        status = CONTROLLERS[which].split ? CONTROLLERS[which].split(y, xc, xff, dxm, cmd)
                                          : CONTROLLERS[which].splitz(y, xc, xff, dxm, z, cmd);
    else
        status = CONTROLLERS[which].fn ? CONTROLLERS[which].fn(y, xc, dxm, cmd) : CONTROLLERS[which].fnz(y, xc, dxm, z, cmd);
    if (pd)
        for (j = 0; j < NU; ++j) cmd[j] -= gain_change(d, y, xc, zd, j);
    return status;
}

/* One closed-loop run; fills traj (steps x NCOL) and the stats. */
static void run_loop(int which, const config *c, const double *W, const double *N, double *traj, stats *s) {
    double x[NX], xr[NX], dxr[NX], xc[NX], dxc[NX], xff[NX], y[NX], cmd[NU], u[NU], pending[NU], u_last[NU], xn[NX];
    double st[NX], z[NU], lp[NU];
    const double h = c->dt / c->substeps;
    int pending_sat = 0;
    long k;
    int i, j;
    memset(s, 0, sizeof *s);
    memset(pending, 0, sizeof pending);
    memset(u_last, 0, sizeof u_last);
    memset(st, 0, sizeof st);
    memset(z, 0, sizeof z);
    memset(lp, 0, sizeof lp);
    reference(c, 0.0, xr, dxr);
    for (i = 0; i < NX; ++i) x[i] = xr[i] + c->e0[i];
    if (c->delay && c->first_cmd) { /* the command at the reference itself: the start's feedforward */
        (void)command(which, c, xr, xr, c->ref_ahead == 2 ? xr : NULL, dxr, z, pending);
        for (j = 0; j < NU; ++j) {
            if (pending[j] > c->limit[j]) { pending[j] = c->limit[j]; pending_sat = 1; }
            else if (pending[j] < -c->limit[j]) { pending[j] = -c->limit[j]; pending_sat = 1; }
        }
    }
    for (k = 0; k < c->steps; ++k) {
        const double t = (double)k * c->dt;
        const double *w = W + (size_t)k * NU;
        double *row = traj + (size_t)k * NCOL;
        int status, sat = 0;
        reference(c, t, xr, dxr);
        measure(c, k, x, N ? N + (size_t)k * NX : NULL, st, y);
        if (which == CTRL_TS_PDC && c->lowpass_b > 0) { /* the design's own low-pass, from the first estimate */
            if (k == 0) memcpy(lp, y + NU, sizeof lp);
            else H_FN(_velocity_lowpass)(c->lowpass_b, lp, y);
        }
        if (c->ref_ahead == 2) { /* split: xc = x_fb, the sample's; (xff, dxc) = (x_ff, dx_ff) */
            memcpy(xc, xr, sizeof xc);
            if (c->delay) reference(c, t + c->dt, xff, dxc);
            else { memcpy(xff, xr, sizeof xff); memcpy(dxc, dxr, sizeof dxc); }
        } else if (c->delay && c->ref_ahead) reference(c, t + c->dt, xc, dxc);
        else { memcpy(xc, xr, sizeof xc); memcpy(dxc, dxr, sizeof dxc); }
        status = command(which, c, y, xc, c->ref_ahead == 2 ? xff : NULL, dxc, z, cmd);
        H_FN(_integrate)(y, xc, cmd, c->limit, c->dt, z); /* before saturation: anti-windup */
        for (j = 0; j < NU; ++j) {
            if (cmd[j] > c->limit[j]) { cmd[j] = c->limit[j]; sat = 1; }
            else if (cmd[j] < -c->limit[j]) { cmd[j] = -c->limit[j]; sat = 1; }
        }
        if (c->delay) {
            const int applied_sat = pending_sat;
            memcpy(u, pending, sizeof u);
            memcpy(pending, cmd, sizeof pending);
            pending_sat = sat;
            sat = applied_sat;
        } else {
            memcpy(u, cmd, sizeof u);
        }
        row[0] = t;
        memcpy(row + 1, x, sizeof x);
        memcpy(row + 1 + NX, xr, sizeof xr);
        memcpy(row + 1 + 2 * NX, u, sizeof u);
        row[NCOL - 1] = (double)status;
        s->rows = k + 1;
        if (status & HARNESS_STATUS_OUTSIDE) s->exits++;
        if (status & HARNESS_STATUS_NONFINITE) s->nonfinite++;
        add_row(&s->all, k, x, xr, u, u_last, c->dt, sat);
        if (k >= c->settle_row) add_row(&s->settled, k, x, xr, u, u_last, c->dt, sat);
        memcpy(u_last, u, sizeof u_last);
        for (i = 0; i < c->substeps; ++i) {
            H_FN(_plant_step)(x, u, w, c->p, h, xn);
            memcpy(x, xn, sizeof x);
        }
        for (i = 0; i < NX; ++i)
            if (!isfinite(x[i])) break;
        if (i < NX) {
            s->diverged = 1;
            s->diverged_at = t + c->dt;
            break;
        }
    }
}

static int cmp_double(const void *a, const void *b) {
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void json_num(FILE *f, double v) {
    if (isfinite(v)) fprintf(f, "%.17g", v);
    else fputs("null", f);
}

static void json_vec(FILE *f, const double *v, int n) {
    int j;
    fputc('[', f);
    for (j = 0; j < n; ++j) {
        if (j) fputs(", ", f);
        json_num(f, v[j]);
    }
    fputc(']', f);
}

/* RMS of the error and of the torque rate over the rows of m (NaN = null: diverged or no rows). */
static void rms_of(const sums *m, int diverged, double *rq, double *rdq, double *rdu) {
    int j;
    for (j = 0; j < NU; ++j) {
        rq[j] = diverged || !m->rows ? NAN : sqrt(m->sq_q[j] / (double)m->rows);
        rdq[j] = diverged || !m->rows ? NAN : sqrt(m->sq_dq[j] / (double)m->rows);
        rdu[j] = diverged || !m->rate_rows ? NAN : sqrt(m->sq_du[j] / (double)m->rate_rows);
    }
}

static void json_entry(FILE *f, const char *name, const config *c, const stats *s) {
    double rq[NU], rdq[NU], rdu[NU], sq[NU], sdq[NU], sdu[NU], smax[NU], seq[NU];
    int j;
    rms_of(&s->all, s->diverged, rq, rdq, rdu);
    rms_of(&s->settled, s->diverged, sq, sdq, sdu);
    for (j = 0; j < NU; ++j) {
        smax[j] = s->settled.rows ? s->settled.max_u[j] : NAN;
        seq[j] = s->settled.rows && !s->diverged ? s->settled.max_eq[j] : NAN;
    }
    fprintf(f, "  {\"controller\": \"%s\", \"dt\": ", name);
    json_num(f, c->dt);
    fprintf(f, ", \"duration\": ");
    json_num(f, (double)c->steps * c->dt);
    fprintf(f, ", \"steps\": %ld,\n   \"rmse_q\": ", s->rows);
    json_vec(f, rq, NU);
    fprintf(f, ", \"rmse_dq\": ");
    json_vec(f, rdq, NU);
    fprintf(f, ",\n   \"max_abs_u\": ");
    json_vec(f, s->all.max_u, NU);
    fprintf(f, ", \"domain_exits\": %ld, \"wall_s\": ", s->exits);
    json_num(f, s->wall_s);
    fprintf(f, ",\n   \"saturated_steps\": %ld, \"nonfinite_steps\": %ld, \"diverged\": %s, \"diverged_at\": ",
            s->all.saturated, s->nonfinite, s->diverged ? "true" : "false");
    if (s->diverged) json_num(f, s->diverged_at);
    else fputs("null", f);
    fprintf(f, ", \"repeats\": %d, \"wall_s_min\": ", c->repeats);
    json_num(f, s->wall_s_min);
    fprintf(f, ",\n   \"rms_torque_rate\": ");
    json_vec(f, rdu, NU);
    fprintf(f, ",\n   \"after_settle\": {\"settle_time\": ");
    json_num(f, (double)c->settle_row * c->dt);
    fprintf(f, ", \"rows\": %ld, \"rmse_q\": ", s->settled.rows);
    json_vec(f, sq, NU);
    fprintf(f, ", \"rmse_dq\": ");
    json_vec(f, sdq, NU);
    fprintf(f, ", \"max_abs_u\": ");
    json_vec(f, smax, NU);
    fprintf(f, ", \"saturated_steps\": %ld, \"rms_torque_rate\": ", s->settled.saturated);
    json_vec(f, sdu, NU);
    fprintf(f, ", \"max_abs_e_q\": ");
    json_vec(f, seq, NU);
    fputs("}}", f);
}

static int write_csv(const char *dir, const char *name, const double *traj, long rows) {
    char path[LINE_MAX_LEN + 64];
    FILE *f;
    long k;
    int i, j;
    snprintf(path, sizeof path, "%s/trajectory_%s.csv", dir, name);
    f = fopen(path, "w");
    if (!f) return fail(2, "cannot write", path);
    fputs("t", f);
    for (j = 0; j < NU; ++j) fprintf(f, ",q%d", j + 1);
    for (j = 0; j < NU; ++j) fprintf(f, ",dq%d", j + 1);
    for (j = 0; j < NU; ++j) fprintf(f, ",q%d_r", j + 1);
    for (j = 0; j < NU; ++j) fprintf(f, ",dq%d_r", j + 1);
    for (j = 0; j < NU; ++j) fprintf(f, ",u%d", j + 1);
    fputs(",status\n", f);
    for (k = 0; k < rows; ++k) {
        const double *row = traj + (size_t)k * NCOL;
        for (i = 0; i < NCOL - 1; ++i) fprintf(f, i ? ",%.17g" : "%.17g", row[i]);
        fprintf(f, ",%d\n", (int)row[NCOL - 1]);
    }
    if (fclose(f) != 0) return fail(2, "cannot write", path);
    return 0;
}

int main(int argc, char **argv) {
    config c;
    double *W = NULL, *N = NULL, *traj = NULL, *walls = NULL;
    char path[LINE_MAX_LEN + 64];
    FILE *rep;
    int rc, ic, r;
    if (argc != 3) {
        fprintf(stderr, "usage: %s CONFIG OUTDIR   (model %s; see the comment at the top of harness.c)\n",
                argv[0], H_STR(HARNESS_MODEL));
        return 1;
    }
    if ((rc = read_config(argv[1], &c)) != 0) return rc;
    if ((rc = read_samples(c.wpath, c.steps, NU, &W)) != 0) { free(W); return rc; }
    if (c.npath[0] && (rc = read_samples(c.npath, c.steps, NX, &N)) != 0) { free(W); free(N); return rc; }
    traj = malloc((size_t)c.steps * NCOL * sizeof *traj);
    walls = malloc((size_t)c.repeats * sizeof *walls);
    if (!traj || !walls) { free(W); free(N); free(traj); free(walls); return fail(3, "out of memory", NULL); }
    snprintf(path, sizeof path, "%s/report.json", argv[2]);
    rep = fopen(path, "w");
    if (!rep) { free(W); free(N); free(traj); free(walls); return fail(2, "cannot write", path); }
    fprintf(rep, "{\"name\": \"%s\",\n \"controllers\": [\n", H_STR(HARNESS_MODEL));
    for (ic = 0; ic < c.nctrl; ++ic) {
        const int which = c.order[ic];
        stats s;
        for (r = 0; r < c.repeats; ++r) {
            const double t0 = now_s();
            run_loop(which, &c, W, N, traj, &s);
            walls[r] = now_s() - t0;
        }
        qsort(walls, (size_t)c.repeats, sizeof *walls, cmp_double);
        s.wall_s = c.repeats % 2 ? walls[c.repeats / 2] : 0.5 * (walls[c.repeats / 2 - 1] + walls[c.repeats / 2]);
        s.wall_s_min = walls[0];
        if (ic) fputs(",\n", rep);
        json_entry(rep, CONTROLLERS[which].name, &c, &s);
        if (c.csv && (rc = write_csv(argv[2], CONTROLLERS[which].name, traj, s.rows)) != 0) {
            fclose(rep); free(W); free(N); free(traj); free(walls);
            return rc;
        }
    }
    fputs("\n ]}\n", rep);
    rc = fclose(rep) != 0 ? fail(2, "cannot write", path) : 0;
    free(W);
    free(N);
    free(traj);
    free(walls);
    return rc;
}
