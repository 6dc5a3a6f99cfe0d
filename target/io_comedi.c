/* msmtarget: the comedi I/O backend (io.h). Built only with MSM_HAVE_COMEDI.
 *
 * One analog input (the laser: volts -> m via m_per_v and m_offset) and one analog output
 * (the amplifier: A -> volts via a_per_v, clamped to the output range). The count <-> volt
 * conversion is linear over the channel's range (what comedi_to_phys/comedi_from_phys do
 * for a linear range, without their NaN-on-rail convention: a railed input is a reading at
 * the rail, and the loop's divergence checks see it). */
#include "io.h"

#ifdef MSM_HAVE_COMEDI

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <comedilib.h>

struct cctx {
    comedi_t *dev;
    struct msm_comedi_conf c;
    double ai_min, ai_max, ao_min, ao_max;
    lsampl_t ai_maxdata, ao_maxdata;
};

/* counts -> volts over [lo, hi] */
static double to_volts(lsampl_t d, lsampl_t maxdata, double lo, double hi)
{
    return lo + (hi - lo) * ((double)d / (double)maxdata);
}

/* volts -> counts, clamped to the range (so a too-large current is the rail, never a wrap) */
static lsampl_t from_volts(double v, lsampl_t maxdata, double lo, double hi)
{
    if (!(v > lo)) /* also NaN: the low rail (the caller never passes NaN; 0 A is checked) */
        return 0;
    if (v >= hi)
        return maxdata;
    double c = (v - lo) / (hi - lo) * (double)maxdata;
    double r = floor(c + 0.5);
    if (r > (double)maxdata)
        r = (double)maxdata;
    return (lsampl_t)r;
}

static int cwrite_volts(struct cctx *x, double v)
{
    lsampl_t d = from_volts(v, x->ao_maxdata, x->ao_min, x->ao_max);
    return comedi_data_write(x->dev, x->c.ao_subdev, x->c.ao_chan, x->c.ao_range, AREF_GROUND,
                             d) < 0 ? -1 : 0;
}

static int c_write(struct msm_io *io, double u, double *h_true)
{
    struct cctx *x = io->ctx;
    *h_true = NAN;
    if (!isfinite(u))
        u = 0.0;
    return cwrite_volts(x, u / x->c.a_per_v);
}

static int c_read(struct msm_io *io, double *y_meas, double *x_true)
{
    struct cctx *x = io->ctx;
    lsampl_t d = 0;
    *x_true = NAN;
    if (comedi_data_read(x->dev, x->c.ai_subdev, x->c.ai_chan, x->c.ai_range, AREF_GROUND, &d) < 0) {
        *y_meas = NAN;
        return -1;
    }
    *y_meas = x->c.m_offset + x->c.m_per_v * to_volts(d, x->ai_maxdata, x->ai_min, x->ai_max);
    return 0;
}

static int c_open(struct msm_io *io, const struct msm_params *p)
{
    (void)p; /* real I/O runs any rate the loop can keep */
    double h;
    return c_write(io, 0.0, &h) == 0 ? MSM_OK : MSM_R_PLANT;
}

static void c_close(struct msm_io *io)
{
    double h;
    (void)c_write(io, 0.0, &h);
}

static void c_destroy(struct msm_io *io)
{
    struct cctx *x = io->ctx;
    if (!x)
        return;
    c_close(io);
    comedi_close(x->dev);
    free(x);
    io->ctx = NULL;
}

int msm_io_comedi_create(struct msm_io *io, const struct msm_comedi_conf *c, char *err,
                         size_t errlen)
{
    memset(io, 0, sizeof *io);
    if (!(c->a_per_v > 0) || !isfinite(c->a_per_v) || !isfinite(c->m_per_v) ||
        c->m_per_v == 0 || !isfinite(c->m_offset)) {
        snprintf(err, errlen, "comedi: a_per_v (> 0), m_per_v (nonzero) and m_offset must be "
                              "set in the config");
        return -1;
    }
    struct cctx *x = calloc(1, sizeof *x);
    if (!x) {
        snprintf(err, errlen, "comedi: no memory");
        return -1;
    }
    x->c = *c;
    x->dev = comedi_open(c->device);
    if (!x->dev) {
        snprintf(err, errlen, "comedi: cannot open %s: %s", c->device,
                 comedi_strerror(comedi_errno()));
        free(x);
        return -1;
    }
    comedi_range *ai = comedi_get_range(x->dev, c->ai_subdev, c->ai_chan, c->ai_range);
    comedi_range *ao = comedi_get_range(x->dev, c->ao_subdev, c->ao_chan, c->ao_range);
    x->ai_maxdata = comedi_get_maxdata(x->dev, c->ai_subdev, c->ai_chan);
    x->ao_maxdata = comedi_get_maxdata(x->dev, c->ao_subdev, c->ao_chan);
    if (!ai || !ao || x->ai_maxdata == 0 || x->ao_maxdata == 0 || !(ai->max > ai->min) ||
        !(ao->max > ao->min)) {
        snprintf(err, errlen, "comedi: %s: no such input (subdevice %u channel %u range %u) or "
                 "output (subdevice %u channel %u range %u)", c->device, c->ai_subdev,
                 c->ai_chan, c->ai_range, c->ao_subdev, c->ao_chan, c->ao_range);
        comedi_close(x->dev);
        free(x);
        return -1;
    }
    x->ai_min = ai->min;
    x->ai_max = ai->max;
    x->ao_min = ao->min;
    x->ao_max = ao->max;
    io->name = "comedi";
    io->ctx = x;
    io->open = c_open;
    io->read = c_read;
    io->write = c_write;
    io->close = c_close;
    io->destroy = c_destroy;
    /* 0 A out from the start: the output keeps whatever it had before */
    if (cwrite_volts(x, 0.0) != 0) {
        snprintf(err, errlen, "comedi: %s: cannot write the output", c->device);
        comedi_close(x->dev);
        free(x);
        memset(io, 0, sizeof *io);
        return -1;
    }
    return 0;
}

#else
/* no comedilib: this unit is empty (ISO C wants at least one declaration) */
typedef int msm_io_comedi_unused;
#endif
