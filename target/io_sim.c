/* The simulated actuator and laser behind io.h: the plant file of docs/target.md section 2.
 *
 * read() is plant_output + measure, write() is plant_core (loop.py): the hysteresis (or the
 * current itself), the delay line (delay_core), G's state update (lti2_next), each written
 * as the numba kernel writes it. All memory is allocated when the file is loaded; open()
 * only copies the initial state back. */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "io.h"
#include "msm.h"

#define PLANT_MAGIC "MSMPLNT" /* + NUL: 8 bytes */
#define PLANT_VERSION 1u
#define PLANT_HEADER 256u
#define PLANT_FIELDS_AT 24u
/* the largest plant file loaded (noise for 7.2 M samples is 58 MB) */
#define PLANT_MAX_BYTES ((uint64_t)1 << 31)

struct sim {
    uint8_t *file; /* the whole file; the arrays below point into it (8-byte aligned) */
    double fs;
    double g[6]; /* a00 a01 a10 a11 b0 b1 */
    double c0, c1;
    double gx0_init, gx1_init;
    double q;
    uint64_t n_delay, n_noise;
    const double *psf0, *dbuf0, *noise;
    const int64_t *psi0;
    /* the state of a run */
    struct msm_hyst model; /* its sf/si are the arrays below */
    double *psf, *dbuf;
    int64_t *psi;
    double gx0, gx1;
    uint64_t dpos, k;
};

static void set_err(char *err, size_t errlen, const char *fmt, ...)
{
    if (!err || errlen == 0)
        return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(err, errlen, fmt, ap);
    va_end(ap);
}

static int sim_open(struct msm_io *io, const struct msm_params *p)
{
    struct sim *s = io->ctx;
    if (!(fabs(p->fs - s->fs) <= 1e-9 * s->fs))
        return MSM_R_PLANT;
    if (p->n_samples > s->n_noise)
        return MSM_R_PLANT;
    if (s->model.nsf)
        memcpy(s->psf, s->psf0, 8u * (size_t)s->model.nsf);
    if (s->model.nsi)
        memcpy(s->psi, s->psi0, 8u * (size_t)s->model.nsi);
    if (s->n_delay)
        memcpy(s->dbuf, s->dbuf0, 8u * (size_t)s->n_delay);
    s->gx0 = s->gx0_init;
    s->gx1 = s->gx1_init;
    s->dpos = 0;
    s->k = 0;
    return MSM_OK;
}

static int sim_read(struct msm_io *io, double *y_meas, double *x_true)
{
    struct sim *s = io->ctx;
    if (s->k >= s->n_noise)
        return -1;
    /* plant_output: lti2_out(c0, c1, 0.0, gx0, gx1, 0.0) */
    double x = 0.0 * 0.0 + s->c0 * s->gx0 + s->c1 * s->gx1;
    /* measure */
    double v = x + s->noise[s->k];
    if (s->q > 0.0)
        v = s->q * floor(v / s->q + 0.5);
    s->k++;
    *x_true = x;
    *y_meas = v;
    return 0;
}

static int sim_write(struct msm_io *io, double u, double *h_true)
{
    struct sim *s = io->ctx;
    int ok = 1;
    double h = s->model.kind == MSM_KIND_LINEAR ? u : msm_hyst_step(&s->model, u, &ok);
    *h_true = h;
    if (!ok)
        return -1;
    double d = h;
    if (s->n_delay > 0) { /* delay_core */
        d = s->dbuf[s->dpos];
        s->dbuf[s->dpos] = h;
        s->dpos += 1;
        if (s->dpos == s->n_delay)
            s->dpos = 0;
    }
    /* lti2_next */
    double n0 = s->g[0] * s->gx0 + s->g[1] * s->gx1 + s->g[4] * d;
    double n1 = s->g[2] * s->gx0 + s->g[3] * s->gx1 + s->g[5] * d;
    s->gx0 = n0;
    s->gx1 = n1;
    return 0;
}

static void sim_close(struct msm_io *io)
{
    (void)io; /* a simulated coil needs no 0 A */
}

static void sim_destroy(struct msm_io *io)
{
    struct sim *s = io->ctx;
    if (!s)
        return;
    free(s->file);
    free(s->psf);
    free(s->psi);
    free(s->dbuf);
    free(s);
    io->ctx = NULL;
}

static double fld_f64(const uint8_t *b, unsigned i) { return msm_get_f64(b + PLANT_FIELDS_AT + 8u * i); }
static uint64_t fld_u64(const uint8_t *b, unsigned i) { return msm_get_u64(b + PLANT_FIELDS_AT + 8u * i); }

static void *alloc0(uint64_t n, size_t size)
{
    if (n > SIZE_MAX / size)
        return NULL;
    return calloc(n ? (size_t)n : 1u, size);
}

/* read the whole file into an 8-byte aligned buffer (malloc's alignment), after checking
 * its header's total against the file's length */
static uint8_t *load_file(const char *path, uint64_t *len, char *err, size_t errlen)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        set_err(err, errlen, "plant file %s: %s", path, strerror(errno));
        return NULL;
    }
    uint8_t head[PLANT_HEADER];
    size_t got = fread(head, 1, sizeof head, f);
    if (got < 24) {
        set_err(err, errlen, "plant file %s: truncated header (%zu bytes)", path, got);
        goto fail;
    }
    if (memcmp(head, PLANT_MAGIC, 8) != 0) {
        set_err(err, errlen, "plant file %s: not a plant file (magic)", path);
        goto fail;
    }
    if (msm_get_u32(head + 8) != PLANT_VERSION) {
        set_err(err, errlen, "plant file %s: version %u, expected %u", path, msm_get_u32(head + 8),
                PLANT_VERSION);
        goto fail;
    }
    if (msm_get_u32(head + 12) != PLANT_HEADER || got < PLANT_HEADER) {
        set_err(err, errlen, "plant file %s: header of %u bytes, expected %u", path,
                msm_get_u32(head + 12), PLANT_HEADER);
        goto fail;
    }
    uint64_t total = msm_get_u64(head + 16);
    if (total < PLANT_HEADER || total > PLANT_MAX_BYTES || total % 8u != 0) {
        set_err(err, errlen, "plant file %s: total_bytes %llu out of range", path,
                (unsigned long long)total);
        goto fail;
    }
    uint8_t *buf = malloc((size_t)total);
    if (!buf) {
        set_err(err, errlen, "plant file %s: no memory for %llu bytes", path,
                (unsigned long long)total);
        goto fail;
    }
    memcpy(buf, head, PLANT_HEADER);
    size_t rest = (size_t)total - PLANT_HEADER;
    if (fread(buf + PLANT_HEADER, 1, rest, f) != rest || fgetc(f) != EOF) {
        set_err(err, errlen, "plant file %s: length differs from total_bytes %llu", path,
                (unsigned long long)total);
        free(buf);
        goto fail;
    }
    fclose(f);
    *len = total;
    return buf;
fail:
    fclose(f);
    return NULL;
}

int msm_io_sim_create(struct msm_io *io, const char *plant_file, char *err, size_t errlen)
{
    memset(io, 0, sizeof *io);
    uint64_t len = 0;
    uint8_t *buf = load_file(plant_file, &len, err, errlen);
    if (!buf)
        return -1;
    struct sim *s = calloc(1, sizeof *s);
    if (!s) {
        free(buf);
        set_err(err, errlen, "plant file %s: no memory", plant_file);
        return -1;
    }
    s->file = buf;
    io->ctx = s;
    io->name = "sim";
    io->open = sim_open;
    io->read = sim_read;
    io->write = sim_write;
    io->close = sim_close;
    io->destroy = sim_destroy;

    /* counts: ppf ppi psf psi (fields 2..5), delay (16), noise (18), each bounded by the
     * file's length before they are summed and multiplied */
    static const unsigned cf[6] = {2, 3, 4, 5, 16, 18};
    uint64_t n[6], words = 0;
    for (unsigned i = 0; i < 6; i++) {
        n[i] = fld_u64(buf, cf[i]);
        if (n[i] > len / 8u) {
            set_err(err, errlen, "plant file %s: field %u: count %llu beyond the file",
                    plant_file, cf[i], (unsigned long long)n[i]);
            goto fail;
        }
        words += n[i];
    }
    if (words > (len - PLANT_HEADER) / 8u || PLANT_HEADER + 8u * words != len) {
        set_err(err, errlen, "plant file %s: total_bytes does not match the counts", plant_file);
        goto fail;
    }
    s->fs = fld_f64(buf, 0);
    int64_t pkind;
    memcpy(&pkind, buf + PLANT_FIELDS_AT + 8u, sizeof pkind);
    /* f64 fields: fs, G (6..13), gx (14, 15), q (17) */
    static const unsigned ff[] = {0, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 17};
    for (unsigned i = 0; i < sizeof ff / sizeof ff[0]; i++)
        if (!isfinite(fld_f64(buf, ff[i]))) {
            set_err(err, errlen, "plant file %s: field %u not finite", plant_file, ff[i]);
            goto fail;
        }
    if (!(s->fs > 0.0)) {
        set_err(err, errlen, "plant file %s: fs must be > 0", plant_file);
        goto fail;
    }
    if (pkind < MSM_KIND_LINEAR || pkind > MSM_KIND_KP) {
        set_err(err, errlen, "plant file %s: pkind %lld out of range", plant_file,
                (long long)pkind);
        goto fail;
    }
    for (unsigned i = 0; i < 6; i++)
        s->g[i] = fld_f64(buf, 6 + i);
    s->c0 = fld_f64(buf, 12);
    s->c1 = fld_f64(buf, 13);
    s->gx0_init = fld_f64(buf, 14);
    s->gx1_init = fld_f64(buf, 15);
    s->q = fld_f64(buf, 17);
    if (!(s->q >= 0.0)) {
        set_err(err, errlen, "plant file %s: q must be >= 0", plant_file);
        goto fail;
    }
    s->n_delay = n[4];
    s->n_noise = n[5];

    const uint8_t *a = buf + PLANT_HEADER;
    const double *ppf = (const double *)(const void *)a;
    a += 8u * n[0];
    const int64_t *ppi = (const int64_t *)(const void *)a;
    a += 8u * n[1];
    s->psf0 = (const double *)(const void *)a;
    a += 8u * n[2];
    s->psi0 = (const int64_t *)(const void *)a;
    a += 8u * n[3];
    s->dbuf0 = (const double *)(const void *)a;
    a += 8u * n[4];
    s->noise = (const double *)(const void *)a;
    if (!msm_all_finite(ppf, n[0]) || !msm_all_finite(s->psf0, n[2]) ||
        !msm_all_finite(s->dbuf0, n[4]) || !msm_all_finite(s->noise, n[5])) {
        set_err(err, errlen, "plant file %s: an array holds a non-finite value", plant_file);
        goto fail;
    }
    if (pkind == MSM_KIND_LINEAR) {
        if (n[0] || n[1] || n[2] || n[3]) {
            set_err(err, errlen, "plant file %s: a linear plant has no model arrays",
                    plant_file);
            goto fail;
        }
    } else {
        int r = msm_hyst_check(pkind, ppf, n[0], ppi, n[1], s->psf0, n[2], s->psi0, n[3]);
        if (r != MSM_OK) {
            set_err(err, errlen, "plant file %s: the model's arrays are inconsistent "
                    "(reason %d)", plant_file, r);
            goto fail;
        }
    }
    s->psf = alloc0(n[2], sizeof(double));
    s->psi = alloc0(n[3], sizeof(int64_t));
    s->dbuf = alloc0(n[4], sizeof(double));
    if (!s->psf || !s->psi || !s->dbuf) {
        set_err(err, errlen, "plant file %s: no memory", plant_file);
        goto fail;
    }
    s->model = (struct msm_hyst){pkind, ppf, n[0], ppi, n[1], s->psf, n[2], s->psi, n[3]};
    return 0;
fail:
    sim_destroy(io);
    memset(io, 0, sizeof *io);
    return -1;
}
