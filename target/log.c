/* msmtarget: SPSC ring, run log (memory + file), latency histogram. See log.h.
 *
 * The log file (log_dir/run.msmlog), little-endian:
 *     0   8  magic "MSMRLOG\0"        8  4  u32 version 1      12  4  u32 header_bytes 128
 *    16  32  set hash                48  8  u64 run_id         56  8  u64 n_samples
 *    64   4  u32 end (0 until the run ended)                   68  4  u32 closed (1: the
 *            three fields below are valid)                     72  8  u64 records
 *    80  32  SHA-256 of the records  112 16 zero
 *   128 ...  96-byte records, k = 0, 1, ... in order
 * Records are appended as they arrive and the header is rewritten only at the end of the
 * run, so the file of a killed target (closed = 0) is read up to its last whole record. */
#include "log.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <openssl/evp.h>

#include "proto.h"

/* ---------------------------------------------------------------- ring */
int msm_ring_init(struct msm_ring *q, size_t min_cap)
{
    size_t cap = 2;
    while (cap < min_cap) {
        if (cap > ((size_t)-1) / 2 / sizeof(struct msm_record))
            return -1;
        cap *= 2;
    }
    q->buf = calloc(cap, sizeof *q->buf);
    if (!q->buf)
        return -1;
    q->mask = cap - 1;
    atomic_init(&q->head, 0);
    atomic_init(&q->tail, 0);
    return 0;
}

void msm_ring_free(struct msm_ring *q)
{
    free(q->buf);
    q->buf = NULL;
    q->mask = 0;
}

int msm_ring_push(struct msm_ring *q, const struct msm_record *r)
{
    size_t head = atomic_load_explicit(&q->head, memory_order_relaxed);
    /* acquire: the consumer's reads of the slot happen before we overwrite it */
    size_t tail = atomic_load_explicit(&q->tail, memory_order_acquire);
    if (head - tail > q->mask)
        return -1;
    q->buf[head & q->mask] = *r;
    /* release: the record is visible before the new head */
    atomic_store_explicit(&q->head, head + 1, memory_order_release);
    return 0;
}

size_t msm_ring_pop(struct msm_ring *q, struct msm_record *out, size_t max)
{
    size_t tail = atomic_load_explicit(&q->tail, memory_order_relaxed);
    size_t head = atomic_load_explicit(&q->head, memory_order_acquire);
    size_t n = head - tail;
    if (n > max)
        n = max;
    for (size_t i = 0; i < n; i++)
        out[i] = q->buf[(tail + i) & q->mask];
    atomic_store_explicit(&q->tail, tail + n, memory_order_release);
    return n;
}

size_t msm_ring_count(struct msm_ring *q)
{
    return atomic_load_explicit(&q->head, memory_order_acquire) -
           atomic_load_explicit(&q->tail, memory_order_relaxed);
}

/* ---------------------------------------------------------------- log */
void msm_log_clear(struct msm_log *L)
{
    memset(L, 0, sizeof *L);
    L->fd = -1;
}

void msm_log_free(struct msm_log *L)
{
    if (L->fd >= 0)
        close(L->fd);
    free(L->rec);
    msm_log_clear(L);
}

int msm_log_alloc(struct msm_log *L, uint64_t n_samples)
{
    msm_log_free(L);
    if (n_samples == 0 || n_samples > SIZE_MAX / sizeof(struct msm_record))
        return -1;
    L->rec = malloc((size_t)n_samples * sizeof *L->rec);
    if (!L->rec)
        return -1;
    L->n_samples = n_samples;
    return 0;
}

void msm_log_sha(const struct msm_record *r, uint64_t n, uint8_t out[32])
{
    EVP_MD_CTX *c = EVP_MD_CTX_new();
    uint8_t buf[64 * MSM_RECORD_BYTES];
    unsigned int len = 0;
    memset(out, 0, 32);
    if (!c)
        return;
    if (EVP_DigestInit_ex(c, EVP_sha256(), NULL) != 1)
        goto done;
    for (uint64_t i = 0; i < n;) {
        size_t m = 0;
        for (; m < 64 && i < n; m++, i++)
            msm_record_encode(buf + m * MSM_RECORD_BYTES, &r[i]);
        if (EVP_DigestUpdate(c, buf, m * MSM_RECORD_BYTES) != 1)
            goto done;
    }
    EVP_DigestFinal_ex(c, out, &len);
done:
    EVP_MD_CTX_free(c);
}

static int write_all(int fd, const uint8_t *p, size_t n)
{
    while (n) {
        ssize_t w = write(fd, p, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            return -1;
        p += w;
        n -= (size_t)w;
    }
    return 0;
}

static int pwrite_all(int fd, const uint8_t *p, size_t n, off_t off)
{
    while (n) {
        ssize_t w = pwrite(fd, p, n, off);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            return -1;
        p += w;
        off += w;
        n -= (size_t)w;
    }
    return 0;
}

static void encode_header(uint8_t h[MSM_LOG_HEADER], const struct msm_log *L, int closed)
{
    memset(h, 0, MSM_LOG_HEADER);
    memcpy(h, MSM_LOG_MAGIC, 8); /* includes the NUL */
    msm_put_u32(h + 8, MSM_LOG_VERSION);
    msm_put_u32(h + 12, MSM_LOG_HEADER);
    memcpy(h + 16, L->hash, 32);
    msm_put_u64(h + 48, L->run_id);
    msm_put_u64(h + 56, L->n_samples);
    msm_put_u32(h + 64, closed ? L->end : 0);
    msm_put_u32(h + 68, closed ? 1u : 0u);
    if (closed) {
        msm_put_u64(h + 72, L->n);
        memcpy(h + 80, L->sha, 32);
    }
}

static void log_path(char *out, size_t cap, const char *dir, const char *name)
{
    snprintf(out, cap, "%s/%s", dir, name);
}

int msm_log_open_file(struct msm_log *L, const char *dir, const uint8_t hash[32],
                      uint64_t run_id, char *err, size_t errlen)
{
    memcpy(L->hash, hash, 32);
    L->run_id = run_id;
    L->n = 0;
    L->end = 0;
    L->ended = 0;
    L->active = 1;
    if (L->fd >= 0)
        close(L->fd);
    L->fd = -1;
    log_path(L->path, sizeof L->path, dir, MSM_LOG_FILE);
    int fd = open(L->path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) {
        snprintf(err, errlen, "%s: %s", L->path, strerror(errno));
        return -1;
    }
    uint8_t h[MSM_LOG_HEADER];
    encode_header(h, L, 0);
    if (write_all(fd, h, sizeof h) != 0) {
        snprintf(err, errlen, "%s: %s", L->path, strerror(errno));
        close(fd);
        return -1;
    }
    L->fd = fd;
    return 0;
}

int msm_log_append(struct msm_log *L, const struct msm_record *r, size_t count, char *err,
                   size_t errlen)
{
    if (!L->rec)
        return 0;
    uint64_t room = L->n_samples - L->n;
    if (count > room)
        count = (size_t)room;
    memcpy(L->rec + L->n, r, count * sizeof *r);
    L->n += count;
    if (L->fd < 0)
        return 0;
    uint8_t buf[64 * MSM_RECORD_BYTES];
    for (size_t i = 0; i < count;) {
        size_t m = 0;
        for (; m < 64 && i < count; m++, i++)
            msm_record_encode(buf + m * MSM_RECORD_BYTES, &r[i]);
        if (write_all(L->fd, buf, m * MSM_RECORD_BYTES) != 0) {
            snprintf(err, errlen, "%s: %s (the log is kept in memory only)", L->path,
                     strerror(errno));
            close(L->fd);
            L->fd = -1;
            return -1;
        }
    }
    return 0;
}

int msm_log_finish(struct msm_log *L, uint32_t end)
{
    L->end = end;
    L->ended = 1;
    msm_log_sha(L->rec, L->n, L->sha);
    if (L->fd < 0)
        return 0;
    uint8_t h[MSM_LOG_HEADER];
    encode_header(h, L, 1);
    int rc = pwrite_all(L->fd, h, sizeof h, 0);
    if (fsync(L->fd) != 0)
        rc = -1;
    close(L->fd);
    L->fd = -1;
    return rc;
}

static int load_bad(struct msm_log *L, char *err, size_t errlen, const char *why)
{
    char bad[4200];
    snprintf(bad, sizeof bad, "%s.bad", L->path);
    snprintf(err, errlen, "%s: %s (renamed to %s)", L->path, why, bad);
    rename(L->path, bad);
    msm_log_free(L);
    return -1;
}

int msm_log_load(struct msm_log *L, const char *dir, char *err, size_t errlen)
{
    msm_log_free(L);
    log_path(L->path, sizeof L->path, dir, MSM_LOG_FILE);
    int fd = open(L->path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
        if (errno == ENOENT)
            return 0;
        snprintf(err, errlen, "%s: %s", L->path, strerror(errno));
        return -1;
    }
    struct stat st;
    uint8_t h[MSM_LOG_HEADER];
    if (fstat(fd, &st) != 0 || st.st_size < (off_t)MSM_LOG_HEADER ||
        pread(fd, h, sizeof h, 0) != (ssize_t)sizeof h) {
        close(fd);
        return load_bad(L, err, errlen, "shorter than a log header");
    }
    if (memcmp(h, MSM_LOG_MAGIC, 8) != 0 || msm_get_u32(h + 8) != MSM_LOG_VERSION ||
        msm_get_u32(h + 12) != MSM_LOG_HEADER) {
        close(fd);
        return load_bad(L, err, errlen, "not a version-1 msmtarget log");
    }
    uint64_t whole = ((uint64_t)st.st_size - MSM_LOG_HEADER) / MSM_RECORD_BYTES;
    uint64_t n_samples = msm_get_u64(h + 56);
    int closed = msm_get_u32(h + 68) == 1;
    uint64_t n = closed ? msm_get_u64(h + 72) : whole;
    if (n > whole || n > n_samples) {
        close(fd);
        return load_bad(L, err, errlen, "record count beyond the file or the run");
    }
    L->rec = malloc((size_t)(n ? n : 1) * sizeof *L->rec);
    if (!L->rec) {
        close(fd);
        snprintf(err, errlen, "%s: no memory for %llu records", L->path, (unsigned long long)n);
        return -1;
    }
    uint8_t buf[64 * MSM_RECORD_BYTES];
    for (uint64_t i = 0; i < n;) {
        size_t m = (n - i) < 64 ? (size_t)(n - i) : 64;
        off_t off = (off_t)(MSM_LOG_HEADER + i * MSM_RECORD_BYTES);
        if (pread(fd, buf, m * MSM_RECORD_BYTES, off) != (ssize_t)(m * MSM_RECORD_BYTES)) {
            close(fd);
            return load_bad(L, err, errlen, "read error");
        }
        for (size_t j = 0; j < m; j++)
            msm_record_decode(&L->rec[i + j], buf + j * MSM_RECORD_BYTES);
        i += m;
    }
    close(fd);
    memcpy(L->hash, h + 16, 32);
    L->run_id = msm_get_u64(h + 48);
    L->n_samples = n;
    L->n = n;
    L->end = closed ? msm_get_u32(h + 64) : MSM_END_NONE; /* a killed run has no end */
    L->ended = 1;
    L->active = 1;
    msm_log_sha(L->rec, n, L->sha);
    if (closed && memcmp(L->sha, h + 80, 32) != 0)
        return load_bad(L, err, errlen, "records do not match the SHA-256 in its header");
    return 1;
}

void msm_log_discard(struct msm_log *L)
{
    if (L->path[0])
        unlink(L->path);
    msm_log_free(L);
}

/* ---------------------------------------------------------------- histogram */
void msm_hist_reset(struct msm_hist *h)
{
    for (unsigned i = 0; i < MSM_HIST_BINS; i++)
        atomic_store_explicit(&h->bin[i], 0, memory_order_relaxed);
    atomic_store_explicit(&h->count, 0, memory_order_relaxed);
    atomic_store_explicit(&h->max, 0, memory_order_relaxed);
}

static unsigned bin_of(uint32_t ns)
{
    uint32_t us = ns / 1000u;
    if (us < MSM_HIST_FINE)
        return us;
    uint32_t c = (us - MSM_HIST_FINE) / 100u;
    return c < MSM_HIST_COARSE ? MSM_HIST_FINE + c : MSM_HIST_BINS - 1;
}

/* upper edge of bin i, ns */
static uint32_t bin_top(unsigned i)
{
    if (i < MSM_HIST_FINE)
        return (i + 1u) * 1000u;
    if (i < MSM_HIST_BINS - 1)
        return (MSM_HIST_FINE + (i - MSM_HIST_FINE + 1u) * 100u) * 1000u;
    return UINT32_MAX;
}

void msm_hist_add(struct msm_hist *h, uint32_t ns)
{
    /* one writer: load + store is enough and avoids a locked instruction per tick */
    unsigned b = bin_of(ns);
    atomic_store_explicit(&h->bin[b], atomic_load_explicit(&h->bin[b], memory_order_relaxed) + 1,
                          memory_order_relaxed);
    atomic_store_explicit(&h->count, atomic_load_explicit(&h->count, memory_order_relaxed) + 1,
                          memory_order_relaxed);
    if (ns > atomic_load_explicit(&h->max, memory_order_relaxed))
        atomic_store_explicit(&h->max, ns, memory_order_relaxed);
}

uint32_t msm_hist_max(struct msm_hist *h)
{
    return (uint32_t)atomic_load_explicit(&h->max, memory_order_relaxed);
}

uint32_t msm_hist_quantile(struct msm_hist *h, double p)
{
    uint64_t total = 0;
    for (unsigned i = 0; i < MSM_HIST_BINS; i++)
        total += atomic_load_explicit(&h->bin[i], memory_order_relaxed);
    if (total == 0)
        return 0;
    if (!(p > 0.0))
        p = 0.0;
    if (p > 1.0)
        p = 1.0;
    /* the smallest bin whose cumulative count reaches ceil(p * total) */
    double want_d = p * (double)total;
    uint64_t want = (uint64_t)want_d;
    if ((double)want < want_d)
        want++;
    if (want == 0)
        want = 1;
    uint64_t cum = 0;
    uint32_t mx = msm_hist_max(h);
    for (unsigned i = 0; i < MSM_HIST_BINS; i++) {
        cum += atomic_load_explicit(&h->bin[i], memory_order_relaxed);
        if (cum >= want) {
            uint32_t top = bin_top(i);
            return top < mx ? top : mx;
        }
    }
    return mx;
}
