/* msmtarget: the shared declarations of the loop, the parameter set, the I/O and the log.
 * The formats are specified in docs/target.md; this header is their C side. */
#ifndef MSM_H
#define MSM_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* ---- reasons a request or a parameter set is refused (docs/target.md, section 4) ---- */
enum msm_reason {
    MSM_OK = 0,
    MSM_R_VERSION = 1,
    MSM_R_FORMAT = 2,
    MSM_R_HASH = 3,
    MSM_R_TRUNCATED = 4,
    MSM_R_SIZE = 5,
    MSM_R_FS = 6,
    MSM_R_LIMITS = 7,
    MSM_R_NONFINITE = 8,
    MSM_R_LAYOUT = 9,
    MSM_R_RANGE = 10,
    MSM_R_STATE = 11,
    MSM_R_REPLAY = 12,
    MSM_R_PENDING = 13,
    MSM_R_SWAP = 14,
    MSM_R_PLANT = 15,
};

/* how a run ended */
enum msm_end {
    MSM_END_NONE = 0,
    MSM_END_COMPLETED = 1,
    MSM_END_STOPPED = 2,
    MSM_END_HOST_LOST = 3,
    MSM_END_OVERRUN = 4,
    MSM_END_DIVERGED = 5,
    MSM_END_IO_FAULT = 6,
};

/* hysteresis model kinds: msmctl/blocks/hysteresis/_kernels.py */
#define MSM_KIND_LINEAR (-1)
#define MSM_KIND_RELAY 0
#define MSM_KIND_FAST 1
#define MSM_KIND_PIECEWISE 2
#define MSM_KIND_KP 3

enum msm_mode { MSM_MODE_OPEN = 0, MSM_MODE_FEEDBACK = 1, MSM_MODE_FEEDFORWARD = 2, MSM_MODE_BOTH = 3 };

#define MSM_SET_MAGIC "MSMPSET" /* + NUL: 8 bytes */
#define MSM_SET_VERSION 1u
#define MSM_SET_HEADER 512u
#define MSM_SET_FIELDS 35u /* fields 0..34 of the header */

/* what the target allows; from its config file only (no host can change it) */
struct msm_bounds {
    double rated_lo, rated_hi;     /* A */
    double fs_min, fs_max;         /* Hz */
    uint64_t max_samples;          /* per run */
    uint64_t max_set_bytes;        /* one parameter set */
    double heartbeat_min, heartbeat_max; /* s */
    uint64_t max_substeps;         /* 1000 */
};

/* a hysteresis model flattened as in _kernels.py: read-only parameters, mutable state */
struct msm_hyst {
    int64_t kind;
    const double *pf; uint64_t npf;
    const int64_t *pi; uint64_t npi;
    double *sf; uint64_t nsf;
    int64_t *si; uint64_t nsi;
};

/* a parsed, checked parameter set: pointers into the set's bytes (which must outlive it;
 * the bytes are 8-byte aligned) */
struct msm_params {
    double fs;
    uint64_t n_samples;
    uint64_t mode;
    double u_lo, u_hi;
    double f[9];          /* a00 a01 a10 a11 b0 b1 c0 c1 d */
    double fx0, fx1;
    double kp, ki, integ0;
    double K;
    uint64_t substeps;
    int64_t mkind;
    uint64_t n_mpf, n_mpi, n_msf, n_msi;
    double z0, y0;
    uint64_t overrun_ignore, overrun_max_total, overrun_max_row;
    double heartbeat_timeout, ramp_rate;
    uint64_t telemetry_every;
    uint64_t run_id;
    const double *ref;
    const double *mpf;
    const int64_t *mpi;
    const double *msf;
    const int64_t *msi;
};

/* Parse and check a parameter set of `len` bytes (8-byte aligned). Returns MSM_OK or a
 * reason; *field receives the failing field index (0..34) or 100 + array (0 ref, 1 mpf,
 * 2 mpi, 3 msf, 4 msi), else 0. Never reads outside buf[0..len). Does not check the hash. */
int msm_params_parse(const uint8_t *buf, size_t len, const struct msm_bounds *b,
                     struct msm_params *out, uint32_t *field);

/* check a flattened model's layout (kind by kind) and its values; MSM_OK or a reason */
int msm_hyst_check(int64_t kind, const double *pf, uint64_t npf, const int64_t *pi,
                   uint64_t npi, const double *sf, uint64_t nsf, const int64_t *si,
                   uint64_t nsi);

/* one sample of any model: the C twin of hyst_step; writes *ok = 0 on an index that
 * would leave its arrays (the fast evaluator's stack), never reads or writes outside */
double msm_hyst_step(struct msm_hyst *m, double u, int *ok);

/* ---- one log record (96 bytes, docs/target.md section 3) ---- */
#define MSM_FLAG_CLAMPED 1u
#define MSM_FLAG_SWAP 2u
#define MSM_FLAG_OVERRUN 4u
#define MSM_FLAG_RAMP 8u

struct msm_record {
    uint64_t k;
    double r, u, u_ff, u_fb, x, h, y_meas, y, y_model;
    uint32_t flags, wake_ns, exec_ns, reserved;
};
_Static_assert(sizeof(struct msm_record) == 96, "log record is 96 bytes");

/* ---- the I/O behind the loop (io.h has the interface) ---- */
struct msm_io;

/* ---- the loop: state allocated at arm time, no allocation per tick ---- */
struct msm_loop {
    const struct msm_params *p;
    double Ts, h;
    double fx0, fx1, integ;
    double z, yff;            /* ff_state [z, y*] */
    double *mpf;              /* working copy of the model's parameters (SWAP writes it) */
    double *msf; int64_t *msi;   /* model state */
    double *tsf; int64_t *tsi;   /* sub-step scratch state */
    struct msm_hyst model, scratch;
    double rated_lo, rated_hi;
};

/* allocate the loop's arrays for `p` (outside the real-time path); 0 or -1 (no memory) */
int msm_loop_init(struct msm_loop *L, const struct msm_params *p, const struct msm_bounds *b);
/* back to the set's initial state, no allocation */
void msm_loop_reset(struct msm_loop *L);
void msm_loop_free(struct msm_loop *L);
/* One tick k: reads the I/O, computes u, writes it, fills *rec (k and signals; flags
 * MSM_FLAG_CLAMPED if the rated clamp changed u). Returns MSM_END_NONE, or the end
 * (MSM_END_DIVERGED, MSM_END_IO_FAULT) when the tick could not complete (then 0 A was
 * written and *rec holds what was known). */
int msm_loop_tick(struct msm_loop *L, struct msm_io *io, uint64_t k, struct msm_record *rec);
/* One tick that ignores the set's closed loop and commands `u` (clamped to the tighter
 * of the set's and the rated limits): the ramp to 0 A after a STOP or a lost host. */
int msm_loop_tick_current(struct msm_loop *L, struct msm_io *io, uint64_t k, double u,
                          struct msm_record *rec);

/* ---- little-endian reads and writes of the formats and the wire, byte by byte, so no
 * alignment, aliasing or host byte order is assumed (every caller checks lengths first) ---- */
static inline void msm_put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void msm_put_u32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void msm_put_u64(uint8_t *p, uint64_t v)
{
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void msm_put_f64(uint8_t *p, double d)
{
    uint64_t v;
    memcpy(&v, &d, 8);
    msm_put_u64(p, v);
}
static inline uint16_t msm_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t msm_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static inline uint64_t msm_get_u64(const uint8_t *p)
{
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static inline double msm_get_f64(const uint8_t *p)
{
    uint64_t v = msm_get_u64(p);
    double d;
    memcpy(&d, &v, 8);
    return d;
}
static inline int64_t msm_get_i64(const uint8_t *p)
{
    uint64_t u = msm_get_u64(p);
    int64_t v;
    memcpy(&v, &u, 8);
    return v;
}
/* 1 if every one of the n values is finite */
static inline int msm_all_finite(const double *v, uint64_t n)
{
    for (uint64_t i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

#endif
