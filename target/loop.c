/* The closed loop of msmctl.blocks.loop, one tick per sample.
 *
 * The arithmetic is closed_loop's (loop.py): measure -> controller_core (ff_step, then
 * measured_core: the filter F, the PI with anti-windup, the limiter) -> the divergence
 * check -> plant advance (through io->write). Each expression is the numba kernel's,
 * operand for operand (see hyst.c for why that gives the same bits). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "io.h"
#include "msm.h"

/* loop.py's DIVERGED_M: a displacement beyond this is taken as divergence */
#define DIVERGED_M 1e6

/* saturate() of pi.py */
static double saturate(double u, double lo, double hi)
{
    if (u > hi)
        return hi;
    if (u < lo)
        return lo;
    return u;
}

/* calloc that never asks for 0 bytes (whose result may be NULL) */
static void *alloc0(uint64_t n, size_t size)
{
    if (n > SIZE_MAX / size)
        return NULL;
    return calloc(n ? (size_t)n : 1u, size);
}

int msm_loop_init(struct msm_loop *L, const struct msm_params *p, const struct msm_bounds *b)
{
    memset(L, 0, sizeof *L);
    L->p = p;
    L->mpf = alloc0(p->n_mpf, sizeof(double));
    L->msf = alloc0(p->n_msf, sizeof(double));
    L->msi = alloc0(p->n_msi, sizeof(int64_t));
    L->tsf = alloc0(p->n_msf, sizeof(double));
    L->tsi = alloc0(p->n_msi, sizeof(int64_t));
    if (!L->mpf || !L->msf || !L->msi || !L->tsf || !L->tsi) {
        msm_loop_free(L);
        return -1;
    }
    /* Controller.kernel_args: Ts = 1.0 / fs; Feedforward.h = 1.0 / (fs * substeps) */
    L->Ts = 1.0 / p->fs;
    L->h = 1.0 / (p->fs * (double)p->substeps);
    L->rated_lo = b->rated_lo;
    L->rated_hi = b->rated_hi;
    msm_loop_reset(L);
    return 0;
}

void msm_loop_reset(struct msm_loop *L)
{
    const struct msm_params *p = L->p;
    L->fx0 = p->fx0;
    L->fx1 = p->fx1;
    L->integ = p->integ0;
    L->z = p->z0;
    L->yff = p->y0;
    if (p->n_mpf)
        memcpy(L->mpf, p->mpf, 8u * (size_t)p->n_mpf);
    if (p->n_msf)
        memcpy(L->msf, p->msf, 8u * (size_t)p->n_msf);
    if (p->n_msi)
        memcpy(L->msi, p->msi, 8u * (size_t)p->n_msi);
    L->model = (struct msm_hyst){p->mkind, L->mpf, p->n_mpf, p->mpi, p->n_mpi,
                                 L->msf, p->n_msf, L->msi, p->n_msi};
    L->scratch = (struct msm_hyst){p->mkind, L->mpf, p->n_mpf, p->mpi, p->n_mpi,
                                   L->tsf, p->n_msf, L->tsi, p->n_msi};
}

void msm_loop_free(struct msm_loop *L)
{
    free(L->mpf);
    free(L->msf);
    free(L->msi);
    free(L->tsf);
    free(L->tsi);
    L->mpf = L->msf = L->tsf = NULL;
    L->msi = L->tsi = NULL;
}

/* ff_step of feedforward.py: z <- sat(z + K h (r - y*)); y* <- H_m(z); with sub-steps on a
 * scratch copy of the model's state, then one step of the real state to the final z */
static double ff_step(struct msm_loop *L, double r, int *ok)
{
    const struct msm_params *p = L->p;
    double z = L->z;
    double y = L->yff;
    if (p->substeps == 1) {
        z = saturate(z + p->K * L->h * (r - y), p->u_lo, p->u_hi);
        y = msm_hyst_step(&L->model, z, ok);
    } else {
        if (p->n_msf)
            memcpy(L->tsf, L->msf, 8u * (size_t)p->n_msf);
        if (p->n_msi)
            memcpy(L->tsi, L->msi, 8u * (size_t)p->n_msi);
        for (uint64_t i = 0; i < p->substeps; i++) {
            z = saturate(z + p->K * L->h * (r - y), p->u_lo, p->u_hi);
            y = msm_hyst_step(&L->scratch, z, ok);
        }
        y = msm_hyst_step(&L->model, z, ok);
    }
    L->z = z;
    L->yff = y;
    return z;
}

/* F on the reading: y = d y_meas + c0 fx0 + c1 fx1 (lti2_out), then fx <- A fx + B y_meas
 * (lti2_next) */
static double filter_step(struct msm_loop *L, double y_meas)
{
    const double *f = L->p->f;
    double y = f[8] * y_meas + f[6] * L->fx0 + f[7] * L->fx1;
    double n0 = f[0] * L->fx0 + f[1] * L->fx1 + f[4] * y_meas;
    double n1 = f[2] * L->fx0 + f[3] * L->fx1 + f[5] * y_meas;
    L->fx0 = n0;
    L->fx1 = n1;
    return y;
}

/* the rated clamp after the set's limits: a no-op for a valid set, kept as the last guard */
static double rated_clamp(const struct msm_loop *L, double u, uint32_t *flags)
{
    if (u > L->rated_hi) {
        *flags |= MSM_FLAG_CLAMPED;
        return L->rated_hi;
    }
    if (u < L->rated_lo) {
        *flags |= MSM_FLAG_CLAMPED;
        return L->rated_lo;
    }
    return u;
}

/* the end of a tick that cannot complete: 0 A out, best effort (the run ends anyway) */
static int abort_tick(struct msm_io *io, int end)
{
    double h;
    (void)io->write(io, 0.0, &h);
    return end;
}

int msm_loop_tick(struct msm_loop *L, struct msm_io *io, uint64_t k, struct msm_record *rec)
{
    const struct msm_params *p = L->p;
    memset(rec, 0, sizeof *rec);
    rec->k = k;
    rec->x = rec->h = NAN;
    if (k >= p->n_samples) /* past the set's samples: nothing to command */
        return abort_tick(io, MSM_END_COMPLETED);
    double r = p->ref[k];
    rec->r = r;

    double y_meas, x;
    if (io->read(io, &y_meas, &x) != 0)
        return abort_tick(io, MSM_END_IO_FAULT);
    rec->x = x;
    rec->y_meas = y_meas;

    double u, y, u_ff = 0.0, u_fb = 0.0, y_model = 0.0;
    int ok = 1;
    if (p->mode == MSM_MODE_OPEN) {
        u = saturate(r, p->u_lo, p->u_hi);
        y = filter_step(L, y_meas);
    } else {
        /* controller_core */
        if (p->mode == MSM_MODE_FEEDFORWARD || p->mode == MSM_MODE_BOTH)
            u_ff = ff_step(L, r, &ok);
        /* measured_core */
        y = filter_step(L, y_meas);
        if (p->mode == MSM_MODE_FEEDBACK || p->mode == MSM_MODE_BOTH) {
            /* pi_core */
            double e = r - y;
            u_fb = p->kp * e + L->integ;
            double u_tot = u_ff + u_fb;
            if (!((u_tot > p->u_hi && e > 0.0) || (u_tot < p->u_lo && e < 0.0)))
                L->integ = L->integ + p->ki * L->Ts * e;
        }
        u = saturate(u_ff + u_fb, p->u_lo, p->u_hi);
        y_model = L->yff; /* ff_state[1], also when the mode has no feedforward */
    }
    if (!ok) /* a model index out of range: no current from it */
        u = NAN;
    uint32_t flags = 0;
    u = rated_clamp(L, u, &flags);
    rec->u = u;
    rec->u_ff = u_ff;
    rec->u_fb = u_fb;
    rec->y = y;
    rec->y_model = y_model;
    rec->flags = flags;

    /* closed_loop's divergence test on the true displacement where the I/O knows it; on
     * real I/O (x NaN) the reading stands in for it */
    int bad = isnan(x) ? !(isfinite(y_meas) && isfinite(u))
                       : !(isfinite(x) && fabs(x) < DIVERGED_M && isfinite(u));
    if (bad)
        return abort_tick(io, MSM_END_DIVERGED);

    double h;
    if (io->write(io, u, &h) != 0)
        return abort_tick(io, MSM_END_IO_FAULT);
    rec->h = h;
    return MSM_END_NONE;
}

int msm_loop_tick_current(struct msm_loop *L, struct msm_io *io, uint64_t k, double u,
                          struct msm_record *rec)
{
    const struct msm_params *p = L->p;
    memset(rec, 0, sizeof *rec);
    rec->k = k;
    rec->r = k < p->n_samples ? p->ref[k] : 0.0;
    rec->x = rec->h = NAN;
    double y_meas, x;
    if (io->read(io, &y_meas, &x) != 0)
        return abort_tick(io, MSM_END_IO_FAULT);
    rec->x = x;
    rec->y_meas = y_meas;
    rec->y = filter_step(L, y_meas); /* keeps F's state (and the log's y) continuous */
    uint32_t flags = MSM_FLAG_RAMP;
    if (!isfinite(u)) /* nothing sensible to command: the safe current */
        u = 0.0;
    u = saturate(u, p->u_lo, p->u_hi);
    u = rated_clamp(L, u, &flags);
    rec->u = u;
    rec->flags = flags;
    double h;
    if (io->write(io, u, &h) != 0)
        return abort_tick(io, MSM_END_IO_FAULT);
    rec->h = h;
    return MSM_END_NONE;
}
