/*
 * harness.c -- the closed-loop C harness: generated reference -> controller -> saturation ->
 * disturbance -> generated plant, at the scenario's dt, for every controller of a model.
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
 *   x(0) = x_r(0) + initial_error
 *   for k = 0 .. steps-1, t = k * dt:
 *     (x_r, dx_r) = <name>_reference(t)
 *     status      = controller(x, x_r, dx_r, u)        evaluated once per dt, held (zero-order hold)
 *     u_j         = min(max(u_j, -limit_j), limit_j)   saturation; the applied u is recorded
 *     w           = w[k]                               disturbance sample, held over the step
 *     record row k: t, x, x_r, u, status
 *     repeat substeps times: x = <name>_plant_step(x, u, w, p_plant, dt / substeps)
 *     (a non-finite x stops the run: the entry says "diverged" and its RMSEs are null)
 *   rmse_q[j]  = sqrt(mean over the recorded rows of (q_j - q_r,j)^2), likewise rmse_dq[j];
 *   max_abs_u[j] = max over the rows of |u_j| (applied, after saturation);
 *   domain_exits = number of rows whose status has the outside-the-domain bit;
 *   saturated_steps = rows where some |u_j| hit its limit; nonfinite_steps = rows with the
 *   non-finite-input bit.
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
 *   controllers NAME ...        any of ts_pdc pd computed_torque, in the order to run
 *
 * OUTDIR/report.json: {"name": ..., "controllers": [entry, ...]} with, per entry, the keys of
 * DESIGN.md (controller, dt, duration, steps, rmse_q, rmse_dq, max_abs_u, domain_exits, wall_s) and
 * saturated_steps, nonfinite_steps, diverged, diverged_at, repeats, wall_s_min.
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

static const struct {
    const char *name;
    controller_fn fn;
} CONTROLLERS[] = {
    {"ts_pdc", H_FN(_controller)},
    {"pd", H_FN(_pd_controller)},
    {"computed_torque", H_FN(_ct_controller)},
};
#define NCTRL ((int)(sizeof CONTROLLERS / sizeof CONTROLLERS[0]))

typedef struct {
    long steps;
    double dt;
    int substeps, repeats, csv;
    double limit[NU], e0[NX], p[NP];
    char wpath[LINE_MAX_LEN];
    int order[NCTRL], nctrl;
} config;

typedef struct {
    double sq_q[NU], sq_dq[NU], max_u[NU];
    long rows, exits, saturated, nonfinite;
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
    c->steps = -1; c->dt = -1; c->substeps = 1; c->repeats = 1; c->csv = 1;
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
        else if (!strcmp(key, "disturbance")) {
            char *tok = strtok(rest, "\r\n");
            bad = !tok;
            if (tok) { strncpy(c->wpath, tok, sizeof c->wpath - 1); }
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

static int read_disturbance(const config *c, double **w) {
    FILE *f = fopen(c->wpath, "rb");
    size_t count = (size_t)c->steps * NU, got;
    int extra;
    if (!f) return fail(2, "cannot open the disturbance samples", c->wpath);
    *w = malloc(count * sizeof **w);
    if (!*w) { fclose(f); return fail(3, "out of memory", NULL); }
    got = fread(*w, sizeof **w, count, f);
    extra = fgetc(f);
    fclose(f);
    if (got != count || extra != EOF) return fail(1, "the disturbance file does not hold steps x nu doubles", c->wpath);
    return 0;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* One closed-loop run; fills traj (steps x NCOL) and the stats. */
static void run_loop(controller_fn ctrl, const config *c, const double *W, double *traj, stats *s) {
    double x[NX], xr[NX], dxr[NX], u[NU], xn[NX];
    const double h = c->dt / c->substeps;
    long k;
    int i, j;
    memset(s, 0, sizeof *s);
    H_FN(_reference)(0.0, xr, dxr);
    for (i = 0; i < NX; ++i) x[i] = xr[i] + c->e0[i];
    for (k = 0; k < c->steps; ++k) {
        const double t = (double)k * c->dt;
        const double *w = W + (size_t)k * NU;
        double *row = traj + (size_t)k * NCOL;
        int status, sat = 0;
        H_FN(_reference)(t, xr, dxr);
        status = ctrl(x, xr, dxr, u);
        for (j = 0; j < NU; ++j) {
            if (u[j] > c->limit[j]) { u[j] = c->limit[j]; sat = 1; }
            else if (u[j] < -c->limit[j]) { u[j] = -c->limit[j]; sat = 1; }
        }
        row[0] = t;
        memcpy(row + 1, x, sizeof x);
        memcpy(row + 1 + NX, xr, sizeof xr);
        memcpy(row + 1 + 2 * NX, u, sizeof u);
        row[NCOL - 1] = (double)status;
        s->rows = k + 1;
        if (status & HARNESS_STATUS_OUTSIDE) s->exits++;
        if (status & HARNESS_STATUS_NONFINITE) s->nonfinite++;
        s->saturated += sat;
        for (j = 0; j < NU; ++j) {
            const double eq = x[j] - xr[j], edq = x[NU + j] - xr[NU + j], au = fabs(u[j]);
            s->sq_q[j] += eq * eq;
            s->sq_dq[j] += edq * edq;
            if (au > s->max_u[j] || isnan(au)) s->max_u[j] = au;
        }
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

static void json_entry(FILE *f, const char *name, const config *c, const stats *s) {
    double rq[NU], rdq[NU];
    int j;
    for (j = 0; j < NU; ++j) {
        rq[j] = s->diverged ? NAN : sqrt(s->sq_q[j] / (double)s->rows);
        rdq[j] = s->diverged ? NAN : sqrt(s->sq_dq[j] / (double)s->rows);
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
    json_vec(f, s->max_u, NU);
    fprintf(f, ", \"domain_exits\": %ld, \"wall_s\": ", s->exits);
    json_num(f, s->wall_s);
    fprintf(f, ",\n   \"saturated_steps\": %ld, \"nonfinite_steps\": %ld, \"diverged\": %s, \"diverged_at\": ",
            s->saturated, s->nonfinite, s->diverged ? "true" : "false");
    if (s->diverged) json_num(f, s->diverged_at);
    else fputs("null", f);
    fprintf(f, ", \"repeats\": %d, \"wall_s_min\": ", c->repeats);
    json_num(f, s->wall_s_min);
    fputs("}", f);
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
    double *W = NULL, *traj = NULL, *walls = NULL;
    char path[LINE_MAX_LEN + 64];
    FILE *rep;
    int rc, ic, r;
    if (argc != 3) {
        fprintf(stderr, "usage: %s CONFIG OUTDIR   (model %s; see the comment at the top of harness.c)\n",
                argv[0], H_STR(HARNESS_MODEL));
        return 1;
    }
    if ((rc = read_config(argv[1], &c)) != 0) return rc;
    if ((rc = read_disturbance(&c, &W)) != 0) { free(W); return rc; }
    traj = malloc((size_t)c.steps * NCOL * sizeof *traj);
    walls = malloc((size_t)c.repeats * sizeof *walls);
    if (!traj || !walls) { free(W); free(traj); free(walls); return fail(3, "out of memory", NULL); }
    snprintf(path, sizeof path, "%s/report.json", argv[2]);
    rep = fopen(path, "w");
    if (!rep) { free(W); free(traj); free(walls); return fail(2, "cannot write", path); }
    fprintf(rep, "{\"name\": \"%s\",\n \"controllers\": [\n", H_STR(HARNESS_MODEL));
    for (ic = 0; ic < c.nctrl; ++ic) {
        const int which = c.order[ic];
        stats s;
        for (r = 0; r < c.repeats; ++r) {
            const double t0 = now_s();
            run_loop(CONTROLLERS[which].fn, &c, W, traj, &s);
            walls[r] = now_s() - t0;
        }
        qsort(walls, (size_t)c.repeats, sizeof *walls, cmp_double);
        s.wall_s = c.repeats % 2 ? walls[c.repeats / 2] : 0.5 * (walls[c.repeats / 2 - 1] + walls[c.repeats / 2]);
        s.wall_s_min = walls[0];
        if (ic) fputs(",\n", rep);
        json_entry(rep, CONTROLLERS[which].name, &c, &s);
        if (c.csv && (rc = write_csv(argv[2], CONTROLLERS[which].name, traj, s.rows)) != 0) {
            fclose(rep); free(W); free(traj); free(walls);
            return rc;
        }
    }
    fputs("\n ]}\n", rep);
    rc = fclose(rep) != 0 ? fail(2, "cannot write", path) : 0;
    free(W);
    free(traj);
    free(walls);
    return rc;
}
