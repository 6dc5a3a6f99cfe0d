/* the SPSC ring (wrap-around, two threads), the latency histogram, the log file */
#include <fcntl.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "check.h"
#include "log.h"
#include "proto.h"

static struct msm_ring q;
#define N_THREADED 300000u

static void *producer(void *arg)
{
    (void)arg;
    for (uint64_t k = 0; k < N_THREADED;) {
        struct msm_record r = {.k = k, .u = (double)k};
        if (msm_ring_push(&q, &r) == 0)
            k++;
    }
    return NULL;
}

static struct msm_record rec(uint64_t k)
{
    struct msm_record r;
    memset(&r, 0, sizeof r);
    r.k = k;
    r.r = (double)k * 0.5;
    r.u = (double)k;
    r.flags = (uint32_t)(k & 15);
    r.wake_ns = (uint32_t)k;
    return r;
}

int main(void)
{
    /* ring: capacity rounds up to a power of two; full is refused; wraps in order */
    CHECK(msm_ring_init(&q, 5) == 0);
    CHECK(q.mask == 7);
    struct msm_record r, out[16];
    int ok = 1;
    for (uint64_t k = 0; k < 8; k++) {
        r = rec(k);
        ok &= msm_ring_push(&q, &r) == 0;
    }
    CHECK(ok);
    r = rec(8);
    CHECK(msm_ring_push(&q, &r) == -1);
    CHECK(msm_ring_count(&q) == 8);
    CHECK(msm_ring_pop(&q, out, 3) == 3 && out[0].k == 0 && out[2].k == 2);
    uint64_t next_in = 8, next_out = 3;
    int order = 1;
    for (int round = 0; round < 1000; round++) { /* many wrap-arounds */
        size_t room = 8 - msm_ring_count(&q);
        for (size_t i = 0; i < room; i++) {
            r = rec(next_in++);
            order &= msm_ring_push(&q, &r) == 0;
        }
        size_t want = (size_t)(round % 8) + 1;
        size_t got = msm_ring_pop(&q, out, want);
        order &= got == want;
        for (size_t i = 0; i < got; i++)
            order &= out[i].k == next_out++ && out[i].u == (double)out[i].k;
    }
    CHECK(order);
    msm_ring_free(&q);

    /* two threads */
    CHECK(msm_ring_init(&q, 1024) == 0);
    pthread_t t;
    pthread_create(&t, NULL, producer, NULL);
    uint64_t expect = 0;
    int threaded = 1;
    while (expect < N_THREADED) {
        size_t got = msm_ring_pop(&q, out, 16);
        for (size_t i = 0; i < got; i++, expect++)
            threaded &= out[i].k == expect && out[i].u == (double)expect;
    }
    pthread_join(t, NULL);
    CHECK(threaded);
    CHECK(msm_ring_count(&q) == 0);
    msm_ring_free(&q);

    /* histogram: 1000 values 0..999 us */
    static struct msm_hist h;
    msm_hist_reset(&h);
    CHECK(msm_hist_quantile(&h, 0.5) == 0 && msm_hist_max(&h) == 0);
    for (uint32_t i = 0; i < 1000; i++)
        msm_hist_add(&h, i * 1000u + 500u);
    CHECK(msm_hist_quantile(&h, 0.5) == 500000u);  /* bin 499 ends at 500 us */
    CHECK(msm_hist_quantile(&h, 0.99) == 990000u);
    CHECK(msm_hist_max(&h) == 999500u);
    CHECK(msm_hist_quantile(&h, 1.0) == 999500u);  /* capped by the max */
    /* coarse bins and the overflow */
    msm_hist_reset(&h);
    for (int i = 0; i < 98; i++)
        msm_hist_add(&h, 10000u);          /* 10 us */
    msm_hist_add(&h, 5050000u);            /* 5.05 ms: the 5.0-5.1 ms bin */
    msm_hist_add(&h, 4000000000u);         /* 4 s: overflow */
    CHECK(msm_hist_quantile(&h, 0.5) == 11000u);
    CHECK(msm_hist_quantile(&h, 0.99) == 5100000u);
    CHECK(msm_hist_quantile(&h, 1.0) == 4000000000u);
    CHECK(msm_hist_max(&h) == 4000000000u);

    /* the log: write, finish, reload */
    char dir[] = "/tmp/msmlogtestXXXXXX", err[512];
    CHECK(mkdtemp(dir) != NULL);
    struct msm_log L, M;
    msm_log_clear(&L);
    msm_log_clear(&M);
    uint8_t hash[32];
    for (int i = 0; i < 32; i++)
        hash[i] = (uint8_t)(0xA0 + i);
    CHECK(msm_log_load(&M, dir, err, sizeof err) == 0); /* nothing there */
    CHECK(msm_log_alloc(&L, 100) == 0);
    CHECK(msm_log_open_file(&L, dir, hash, 77, err, sizeof err) == 0);
    struct msm_record many[120];
    for (uint64_t k = 0; k < 120; k++)
        many[k] = rec(k);
    CHECK(msm_log_append(&L, many, 60, err, sizeof err) == 0);
    CHECK(msm_log_append(&L, many + 60, 60, err, sizeof err) == 0); /* 20 beyond n_samples */
    CHECK(L.n == 100);
    CHECK(msm_log_finish(&L, MSM_END_COMPLETED) == 0);
    uint8_t sha[32];
    msm_log_sha(many, 100, sha);
    CHECK(memcmp(sha, L.sha, 32) == 0);
    CHECK(msm_log_load(&M, dir, err, sizeof err) == 1);
    CHECK(M.n == 100 && M.end == MSM_END_COMPLETED && M.run_id == 77 && M.active && M.ended);
    CHECK(memcmp(M.hash, hash, 32) == 0 && memcmp(M.sha, sha, 32) == 0);
    CHECK(memcmp(M.rec, many, 100 * sizeof *many) == 0);
    msm_log_free(&M);

    /* a killed target: records then a partial one, no finish */
    CHECK(msm_log_alloc(&L, 100) == 0);
    CHECK(msm_log_open_file(&L, dir, hash, 78, err, sizeof err) == 0);
    CHECK(msm_log_append(&L, many, 37, err, sizeof err) == 0);
    CHECK(write(L.fd, "partial record", 14) == 14);
    msm_log_free(&L); /* closes the file as a kill would */
    CHECK(msm_log_load(&M, dir, err, sizeof err) == 1);
    CHECK(M.n == 37 && M.end == MSM_END_NONE && M.run_id == 78);
    msm_log_sha(many, 37, sha);
    CHECK(memcmp(M.sha, sha, 32) == 0);
    CHECK(memcmp(M.rec, many, 37 * sizeof *many) == 0);
    /* DISCARD deletes it */
    msm_log_discard(&M);
    CHECK(msm_log_load(&M, dir, err, sizeof err) == 0);

    /* a foreign file is set aside, not loaded */
    char path[600];
    snprintf(path, sizeof path, "%s/%s", dir, MSM_LOG_FILE);
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0644);
    char junk[200];
    memset(junk, 'j', sizeof junk);
    CHECK(write(fd, junk, sizeof junk) == (ssize_t)sizeof junk);
    close(fd);
    CHECK(msm_log_load(&M, dir, err, sizeof err) == -1);
    CHECK(strstr(err, "not a version-1") != NULL);
    CHECK(msm_log_load(&M, dir, err, sizeof err) == 0);
    snprintf(path, sizeof path, "%s/%s.bad", dir, MSM_LOG_FILE);
    CHECK(unlink(path) == 0);
    CHECK(rmdir(dir) == 0);
    return DONE();
}
