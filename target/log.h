/* msmtarget: the lossless log (docs/target.md section 3) and what carries it.
 *  - msm_ring: lock-free single-producer single-consumer ring of records, loop thread ->
 *    network thread (C11 atomics; the loop never blocks and never allocates on it);
 *  - msm_log:  the run's log, in memory (allocated at ARM for n_samples records) and in a
 *    file in log_dir that survives a restart of msmtarget;
 *  - msm_hist: fixed-bin latency histogram (no allocation) for p50/p99/max. */
#ifndef MSM_LOG_H
#define MSM_LOG_H

#include <stdalign.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "msm.h"

/* ---- SPSC ring ---- */
struct msm_ring {
    struct msm_record *buf;
    size_t mask;                        /* capacity - 1, capacity a power of two */
    alignas(64) atomic_size_t head;     /* written by the producer only */
    alignas(64) atomic_size_t tail;     /* written by the consumer only */
};
/* capacity: the next power of two >= min_cap (>= 2); 0 or -1 (no memory) */
int msm_ring_init(struct msm_ring *q, size_t min_cap);
void msm_ring_free(struct msm_ring *q);
/* producer: 0, or -1 when full (nothing written) */
int msm_ring_push(struct msm_ring *q, const struct msm_record *r);
/* consumer: up to max records into out; the number taken */
size_t msm_ring_pop(struct msm_ring *q, struct msm_record *out, size_t max);
/* consumer side: records waiting */
size_t msm_ring_count(struct msm_ring *q);

/* ---- the run's log ---- */
#define MSM_LOG_MAGIC "MSMRLOG" /* + NUL */
#define MSM_LOG_VERSION 1u
#define MSM_LOG_HEADER 128u
#define MSM_LOG_FILE "run.msmlog"

struct msm_log {
    int active;                 /* a log is kept (pending until DISCARD) */
    uint8_t hash[32];           /* the set hash */
    uint64_t run_id, n_samples;
    uint64_t n;                 /* records held */
    uint32_t end;               /* enum msm_end; 0 while running, or a killed run's */
    int ended;                  /* the run is over: sha is valid */
    uint8_t sha[32];            /* SHA-256 of the n records' 96-byte encodings */
    struct msm_record *rec;     /* n_samples of them */
    int fd;                     /* -1: no file (not opened, or writing it failed) */
    char path[4096];
};

void msm_log_clear(struct msm_log *L);
/* allocate memory for n_samples records (ARM). 0 or -1 */
int msm_log_alloc(struct msm_log *L, uint64_t n_samples);
/* start the run's file in dir (START): header with end 0; replaces an old file.
 * 0, or -1 with a reason in err (the in-memory log still works) */
int msm_log_open_file(struct msm_log *L, const char *dir, const uint8_t hash[32],
                      uint64_t run_id, char *err, size_t errlen);
/* append records (memory, then file); records beyond n_samples are ignored. Returns -1
 * if the file write failed (the file is then closed; memory keeps everything), else 0 */
int msm_log_append(struct msm_log *L, const struct msm_record *r, size_t count,
                   char *err, size_t errlen);
/* run over: SHA-256 of the records, header's end/records/sha written, file synced */
int msm_log_finish(struct msm_log *L, uint32_t end);
/* reload dir/run.msmlog of an earlier msmtarget: 1 loaded (L active and ended), 0 none,
 * -1 unreadable (reason in err; the file is renamed *.bad so it cannot block the target) */
int msm_log_load(struct msm_log *L, const char *dir, char *err, size_t errlen);
/* DISCARD: forget the log, delete its file */
void msm_log_discard(struct msm_log *L);
void msm_log_free(struct msm_log *L);
/* SHA-256 of records' wire encodings */
void msm_log_sha(const struct msm_record *r, uint64_t n, uint8_t out[32]);

/* ---- latency histogram: 1 us bins to 1 ms, 100 us bins to 100 ms, one overflow ---- */
#define MSM_HIST_FINE 1000u
#define MSM_HIST_COARSE 990u
#define MSM_HIST_BINS (MSM_HIST_FINE + MSM_HIST_COARSE + 1u)
struct msm_hist {
    /* relaxed atomics: one writer (the loop), readers on the network thread */
    atomic_uint_least32_t bin[MSM_HIST_BINS];
    atomic_uint_least64_t count;
    atomic_uint_least32_t max;
};
void msm_hist_reset(struct msm_hist *h);
void msm_hist_add(struct msm_hist *h, uint32_t ns);
/* the upper edge (ns) of the bin holding the p-quantile (0 < p <= 1), capped at max;
 * 0 when empty */
uint32_t msm_hist_quantile(struct msm_hist *h, double p);
uint32_t msm_hist_max(struct msm_hist *h);

#endif
