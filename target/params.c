/* The parameter set (docs/target.md, section 1): parse and check every field.
 *
 * Order of the checks: the framing (magic, version, header size, length) first, then the
 * array counts against max_set_bytes before any length is multiplied or any array read,
 * then the fields one by one (index order), then the arrays, then the model's layout. The
 * first failure is returned with its field index (or 100 + array). */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "msm.h"

/* field indices of docs/target.md */
enum {
    F_FS = 0, F_N = 1, F_MODE = 2, F_ULO = 3, F_UHI = 4, F_F0 = 5, F_FX0 = 14, F_FX1 = 15,
    F_KP = 16, F_KI = 17, F_INTEG0 = 18, F_K = 19, F_SUBSTEPS = 20, F_MKIND = 21,
    F_NMPF = 22, F_NMPI = 23, F_NMSF = 24, F_NMSI = 25, F_Z0 = 26, F_Y0 = 27,
    F_OV_IGNORE = 28, F_OV_TOTAL = 29, F_OV_ROW = 30, F_HEARTBEAT = 31, F_RAMP = 32,
    F_TELEMETRY = 33, F_RUN_ID = 34,
};
enum { A_REF = 100, A_MPF = 101, A_MPI = 102, A_MSF = 103, A_MSI = 104 };

#define FIELDS_AT 24u /* header offset of field 0 */

static uint64_t fu64(const uint8_t *buf, unsigned i) { return msm_get_u64(buf + FIELDS_AT + 8u * i); }
static int64_t fi64(const uint8_t *buf, unsigned i) { return msm_get_i64(buf + FIELDS_AT + 8u * i); }
static double ff64(const uint8_t *buf, unsigned i) { return msm_get_f64(buf + FIELDS_AT + 8u * i); }

#define FAIL(reason, idx)   \
    do {                    \
        *field = (idx);     \
        return (reason);    \
    } while (0)

int msm_params_parse(const uint8_t *buf, size_t len, const struct msm_bounds *b,
                     struct msm_params *out, uint32_t *field)
{
    *field = 0;
    memset(out, 0, sizeof *out);

    /* ---- framing ---- */
    if (len == 0)
        FAIL(MSM_R_TRUNCATED, 0);
    size_t nmagic = len < 8 ? len : 8;
    if (memcmp(buf, MSM_SET_MAGIC, nmagic) != 0) /* MSM_SET_MAGIC's NUL is its 8th byte */
        FAIL(MSM_R_FORMAT, 0);
    if (len < 16)
        FAIL(MSM_R_TRUNCATED, 0);
    if (msm_get_u32(buf + 8) != MSM_SET_VERSION)
        FAIL(MSM_R_VERSION, 0);
    if (msm_get_u32(buf + 12) != MSM_SET_HEADER)
        FAIL(MSM_R_FORMAT, 0);
    if (len > b->max_set_bytes)
        FAIL(MSM_R_SIZE, 0);
    if (len < MSM_SET_HEADER)
        FAIL(MSM_R_TRUNCATED, 0);
    /* the arrays are read in place as f64/i64 */
    if (((uintptr_t)buf & 7u) != 0)
        FAIL(MSM_R_FORMAT, 0);

    /* ---- sizes: every count bounded before anything is multiplied by it ---- */
    static const unsigned counts[5] = {F_N, F_NMPF, F_NMPI, F_NMSF, F_NMSI};
    uint64_t limit = b->max_set_bytes / 8u, words = 0;
    for (unsigned i = 0; i < 5; i++) {
        uint64_t n = fu64(buf, counts[i]);
        if (n > limit)
            FAIL(MSM_R_SIZE, counts[i]);
        words += n; /* <= 5 * 2^61: fits */
    }
    uint64_t n_samples = fu64(buf, F_N);
    if (n_samples > b->max_samples)
        FAIL(MSM_R_SIZE, F_N);
    if (words > (UINT64_MAX - MSM_SET_HEADER) / 8u)
        FAIL(MSM_R_SIZE, 0);
    uint64_t total = MSM_SET_HEADER + 8u * words;
    if (total > b->max_set_bytes)
        FAIL(MSM_R_SIZE, 0);
    if (msm_get_u64(buf + 16) != total)
        FAIL(MSM_R_FORMAT, 0);
    if ((uint64_t)len < total)
        FAIL(MSM_R_TRUNCATED, 0);
    if ((uint64_t)len > total)
        FAIL(MSM_R_FORMAT, 0);

    /* ---- fields ---- */
    struct msm_params p;
    memset(&p, 0, sizeof p);
    p.fs = ff64(buf, F_FS);
    if (!isfinite(p.fs))
        FAIL(MSM_R_NONFINITE, F_FS);
    if (!(p.fs >= b->fs_min && p.fs <= b->fs_max))
        FAIL(MSM_R_FS, F_FS);
    p.n_samples = n_samples;
    if (p.n_samples < 1)
        FAIL(MSM_R_RANGE, F_N);
    p.mode = fu64(buf, F_MODE);
    if (p.mode > MSM_MODE_BOTH)
        FAIL(MSM_R_RANGE, F_MODE);
    p.u_lo = ff64(buf, F_ULO);
    p.u_hi = ff64(buf, F_UHI);
    if (!isfinite(p.u_lo))
        FAIL(MSM_R_NONFINITE, F_ULO);
    if (!isfinite(p.u_hi))
        FAIL(MSM_R_NONFINITE, F_UHI);
    if (!(p.u_lo >= b->rated_lo && p.u_lo <= b->rated_hi))
        FAIL(MSM_R_LIMITS, F_ULO);
    if (!(p.u_hi <= b->rated_hi && p.u_hi >= b->rated_lo))
        FAIL(MSM_R_LIMITS, F_UHI);
    if (!(p.u_lo < p.u_hi))
        FAIL(MSM_R_LIMITS, F_UHI);
    for (unsigned i = 0; i < 9; i++) {
        p.f[i] = ff64(buf, F_F0 + i);
        if (!isfinite(p.f[i]))
            FAIL(MSM_R_NONFINITE, F_F0 + i);
    }
    /* the remaining f64 fields: all finite */
    static const unsigned f64_fields[] = {F_FX0, F_FX1, F_KP, F_KI, F_INTEG0, F_K,
                                          F_Z0, F_Y0, F_HEARTBEAT, F_RAMP};
    for (unsigned i = 0; i < sizeof f64_fields / sizeof f64_fields[0]; i++)
        if (!isfinite(ff64(buf, f64_fields[i])))
            FAIL(MSM_R_NONFINITE, f64_fields[i]);
    p.fx0 = ff64(buf, F_FX0);
    p.fx1 = ff64(buf, F_FX1);
    p.kp = ff64(buf, F_KP);
    p.ki = ff64(buf, F_KI);
    p.integ0 = ff64(buf, F_INTEG0);
    p.K = ff64(buf, F_K);
    if (!(p.K >= 0.0))
        FAIL(MSM_R_RANGE, F_K);
    p.substeps = fu64(buf, F_SUBSTEPS);
    if (p.substeps < 1 || p.substeps > b->max_substeps)
        FAIL(MSM_R_RANGE, F_SUBSTEPS);
    p.mkind = fi64(buf, F_MKIND);
    if (p.mkind < MSM_KIND_LINEAR || p.mkind > MSM_KIND_KP)
        FAIL(MSM_R_RANGE, F_MKIND);
    p.n_mpf = fu64(buf, F_NMPF);
    p.n_mpi = fu64(buf, F_NMPI);
    p.n_msf = fu64(buf, F_NMSF);
    p.n_msi = fu64(buf, F_NMSI);
    p.z0 = ff64(buf, F_Z0);
    p.y0 = ff64(buf, F_Y0);
    p.overrun_ignore = fu64(buf, F_OV_IGNORE);
    p.overrun_max_total = fu64(buf, F_OV_TOTAL);
    p.overrun_max_row = fu64(buf, F_OV_ROW);
    p.heartbeat_timeout = ff64(buf, F_HEARTBEAT);
    if (!(p.heartbeat_timeout >= b->heartbeat_min && p.heartbeat_timeout <= b->heartbeat_max))
        FAIL(MSM_R_RANGE, F_HEARTBEAT);
    p.ramp_rate = ff64(buf, F_RAMP);
    if (!(p.ramp_rate > 0.0))
        FAIL(MSM_R_RANGE, F_RAMP);
    p.telemetry_every = fu64(buf, F_TELEMETRY);
    if (p.telemetry_every < 1)
        FAIL(MSM_R_RANGE, F_TELEMETRY);
    p.run_id = fu64(buf, F_RUN_ID);

    /* ---- arrays, in place (offsets within `total`, checked above) ---- */
    const uint8_t *a = buf + MSM_SET_HEADER;
    p.ref = (const double *)(const void *)a;
    a += 8u * p.n_samples;
    p.mpf = (const double *)(const void *)a;
    a += 8u * p.n_mpf;
    p.mpi = (const int64_t *)(const void *)a;
    a += 8u * p.n_mpi;
    p.msf = (const double *)(const void *)a;
    a += 8u * p.n_msf;
    p.msi = (const int64_t *)(const void *)a;
    if (!msm_all_finite(p.ref, p.n_samples))
        FAIL(MSM_R_NONFINITE, A_REF);
    if (!msm_all_finite(p.mpf, p.n_mpf))
        FAIL(MSM_R_NONFINITE, A_MPF);
    if (!msm_all_finite(p.msf, p.n_msf))
        FAIL(MSM_R_NONFINITE, A_MSF);

    /* ---- the feedforward model ---- */
    if (p.mkind == MSM_KIND_LINEAR) {
        static const unsigned nf[4] = {F_NMPF, F_NMPI, F_NMSF, F_NMSI};
        for (unsigned i = 0; i < 4; i++)
            if (fu64(buf, nf[i]) != 0)
                FAIL(MSM_R_LAYOUT, nf[i]);
        /* a feedforward needs a model: without one its first step would be NaN */
        if (p.mode == MSM_MODE_FEEDFORWARD || p.mode == MSM_MODE_BOTH)
            FAIL(MSM_R_LAYOUT, F_MKIND);
    } else {
        int r = msm_hyst_check(p.mkind, p.mpf, p.n_mpf, p.mpi, p.n_mpi, p.msf, p.n_msf, p.msi,
                               p.n_msi);
        if (r != MSM_OK)
            FAIL(r, F_MKIND);
    }
    *out = p;
    return MSM_OK;
}
