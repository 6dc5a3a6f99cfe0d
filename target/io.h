/* The I/O behind the loop: one small interface, two backends (io_sim.c, io_comedi.c). */
#ifndef MSM_IO_H
#define MSM_IO_H

#include "msm.h"

struct msm_io {
    const char *name;          /* "sim" or "comedi" */
    void *ctx;
    /* prepare a run (sim: back to the plant's initial state, noise index 0); MSM_OK or a
     * reason (MSM_R_PLANT: this plant cannot run the set) */
    int (*open)(struct msm_io *io, const struct msm_params *p);
    /* the reading of this tick, m; *x_true receives the true displacement where the
     * backend knows it (sim), else NaN. 0 ok, -1 I/O fault */
    int (*read)(struct msm_io *io, double *y_meas, double *x_true);
    /* apply current u (A) until the next tick; *h_true receives the hysteresis output
     * where known (sim), else NaN. 0 ok, -1 I/O fault */
    int (*write)(struct msm_io *io, double u, double *h_true);
    /* end of run: 0 A out */
    void (*close)(struct msm_io *io);
    /* release everything */
    void (*destroy)(struct msm_io *io);
};

/* sim: the plant file of docs/target.md section 2; 0 or -1 with a one-line reason in err */
int msm_io_sim_create(struct msm_io *io, const char *plant_file, char *err, size_t errlen);

/* comedi: device and channels from the target config (see target.c); built only where
 * comedilib's headers are present (MSM_HAVE_COMEDI) */
struct msm_comedi_conf {
    char device[256];
    unsigned ai_subdev, ai_chan, ai_range;
    unsigned ao_subdev, ao_chan, ao_range;
    double a_per_v;    /* amplifier: coil current per volt out, A/V */
    double m_per_v;    /* laser: displacement per volt in, m/V */
    double m_offset;   /* laser reading at 0 V, m */
};
int msm_io_comedi_create(struct msm_io *io, const struct msm_comedi_conf *c, char *err,
                         size_t errlen);

#endif
