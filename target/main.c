/* msmtarget: the real-time target daemon (docs/target.md).
 *
 * Two threads:
 *  - the loop thread (SCHED_FIFO 80, memory locked, where permitted) runs a started run
 *    tick by tick, paced by clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME). It never
 *    blocks on, allocates for, or waits for the network thread: what it needs is handed
 *    over through atomics (commands, the host's last-heard time, a staged SWAP) and what
 *    it produces goes out through a lock-free ring (records) and atomics (counters).
 *  - the network thread (this process's main thread) owns the UDP socket, the session,
 *    the upload, the parameter set, the log (memory and file) and the telemetry.
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netdb.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <openssl/evp.h>
#include <openssl/rand.h>

#include "config.h"
#include "io.h"
#include "log.h"
#include "msm.h"
#include "proto.h"
#include "selftest.h"

enum { ST_IDLE = 0, ST_STAGED = 1, ST_ARMED = 2, ST_RUNNING = 3, ST_ENDED = 4 };
enum { SW_FREE = 0, SW_FILLING = 1, SW_READY = 2, SW_APPLIED = 3 };

#define SESSION_TIMEOUT_NS 2000000000ull
#define TELEM_MAX 80u          /* records per TELEMETRY / FETCH reply */
#define TELEM_FLUSH_NS 1000000ull
#define TELEM_IDLE_NS 50000000ull /* a count-0 TELEMETRY this often while running */
#define RT_PRIORITY 80

static uint64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

static uint32_t sat32(uint64_t v) { return v > UINT32_MAX ? UINT32_MAX : (uint32_t)v; }

static void say(const char *fmt, ...)
{
    char line[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    fprintf(stderr, "msmtarget: %s\n", line);
}

static const char *const end_name[] = {"none", "COMPLETED", "STOPPED", "HOST_LOST",
                                       "OVERRUN", "DIVERGED", "IO_FAULT"};
static const char *const reason_name[] = {"OK", "VERSION", "FORMAT", "HASH", "TRUNCATED",
    "SIZE", "FS", "LIMITS", "NONFINITE", "LAYOUT", "RANGE", "STATE", "REPLAY", "PENDING",
    "SWAP", "PLANT"};
static const char *rname(int r)
{
    return r >= 0 && r < (int)(sizeof reason_name / sizeof *reason_name) ? reason_name[r] : "?";
}
static const char *ename(unsigned e)
{
    return e < sizeof end_name / sizeof *end_name ? end_name[e] : "?";
}

/* ------------------------------------------------------------------ shared state */
static struct {
    struct msm_config cfg;
    struct msm_io io;
    int have_io;
    struct msm_params params;    /* points into the upload buffer */
    struct msm_loop loop;
    int loop_ready;
    struct msm_ring ring;

    pthread_mutex_t mu;          /* only to park the idle loop thread */
    pthread_cond_t cv;
    int go;                      /* under mu: start the armed run */
    int thread_quit;             /* under mu: the loop thread returns */

    atomic_int state;
    atomic_uint end;
    atomic_int stop_req;         /* host STOP: ramp to 0 A, end STOPPED */
    atomic_int quit;             /* SIGINT/SIGTERM: 0 A now, end STOPPED */
    atomic_uint_least64_t last_host_ns; /* the session host's last authenticated datagram */
    uint64_t start_at;           /* written before go, read by the loop after (mutex) */

    atomic_uint_least64_t ticks, overruns, overrun_row_max, clamps, swaps_applied, swaps_late,
        drops;
    struct msm_hist wake, exec;

    /* SWAP staging: filled by the network thread (SW_FILLING), handed to the loop with a
     * release store of SW_READY, applied by the loop, handed back with SW_APPLIED */
    atomic_int swap_state;
    double *swap_vals;
    uint8_t *swap_mask;
    uint64_t swap_lo, swap_hi;   /* the marked index range [lo, hi) */
    uint64_t swap_at, swap_applied_at;
} S;

static volatile sig_atomic_t g_signal;
static void on_signal(int sig) { g_signal = sig; }

/* ------------------------------------------------------------------ the loop thread */

/* the deadline of tick k on the grid anchored at (anchor_t, anchor_k) */
static uint64_t deadline(uint64_t anchor_t, uint64_t anchor_k, double period_ns, uint64_t k)
{
    return anchor_t + (uint64_t)llround((double)(k - anchor_k) * period_ns);
}

static void sleep_until(uint64_t t)
{
    struct timespec ts = {(time_t)(t / 1000000000ull), (long)(t % 1000000000ull)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
        ;
}

static void run_one(void)
{
    const struct msm_params *p = &S.params;
    struct msm_loop *L = &S.loop;
    struct msm_io *io = &S.io;
    const double period = 1e9 / p->fs;
    const double step = p->ramp_rate / p->fs;      /* A per tick of the ramp */
    const uint64_t hb_ns = (uint64_t)(p->heartbeat_timeout * 1e9);
    uint64_t anchor_t = S.start_at, anchor_k = 0;
    uint64_t row = 0, pol_total = 0, pol_row = 0, row_max = 0, overruns = 0, clamps = 0;
    int ramping = 0;
    unsigned ramp_end = MSM_END_NONE, end = MSM_END_NONE;
    double ramp_u = 0.0, last_u = 0.0, h;
    struct msm_record rec;

    for (uint64_t k = 0; k < p->n_samples; k++) {
        uint64_t dl = deadline(anchor_t, anchor_k, period, k);
        sleep_until(dl);
        uint64_t t_wake = now_ns();
        uint32_t extra = 0;

        /* SWAP: the first tick at or after at_sample takes the staged values */
        if (atomic_load_explicit(&S.swap_state, memory_order_acquire) == SW_READY &&
            k >= S.swap_at) {
            for (uint64_t i = S.swap_lo; i < S.swap_hi; i++)
                if (S.swap_mask[i])
                    L->mpf[i] = S.swap_vals[i];
            S.swap_applied_at = k;
            extra |= MSM_FLAG_SWAP;
            atomic_fetch_add_explicit(&S.swaps_applied, 1, memory_order_relaxed);
            if (k > S.swap_at)
                atomic_fetch_add_explicit(&S.swaps_late, 1, memory_order_relaxed);
            atomic_store_explicit(&S.swap_state, SW_APPLIED, memory_order_release);
        }

        if (atomic_load_explicit(&S.quit, memory_order_relaxed)) {
            (void)io->write(io, 0.0, &h); /* the operator stops the target: 0 A now */
            end = MSM_END_STOPPED;
            break;
        }
        if (!ramping) {
            uint64_t last = atomic_load_explicit(&S.last_host_ns, memory_order_relaxed);
            if (atomic_load_explicit(&S.stop_req, memory_order_relaxed)) {
                ramping = 1;
                ramp_end = MSM_END_STOPPED;
            } else if (t_wake > last && t_wake - last > hb_ns) {
                ramping = 1;
                ramp_end = MSM_END_HOST_LOST;
            }
            ramp_u = last_u;
        }
        int e;
        if (ramping) {
            /* straight line to 0 A at ramp_rate, from the last commanded current */
            ramp_u = ramp_u > 0 ? fmax(0.0, ramp_u - step) : fmin(0.0, ramp_u + step);
            e = msm_loop_tick_current(L, io, k, ramp_u, &rec);
        } else {
            e = msm_loop_tick(L, io, k, &rec);
        }
        uint64_t t_done = now_ns();
        uint64_t next = deadline(anchor_t, anchor_k, period, k + 1);
        rec.flags |= extra;
        rec.wake_ns = sat32(t_wake > dl ? t_wake - dl : 0);
        rec.exec_ns = sat32(t_done - t_wake);
        int breach = 0;
        if (t_done > next) { /* overrun: this tick finished after the next deadline */
            /* every deadline it missed counts: a stall of many periods is that many
             * periods with the coil held at one current, whatever the re-anchoring below */
            uint64_t missed = 1 + (uint64_t)((double)(t_done - next) / period);
            rec.flags |= MSM_FLAG_OVERRUN;
            overruns += missed;
            row += missed;
            if (row > row_max)
                row_max = row;
            if (k >= p->overrun_ignore) {
                pol_total += missed;
                pol_row += missed;
                breach = (p->overrun_max_total && pol_total >= p->overrun_max_total) ||
                         (p->overrun_max_row && pol_row >= p->overrun_max_row);
            }
        } else {
            row = 0;
            pol_row = 0;
        }
        if (rec.flags & MSM_FLAG_CLAMPED)
            clamps++;
        msm_hist_add(&S.wake, rec.wake_ns);
        msm_hist_add(&S.exec, rec.exec_ns);
        atomic_store_explicit(&S.overruns, overruns, memory_order_relaxed);
        atomic_store_explicit(&S.overrun_row_max, row_max, memory_order_relaxed);
        atomic_store_explicit(&S.clamps, clamps, memory_order_relaxed);
        /* the ring holds >= 2 s of records: a full ring means the network thread has
         * stalled that long, and the log would no longer be lossless -> IO_FAULT */
        if (msm_ring_push(&S.ring, &rec) != 0) {
            atomic_fetch_add_explicit(&S.drops, 1, memory_order_relaxed);
            (void)io->write(io, 0.0, &h);
            end = MSM_END_IO_FAULT;
            break;
        }
        atomic_store_explicit(&S.ticks, k + 1, memory_order_release);
        if (e != MSM_END_NONE) { /* msm_loop_tick wrote 0 A already */
            end = (unsigned)e;
            break;
        }
        last_u = rec.u;
        if (breach) { /* the overrun policy disarms: 0 A at once, fault latched */
            (void)io->write(io, 0.0, &h);
            end = MSM_END_OVERRUN;
            break;
        }
        if (ramping && ramp_u == 0.0) {
            end = ramp_end;
            break;
        }
        /* Catch-up and re-anchoring: a late tick is never skipped (every k is computed in
         * order, and the record does not depend on timing). While less than one period
         * behind, the next tick keeps its deadline on the grid (it runs at once and the
         * grid is caught up). More than a period behind (a stall), the grid is re-anchored
         * at the finish time: the next tick runs now and the following ones every period
         * from there, instead of bursting through all missed deadlines (they were counted
         * above). */
        if (t_done > next + (uint64_t)period) {
            anchor_t = t_done;
            anchor_k = k + 1;
        }
    }
    if (end == MSM_END_NONE)
        end = ramping ? ramp_end : MSM_END_COMPLETED;
    io->close(io); /* 0 A */
    atomic_store_explicit(&S.end, end, memory_order_relaxed);
    /* release: every record pushed and counter stored is visible before ENDED */
    atomic_store_explicit(&S.state, ST_ENDED, memory_order_release);
}

static void *loop_main(void *arg)
{
    (void)arg;
    sigset_t all;
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, NULL); /* signals go to the network thread */
    /* 1 ns timer slack: a normal thread's default 50 us would add to every wake-up (a
     * SCHED_FIFO thread has none anyway; this matters with --no-rt) */
    (void)prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
    if (!S.cfg.no_rt) {
        struct sched_param sp = {.sched_priority = RT_PRIORITY};
        int r = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
        if (r != 0)
            say("loop thread: SCHED_FIFO %d not permitted (%s); running without real-time "
                "priority", RT_PRIORITY, strerror(r));
        else
            say("loop thread: SCHED_FIFO %d", RT_PRIORITY);
        /* pre-fault some stack, so the first ticks do not page-fault on it */
        volatile char stack[64 * 1024];
        for (size_t i = 0; i < sizeof stack; i += 4096)
            stack[i] = 0;
    }
    for (;;) {
        pthread_mutex_lock(&S.mu);
        while (!S.go && !S.thread_quit)
            pthread_cond_wait(&S.cv, &S.mu);
        int quit = S.thread_quit && !S.go;
        S.go = 0;
        pthread_mutex_unlock(&S.mu);
        if (quit)
            break;
        run_one();
    }
    return NULL;
}

/* ------------------------------------------------------------------ network thread */
struct peer {
    struct sockaddr_storage a;
    socklen_t len;
};

static int same_peer(const struct peer *x, const struct peer *y)
{
    return x->len == y->len && memcmp(&x->a, &y->a, x->len) == 0;
}

static void peer_str(const struct peer *p, char *out, size_t cap)
{
    char h[NI_MAXHOST], s[NI_MAXSERV];
    if (getnameinfo((const struct sockaddr *)&p->a, p->len, h, sizeof h, s, sizeof s,
                    NI_NUMERICHOST | NI_NUMERICSERV) != 0)
        snprintf(out, cap, "?");
    else
        snprintf(out, cap, strchr(h, ':') ? "[%s]:%s" : "%s:%s", h, s);
}

enum { DROP_SESSION = MSM_DEC_COUNT, DROP_SEQ, DROP_KIND, DROP_COUNT };

static struct {
    int fd;
    uint8_t key[MSM_KEY_MAX];
    size_t keylen;
    uint64_t dropped[DROP_COUNT];
    /* the session */
    int live;
    struct peer host;
    uint32_t id, seq_in, seq_out;
    uint64_t host_nonce, target_nonce;
    uint8_t ctx[MSM_PROTO_CTX];
    int plain;                   /* dedicated-link profile: TELEMETRY_PLAIN */
    uint64_t last_ns;
    /* HELLO nonces seen (replay) */
    uint64_t seen[4096];
    size_t n_seen, seen_next;
    /* senders whose first MAC failure was logged */
    struct peer macbad[32];
    size_t n_macbad;
    /* the upload */
    uint8_t *up;
    uint8_t up_hash[32];
    uint64_t up_total, up_recv;
    int up_verified;
    uint8_t armed_hash[32];
    /* the run */
    int run_on;                  /* started, not yet finalized */
    struct msm_log log;
    uint64_t runs_done;
    uint64_t last_overruns, last_overrun_say;
    /* SWAP bookkeeping (network side) */
    uint32_t swap_id;
    uint16_t swap_parts;
    uint32_t swap_got;
    uint8_t swap_part_seen[65536 / 8];
    /* telemetry */
    struct msm_record tel[TELEM_MAX];
    size_t n_tel;
    uint64_t tel_last;
    uint8_t out[MSM_PROTO_MAX_DGRAM];
} N;

static void send_to(const struct peer *to, uint8_t kind, uint32_t session, uint32_t seq,
                    const uint8_t *payload, size_t n, int mac)
{
    size_t len = msm_proto_encode(N.out, sizeof N.out, mac ? N.key : NULL, N.keylen, N.ctx,
                                  kind, session, seq, payload, n);
    if (len)
        (void)sendto(N.fd, N.out, len, MSG_DONTWAIT, (const struct sockaddr *)&to->a, to->len);
}

static void session_end(const char *why)
{
    if (!N.live)
        return;
    char who[128];
    peer_str(&N.host, who, sizeof who);
    say("session %08x with %s ended (%s)", N.id, who, why);
    N.live = 0;
}

/* REPLY: u8 kind, u8 status, u16 reason, u32 request seq, u32 detail, u32 0, data */
static void reply(uint8_t req_kind, uint32_t req_seq, int status, int reason, uint32_t detail,
                  const uint8_t *data, size_t n)
{
    uint8_t p[MSM_PROTO_MAX_PAYLOAD];
    if (n > sizeof p - 16)
        return;
    p[0] = req_kind;
    p[1] = (uint8_t)status;
    msm_put_u16(p + 2, (uint16_t)reason);
    msm_put_u32(p + 4, req_seq);
    msm_put_u32(p + 8, detail);
    msm_put_u32(p + 12, 0);
    if (n)
        memcpy(p + 16, data, n);
    send_to(&N.host, MSM_K_REPLY, N.id, ++N.seq_out, p, 16 + n, 1);
}

static const char *const kind_name[] = {"?", "HELLO", "WELCOME", "UPLOAD", "ARM", "START",
    "STOP", "STATUS", "SWAP", "FETCH", "LOGINFO", "DISCARD", "HEARTBEAT", "BYE"};

static void refuse(uint8_t kind, uint32_t seq, int reason, uint32_t detail)
{
    say("refused %s: %s%s", kind < 14 ? kind_name[kind] : "?", rname(reason),
        detail ? " (field detail follows)" : "");
    if (detail)
        say("  detail: %s %u", detail >= 100 ? "array" : "field", detail >= 100 ? detail - 100 : detail);
    reply(kind, seq, 1, reason, detail, NULL, 0);
}

static void ok_u64(uint8_t kind, uint32_t seq, uint64_t v)
{
    uint8_t d[8];
    msm_put_u64(d, v);
    reply(kind, seq, 0, 0, 0, d, 8);
}

static void sha256(const uint8_t *p, size_t n, uint8_t out[32])
{
    unsigned int len = 0;
    if (EVP_Digest(p, n, out, &len, EVP_sha256(), NULL) != 1)
        memset(out, 0, 32);
}

/* free what ARM allocated (the loop thread is idle) */
static void disarm(void)
{
    if (S.loop_ready) {
        msm_loop_free(&S.loop);
        S.loop_ready = 0;
    }
    msm_ring_free(&S.ring);
    free(S.swap_vals);
    free(S.swap_mask);
    S.swap_vals = NULL;
    S.swap_mask = NULL;
    atomic_store(&S.swap_state, SW_FREE);
}

static void welcome(const struct peer *to, int status, int reason, uint64_t host_nonce,
                    uint32_t seq)
{
    uint8_t p[24 + 120];
    memset(p, 0, sizeof p);
    p[0] = (uint8_t)status;
    msm_put_u16(p + 2, (uint16_t)reason);
    size_t n = 24;
    if (status == 0) {
        msm_put_u32(p + 4, N.id);
        msm_put_u64(p + 16, N.target_nonce);
        const struct msm_bounds *b = &S.cfg.b;
        uint8_t *q = p + 24;
        msm_put_f64(q, b->rated_lo);
        msm_put_f64(q + 8, b->rated_hi);
        msm_put_f64(q + 16, b->fs_min);
        msm_put_f64(q + 24, b->fs_max);
        msm_put_u64(q + 32, b->max_samples);
        msm_put_u64(q + 40, b->max_set_bytes);
        msm_put_f64(q + 48, b->heartbeat_min);
        msm_put_f64(q + 56, b->heartbeat_max);
        msm_put_u32(q + 64, strcmp(S.cfg.io, "comedi") == 0 ? 1u : 0u);
        int pend = N.log.active;
        msm_put_u32(q + 68, pend ? 1u : 0u);
        if (pend) {
            memcpy(q + 72, N.log.hash, 32);
            msm_put_u64(q + 104, N.log.n);
            msm_put_u32(q + 112, N.run_on ? MSM_END_NONE : N.log.end);
        }
        n += 120;
    }
    msm_put_u64(p + 8, host_nonce);
    send_to(to, MSM_K_WELCOME, 0, seq, p, n, 1);
}

static int nonce_seen(uint64_t n)
{
    for (size_t i = 0; i < N.n_seen; i++)
        if (N.seen[i] == n)
            return 1;
    N.seen[N.seen_next] = n;
    N.seen_next = (N.seen_next + 1) % (sizeof N.seen / sizeof *N.seen);
    if (N.n_seen < sizeof N.seen / sizeof *N.seen)
        N.n_seen++;
    return 0;
}

static void on_hello(const struct peer *from, const struct msm_hdr *h, const uint8_t *p)
{
    char who[128];
    peer_str(from, who, sizeof who);
    if (h->length != 16 || h->session != 0) {
        N.dropped[DROP_KIND]++;
        return;
    }
    uint64_t hn = msm_get_u64(p);
    uint8_t profile = p[8];
    if (nonce_seen(hn)) {
        say("HELLO from %s refused: REPLAY (nonce seen before)", who);
        welcome(from, 1, MSM_R_REPLAY, hn, 0);
        return;
    }
    if (profile > 1) {
        say("HELLO from %s refused: RANGE (profile %u)", who, profile);
        welcome(from, 1, MSM_R_RANGE, hn, 0);
        return;
    }
    if (N.live && !same_peer(from, &N.host)) {
        char cur[128];
        peer_str(&N.host, cur, sizeof cur);
        say("HELLO from %s: BUSY (session %08x with %s)", who, N.id, cur);
        welcome(from, 2, 0, hn, 0);
        return;
    }
    if (N.live)
        session_end("the same host said HELLO again");
    uint8_t rnd[12];
    do {
        if (RAND_bytes(rnd, sizeof rnd) != 1) {
            say("RAND_bytes failed: HELLO from %s not answered", who);
            return;
        }
        N.id = msm_get_u32(rnd);
    } while (N.id == 0);
    N.target_nonce = msm_get_u64(rnd + 4);
    N.host_nonce = hn;
    msm_proto_context(N.ctx, hn, N.target_nonce);
    N.host = *from;
    N.live = 1;
    N.seq_in = 0;
    N.seq_out = 0;
    N.plain = profile == 1;
    N.last_ns = now_ns();
    atomic_store(&S.last_host_ns, N.last_ns);
    say("HELLO from %s: session %08x (%s)%s", who, N.id,
        N.plain ? "dedicated-link" : "authenticated",
        N.log.active ? ", a log is pending" : "");
    welcome(from, 0, 0, hn, ++N.seq_out);
}

static void on_upload(uint32_t seq, const uint8_t *p, size_t n)
{
    int st = atomic_load(&S.state);
    if (n < 48)
        return refuse(MSM_K_UPLOAD, seq, MSM_R_FORMAT, 0);
    const uint8_t *hash = p;
    uint64_t total = msm_get_u64(p + 32), off = msm_get_u64(p + 40);
    const uint8_t *data = p + 48;
    size_t dlen = n - 48;
    if (N.log.active)
        return refuse(MSM_K_UPLOAD, seq, MSM_R_PENDING, 0);
    if (st == ST_ARMED || st == ST_RUNNING)
        return refuse(MSM_K_UPLOAD, seq, MSM_R_STATE, 0);
    if (total > S.cfg.b.max_set_bytes) /* before any allocation */
        return refuse(MSM_K_UPLOAD, seq, MSM_R_SIZE, 0);
    if (total < MSM_SET_HEADER || total % 8)
        return refuse(MSM_K_UPLOAD, seq, MSM_R_FORMAT, 0);
    if (off > total || dlen > total - off)
        return refuse(MSM_K_UPLOAD, seq, MSM_R_RANGE, 0);
    if (!N.up || memcmp(hash, N.up_hash, 32) != 0 || total != N.up_total) {
        /* a new set: the staging buffer is allocated at its first chunk */
        free(N.up);
        N.up = malloc((size_t)total); /* malloc's alignment covers the set's 8-byte one */
        N.up_verified = 0;
        N.up_recv = 0;
        atomic_store(&S.state, ST_IDLE);
        if (!N.up) {
            N.up_total = 0;
            return refuse(MSM_K_UPLOAD, seq, MSM_R_SIZE, 0);
        }
        memcpy(N.up_hash, hash, 32);
        N.up_total = total;
    }
    /* contiguous from 0 only: a chunk past the gap is ignored and the reply tells the host
     * where to resume */
    if (off <= N.up_recv && !N.up_verified) {
        memcpy(N.up + off, data, dlen);
        if (off + dlen > N.up_recv)
            N.up_recv = off + dlen;
        if (N.up_recv == N.up_total) {
            uint8_t got[32];
            sha256(N.up, (size_t)N.up_total, got);
            if (memcmp(got, N.up_hash, 32) == 0) {
                N.up_verified = 1;
                atomic_store(&S.state, ST_STAGED);
                say("set uploaded: %llu bytes", (unsigned long long)N.up_total);
            }
        }
    }
    ok_u64(MSM_K_UPLOAD, seq, N.up_recv);
}

static void on_arm(uint32_t seq, const uint8_t *p, size_t n)
{
    int st = atomic_load(&S.state);
    if (n != 32)
        return refuse(MSM_K_ARM, seq, MSM_R_FORMAT, 0);
    if (st == ST_ARMED && memcmp(p, N.armed_hash, 32) == 0)
        return ok_u64(MSM_K_ARM, seq, S.params.n_samples); /* a retransmission */
    if (N.log.active)
        return refuse(MSM_K_ARM, seq, MSM_R_PENDING, 0);
    if (st == ST_ARMED || st == ST_RUNNING)
        return refuse(MSM_K_ARM, seq, MSM_R_STATE, 0);
    if (!N.up || memcmp(p, N.up_hash, 32) != 0 || N.up_recv < N.up_total)
        return refuse(MSM_K_ARM, seq, MSM_R_TRUNCATED, 0);
    uint8_t got[32];
    sha256(N.up, (size_t)N.up_total, got);
    if (memcmp(got, p, 32) != 0)
        return refuse(MSM_K_ARM, seq, MSM_R_HASH, 0);
    uint32_t field = 0;
    int r = msm_params_parse(N.up, (size_t)N.up_total, &S.cfg.b, &S.params, &field);
    if (r != MSM_OK)
        return refuse(MSM_K_ARM, seq, r, field);
    r = S.io.open(&S.io, &S.params);
    if (r != MSM_OK)
        return refuse(MSM_K_ARM, seq, r, 0);
    /* everything the run needs, allocated now: the loop allocates nothing */
    uint64_t ring_cap = (uint64_t)ceil(2.0 * S.params.fs); /* >= 2 s of records */
    if (ring_cap > S.params.n_samples)
        ring_cap = S.params.n_samples;
    disarm();
    if (msm_loop_init(&S.loop, &S.params, &S.cfg.b) != 0 ||
        (S.loop_ready = 1, msm_ring_init(&S.ring, (size_t)ring_cap + 1) != 0) ||
        msm_log_alloc(&N.log, S.params.n_samples) != 0 ||
        !(S.swap_vals = calloc(S.params.n_mpf ? S.params.n_mpf : 1, sizeof(double))) ||
        !(S.swap_mask = calloc(S.params.n_mpf ? S.params.n_mpf : 1, 1))) {
        disarm();
        msm_log_free(&N.log);
        S.io.close(&S.io);
        return refuse(MSM_K_ARM, seq, MSM_R_SIZE, 0);
    }
    memcpy(N.armed_hash, p, 32);
    N.swap_id = 0;
    atomic_store(&S.state, ST_ARMED);
    say("armed: run_id %llu, %llu samples at %g Hz", (unsigned long long)S.params.run_id,
        (unsigned long long)S.params.n_samples, S.params.fs);
    ok_u64(MSM_K_ARM, seq, S.params.n_samples);
}

static void on_start(uint32_t seq, const uint8_t *p, size_t n)
{
    int st = atomic_load(&S.state);
    if (n != 32)
        return refuse(MSM_K_START, seq, MSM_R_FORMAT, 0);
    if ((st == ST_RUNNING || st == ST_ENDED) && N.log.active && S.start_at &&
        memcmp(p, N.log.hash, 32) == 0)
        return ok_u64(MSM_K_START, seq, S.start_at); /* a retransmission */
    if (st != ST_ARMED || memcmp(p, N.armed_hash, 32) != 0)
        return refuse(MSM_K_START, seq, N.log.active ? MSM_R_PENDING : MSM_R_STATE, 0);
    char err[512];
    if (msm_log_open_file(&N.log, S.cfg.log_dir, p, S.params.run_id, err, sizeof err) != 0)
        say("log file: %s; the log is kept in memory only", err);
    atomic_store(&S.ticks, 0);
    atomic_store(&S.overruns, 0);
    atomic_store(&S.overrun_row_max, 0);
    atomic_store(&S.clamps, 0);
    atomic_store(&S.swaps_applied, 0);
    atomic_store(&S.swaps_late, 0);
    atomic_store(&S.drops, 0);
    atomic_store(&S.end, MSM_END_NONE);
    atomic_store(&S.stop_req, 0);
    msm_hist_reset(&S.wake);
    msm_hist_reset(&S.exec);
    N.last_overruns = 0;
    N.n_tel = 0;
    N.tel_last = now_ns();
    atomic_store(&S.last_host_ns, now_ns());
    atomic_store(&S.state, ST_RUNNING);
    N.run_on = 1;
    pthread_mutex_lock(&S.mu);
    S.start_at = now_ns() + 1000000; /* the first deadline: 1 ms from now */
    S.go = 1;
    pthread_cond_signal(&S.cv);
    pthread_mutex_unlock(&S.mu);
    say("run start: run_id %llu, %llu samples at %g Hz", (unsigned long long)S.params.run_id,
        (unsigned long long)S.params.n_samples, S.params.fs);
    ok_u64(MSM_K_START, seq, S.start_at);
}

static void on_stop(uint32_t seq, size_t n)
{
    if (n != 8)
        return refuse(MSM_K_STOP, seq, MSM_R_FORMAT, 0);
    int st = atomic_load(&S.state);
    if (st == ST_RUNNING) {
        atomic_store(&S.stop_req, 1);
        say("STOP: ramping to 0 A");
    } else if (st == ST_ARMED) {
        S.io.close(&S.io);
        disarm();
        msm_log_free(&N.log);
        atomic_store(&S.state, N.up_verified ? ST_STAGED : ST_IDLE);
        say("STOP: disarmed");
    }
    reply(MSM_K_STOP, seq, 0, 0, 0, NULL, 0);
}

static void on_status(uint32_t seq)
{
    uint8_t d[88];
    uint32_t st = (uint32_t)atomic_load(&S.state);
    /* the loop thread has ended the run, but this thread has not yet drained its last
     * records into the log and closed it: still running, as far as the host can tell */
    if (st == ST_ENDED && N.run_on)
        st = ST_RUNNING;
    msm_put_u32(d, st);
    msm_put_u32(d + 4, N.run_on ? MSM_END_NONE
                                : (N.log.active ? N.log.end : atomic_load(&S.end)));
    msm_put_u64(d + 8, atomic_load(&S.ticks));
    msm_put_u64(d + 16, N.log.n);
    msm_put_u64(d + 24, atomic_load(&S.overruns));
    msm_put_u64(d + 32, atomic_load(&S.overrun_row_max));
    msm_put_u64(d + 40, atomic_load(&S.clamps));
    msm_put_u64(d + 48, atomic_load(&S.swaps_applied));
    msm_put_u64(d + 56, atomic_load(&S.swaps_late));
    msm_put_u32(d + 64, msm_hist_quantile(&S.wake, 0.5));
    msm_put_u32(d + 68, msm_hist_quantile(&S.wake, 0.99));
    msm_put_u32(d + 72, msm_hist_max(&S.wake));
    msm_put_u32(d + 76, msm_hist_quantile(&S.exec, 0.5));
    msm_put_u32(d + 80, msm_hist_quantile(&S.exec, 0.99));
    msm_put_u32(d + 84, msm_hist_max(&S.exec));
    reply(MSM_K_STATUS, seq, 0, 0, 0, d, sizeof d);
}

/* SWAP: u32 swap_id, u16 part, u16 parts, u32 mpf_index, u32 count, u64 at_sample (24
 * bytes), then count f64 */
static void on_swap(uint32_t seq, const uint8_t *p, size_t n)
{
    if (n < 24)
        return refuse(MSM_K_SWAP, seq, MSM_R_FORMAT, 0);
    uint32_t id = msm_get_u32(p);
    uint16_t part = msm_get_u16(p + 4), parts = msm_get_u16(p + 6);
    uint64_t idx = msm_get_u32(p + 8), count = msm_get_u32(p + 12), at = msm_get_u64(p + 16);
    if (n != 24 + 8 * count)
        return refuse(MSM_K_SWAP, seq, MSM_R_FORMAT, 0);
    int st = atomic_load(&S.state);
    if (st != ST_ARMED && st != ST_RUNNING)
        return refuse(MSM_K_SWAP, seq, MSM_R_STATE, 0);
    if (parts == 0 || part >= parts)
        return refuse(MSM_K_SWAP, seq, MSM_R_FORMAT, 0);
    if (at >= S.params.n_samples)
        return refuse(MSM_K_SWAP, seq, MSM_R_RANGE, 0);
    if (idx + count > S.params.n_mpf)
        return refuse(MSM_K_SWAP, seq, MSM_R_SWAP, 0);
    for (uint64_t i = 0; i < count; i++)
        if (!isfinite(msm_get_f64(p + 24 + 8 * i)))
            return refuse(MSM_K_SWAP, seq, MSM_R_SWAP, 0);
    int sw = atomic_load_explicit(&S.swap_state, memory_order_acquire);
    if (sw == SW_READY)
        return id == N.swap_id ? ok_u64(MSM_K_SWAP, seq, 0)
                               : refuse(MSM_K_SWAP, seq, MSM_R_SWAP, 0);
    if (sw == SW_APPLIED && id == N.swap_id)
        return ok_u64(MSM_K_SWAP, seq, S.swap_applied_at);
    if (sw == SW_APPLIED || sw == SW_FREE || (sw == SW_FILLING && id != N.swap_id)) {
        /* a new swap (a half-received one with another id is given up) */
        N.swap_id = id;
        N.swap_parts = parts;
        N.swap_got = 0;
        memset(N.swap_part_seen, 0, sizeof N.swap_part_seen);
        memset(S.swap_mask, 0, S.params.n_mpf ? S.params.n_mpf : 1);
        S.swap_lo = S.params.n_mpf;
        S.swap_hi = 0;
        atomic_store_explicit(&S.swap_state, SW_FILLING, memory_order_relaxed);
    }
    if (parts != N.swap_parts)
        return refuse(MSM_K_SWAP, seq, MSM_R_FORMAT, 0);
    for (uint64_t i = 0; i < count; i++) {
        S.swap_vals[idx + i] = msm_get_f64(p + 24 + 8 * i);
        S.swap_mask[idx + i] = 1;
    }
    if (count) {
        if (idx < S.swap_lo)
            S.swap_lo = idx;
        if (idx + count > S.swap_hi)
            S.swap_hi = idx + count;
    }
    if (!(N.swap_part_seen[part / 8] & (1u << (part % 8)))) {
        N.swap_part_seen[part / 8] |= (uint8_t)(1u << (part % 8));
        N.swap_got++;
    }
    if (N.swap_got == N.swap_parts) {
        S.swap_at = at;
        if (S.swap_lo > S.swap_hi)
            S.swap_lo = S.swap_hi;
        /* release: values, mask, range and at_sample are visible before READY */
        atomic_store_explicit(&S.swap_state, SW_READY, memory_order_release);
    }
    ok_u64(MSM_K_SWAP, seq, 0);
}

static void on_fetch(uint32_t seq, const uint8_t *p, size_t n)
{
    if (n != 16)
        return refuse(MSM_K_FETCH, seq, MSM_R_FORMAT, 0);
    uint64_t first = msm_get_u64(p);
    uint64_t max = msm_get_u32(p + 8);
    uint64_t have = first < N.log.n ? N.log.n - first : 0;
    uint64_t count = have < max ? have : max;
    if (count > TELEM_MAX)
        count = TELEM_MAX;
    uint8_t d[16 + TELEM_MAX * MSM_RECORD_BYTES];
    msm_put_u64(d, first);
    msm_put_u32(d + 8, (uint32_t)count);
    msm_put_u32(d + 12, 0);
    for (uint64_t i = 0; i < count; i++)
        msm_record_encode(d + 16 + i * MSM_RECORD_BYTES, &N.log.rec[first + i]);
    reply(MSM_K_FETCH, seq, 0, 0, 0, d, 16 + (size_t)count * MSM_RECORD_BYTES);
}

static void on_loginfo(uint32_t seq)
{
    uint8_t d[88];
    memset(d, 0, sizeof d);
    if (N.log.active) {
        memcpy(d, N.log.hash, 32);
        msm_put_u64(d + 32, N.log.n);
        msm_put_u32(d + 40, N.run_on ? MSM_END_NONE : N.log.end);
        if (N.log.ended && !N.run_on)
            memcpy(d + 48, N.log.sha, 32);
        msm_put_u64(d + 80, N.log.run_id);
    }
    reply(MSM_K_LOGINFO, seq, 0, 0, 0, d, sizeof d);
}

static void on_discard(uint32_t seq, const uint8_t *p, size_t n)
{
    if (n != 32)
        return refuse(MSM_K_DISCARD, seq, MSM_R_FORMAT, 0);
    if (N.run_on)
        return refuse(MSM_K_DISCARD, seq, MSM_R_STATE, 0);
    if (N.log.active) {
        if (memcmp(p, N.log.hash, 32) != 0)
            return refuse(MSM_K_DISCARD, seq, MSM_R_HASH, 0);
        say("log discarded (%llu records)", (unsigned long long)N.log.n);
        msm_log_discard(&N.log);
        disarm();
        atomic_store(&S.state, N.up_verified ? ST_STAGED : ST_IDLE);
        atomic_store(&S.end, MSM_END_NONE);
        atomic_store(&S.ticks, 0);
    }
    reply(MSM_K_DISCARD, seq, 0, 0, 0, NULL, 0);
}

static int mac_logged(const struct peer *from)
{
    for (size_t i = 0; i < N.n_macbad; i++)
        if (same_peer(from, &N.macbad[i]))
            return 1;
    if (N.n_macbad < sizeof N.macbad / sizeof *N.macbad)
        N.macbad[N.n_macbad++] = *from;
    return 0;
}

static void on_datagram(const uint8_t *buf, size_t len, const struct peer *from)
{
    struct msm_hdr h;
    int r = msm_proto_peek(buf, len, 1, &h);
    if (r == MSM_DEC_OK) {
        int for_session = N.live && !msm_kind_zero_ctx(h.kind) && h.session == N.id &&
                          same_peer(from, &N.host);
        if (!msm_kind_zero_ctx(h.kind) && !for_session) {
            N.dropped[DROP_SESSION]++;
            return;
        }
        r = msm_proto_decode(buf, len, N.key, N.keylen, N.ctx, &h);
    }
    if (r != MSM_DEC_OK) {
        N.dropped[r]++;
        if (r == MSM_DEC_MAC && !mac_logged(from)) {
            char who[128];
            peer_str(from, who, sizeof who);
            say("MAC failure from %s (first from this sender; further ones only counted)", who);
        } else if (r == MSM_DEC_VERSION && N.dropped[r] == 1) {
            char who[128];
            peer_str(from, who, sizeof who);
            say("protocol v%u datagram from %s refused: VERSION (this target speaks v3)",
                len > 4 ? buf[4] : 0, who);
        }
        return;
    }
    const uint8_t *p = buf + MSM_PROTO_HDR;
    if (h.kind == MSM_K_HELLO)
        return on_hello(from, &h, p);
    if (h.kind == MSM_K_WELCOME) {
        N.dropped[DROP_KIND]++;
        return;
    }
    if (h.seq <= N.seq_in) { /* a replay or a late duplicate */
        N.dropped[DROP_SEQ]++;
        return;
    }
    N.seq_in = h.seq;
    N.last_ns = now_ns();
    atomic_store_explicit(&S.last_host_ns, N.last_ns, memory_order_relaxed);
    size_t n = h.length;
    switch (h.kind) {
    case MSM_K_UPLOAD: on_upload(h.seq, p, n); break;
    case MSM_K_ARM: on_arm(h.seq, p, n); break;
    case MSM_K_START: on_start(h.seq, p, n); break;
    case MSM_K_STOP: on_stop(h.seq, n); break;
    case MSM_K_STATUS: on_status(h.seq); break;
    case MSM_K_SWAP: on_swap(h.seq, p, n); break;
    case MSM_K_FETCH: on_fetch(h.seq, p, n); break;
    case MSM_K_LOGINFO: on_loginfo(h.seq); break;
    case MSM_K_DISCARD: on_discard(h.seq, p, n); break;
    case MSM_K_HEARTBEAT: break; /* not answered: its arrival is the point */
    case MSM_K_BYE:
        reply(MSM_K_BYE, h.seq, 0, 0, 0, NULL, 0);
        session_end("BYE");
        break;
    default: N.dropped[DROP_KIND]++; break;
    }
}

/* TELEMETRY: u32 state, u32 count, u64 ticks, u64 records, count records */
static void telemetry_flush(int force)
{
    uint64_t t = now_ns();
    if (!N.live) {
        N.n_tel = 0;
        return;
    }
    if (!force && N.n_tel < TELEM_MAX &&
        !(N.n_tel && t - N.tel_last >= TELEM_FLUSH_NS) && t - N.tel_last < TELEM_IDLE_NS)
        return;
    uint8_t d[24 + TELEM_MAX * MSM_RECORD_BYTES];
    msm_put_u32(d, (uint32_t)atomic_load(&S.state));
    msm_put_u32(d + 4, (uint32_t)N.n_tel);
    msm_put_u64(d + 8, atomic_load(&S.ticks));
    msm_put_u64(d + 16, N.log.n);
    for (size_t i = 0; i < N.n_tel; i++)
        msm_record_encode(d + 24 + i * MSM_RECORD_BYTES, &N.tel[i]);
    if (N.plain)
        send_to(&N.host, MSM_K_TELEMETRY_PLAIN, N.id, ++N.seq_out, d,
                24 + N.n_tel * MSM_RECORD_BYTES, 0);
    else
        send_to(&N.host, MSM_K_TELEMETRY, N.id, ++N.seq_out, d,
                24 + N.n_tel * MSM_RECORD_BYTES, 1);
    N.n_tel = 0;
    N.tel_last = t;
}

static void drain_ring(void)
{
    struct msm_record buf[256];
    size_t got;
    uint64_t every = S.params.telemetry_every ? S.params.telemetry_every : 1;
    while ((got = msm_ring_pop(&S.ring, buf, 256)) > 0) {
        char err[512];
        if (msm_log_append(&N.log, buf, got, err, sizeof err) != 0)
            say("log file: %s", err);
        for (size_t i = 0; i < got; i++) {
            if (buf[i].k % every == 0) {
                N.tel[N.n_tel++] = buf[i];
                if (N.n_tel == TELEM_MAX)
                    telemetry_flush(1);
            }
        }
    }
}

static int service_run(void)
{
    if (!N.run_on)
        return 0;
    int st = atomic_load_explicit(&S.state, memory_order_acquire);
    drain_ring();
    uint64_t ov = atomic_load(&S.overruns);
    uint64_t t = now_ns();
    if (ov != N.last_overruns && t - N.last_overrun_say > 1000000000ull) {
        say("overruns: %llu so far (longest row %llu)", (unsigned long long)ov,
            (unsigned long long)atomic_load(&S.overrun_row_max));
        N.last_overruns = ov;
        N.last_overrun_say = t;
    }
    if (st != ST_ENDED) {
        telemetry_flush(0);
        return 0;
    }
    drain_ring(); /* everything pushed before ENDED */
    unsigned end = atomic_load(&S.end);
    N.run_on = 0;
    if (msm_log_finish(&N.log, end) != 0)
        say("log file: finishing %s failed: %s", N.log.path, strerror(errno));
    telemetry_flush(1);
    say("run end: %s; %llu ticks, %llu records, overruns %llu (row %llu), clamps %llu, swaps "
        "%llu (late %llu), ring drops %llu; wake p50/p99/max %u/%u/%u ns, exec %u/%u/%u ns; "
        "dropped datagrams: short %llu long %llu magic %llu version %llu mac %llu session %llu "
        "seq %llu kind %llu",
        ename(end), (unsigned long long)atomic_load(&S.ticks), (unsigned long long)N.log.n,
        (unsigned long long)atomic_load(&S.overruns),
        (unsigned long long)atomic_load(&S.overrun_row_max),
        (unsigned long long)atomic_load(&S.clamps),
        (unsigned long long)atomic_load(&S.swaps_applied),
        (unsigned long long)atomic_load(&S.swaps_late), (unsigned long long)atomic_load(&S.drops),
        msm_hist_quantile(&S.wake, 0.5), msm_hist_quantile(&S.wake, 0.99), msm_hist_max(&S.wake),
        msm_hist_quantile(&S.exec, 0.5), msm_hist_quantile(&S.exec, 0.99), msm_hist_max(&S.exec),
        (unsigned long long)N.dropped[MSM_DEC_SHORT], (unsigned long long)N.dropped[MSM_DEC_LONG],
        (unsigned long long)N.dropped[MSM_DEC_MAGIC],
        (unsigned long long)N.dropped[MSM_DEC_VERSION], (unsigned long long)N.dropped[MSM_DEC_MAC],
        (unsigned long long)N.dropped[DROP_SESSION], (unsigned long long)N.dropped[DROP_SEQ],
        (unsigned long long)N.dropped[DROP_KIND]);
    if (end == MSM_END_HOST_LOST)
        session_end("host lost during the run");
    N.runs_done++;
    return S.cfg.runs && N.runs_done >= S.cfg.runs;
}

static int open_socket(void)
{
    struct addrinfo hints = {0}, *ai = NULL;
    char port[16];
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_DGRAM;
    hints.ai_flags = AI_PASSIVE | AI_NUMERICHOST | AI_NUMERICSERV;
    snprintf(port, sizeof port, "%u", S.cfg.port);
    int r = getaddrinfo(S.cfg.bind_host, port, &hints, &ai);
    if (r != 0) {
        say("bind %s:%s: %s", S.cfg.bind_host, port, gai_strerror(r));
        return -1;
    }
    int fd = socket(ai->ai_family, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (fd < 0 || bind(fd, ai->ai_addr, ai->ai_addrlen) != 0) {
        say("bind %s:%s: %s", S.cfg.bind_host, port, strerror(errno));
        if (fd >= 0)
            close(fd);
        freeaddrinfo(ai);
        return -1;
    }
    freeaddrinfo(ai);
    int rcv = 1 << 20; /* room for bursts (an upload, a flood) while a run is serviced */
    (void)setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcv, sizeof rcv);
    return fd;
}

static int announce(void)
{
    struct peer me;
    me.len = sizeof me.a;
    if (getsockname(N.fd, (struct sockaddr *)&me.a, &me.len) != 0)
        return -1;
    char s[160], h[NI_MAXHOST], sv[NI_MAXSERV];
    peer_str(&me, s, sizeof s);
    fprintf(stderr, "msmtarget: listening on %s\n", s);
    if (S.cfg.port_file[0] &&
        getnameinfo((struct sockaddr *)&me.a, me.len, h, sizeof h, sv, sizeof sv,
                    NI_NUMERICHOST | NI_NUMERICSERV) == 0) {
        /* written whole, then renamed: a reader never sees a half-written file */
        char tmp[4200];
        snprintf(tmp, sizeof tmp, "%s.tmp", S.cfg.port_file);
        FILE *f = fopen(tmp, "w");
        if (!f || fprintf(f, "%s\n", sv) < 0 || fclose(f) != 0 || rename(tmp, S.cfg.port_file)) {
            say("--port-file %s: %s", S.cfg.port_file, strerror(errno));
            return -1;
        }
    }
    return 0;
}

static int make_dir(const char *d)
{
    if (mkdir(d, 0700) == 0 || errno == EEXIST)
        return 0;
    return -1;
}

static void shutdown_run(void)
{
    if (!N.run_on)
        return;
    atomic_store(&S.quit, 1);
    /* the loop writes 0 A at its next tick and ends; bounded wait, then the log */
    for (int i = 0; i < 5000 && atomic_load(&S.state) != ST_ENDED; i++) {
        drain_ring();
        struct timespec ts = {0, 1000000};
        nanosleep(&ts, NULL);
    }
    service_run();
}

int main(int argc, char **argv)
{
    char err[1024];
    int r = msm_config_args(&S.cfg, argc, argv, err, sizeof err);
    if (r == 1)
        return 0;
    if (r) {
        fprintf(stderr, "msmtarget: %s\n", err);
        return 2;
    }
    /* the I/O */
    if (!strcmp(S.cfg.io, "comedi")) {
#ifdef MSM_HAVE_COMEDI
        if (msm_io_comedi_create(&S.io, &S.cfg.comedi, err, sizeof err) != 0) {
            fprintf(stderr, "msmtarget: %s\n", err);
            return 2;
        }
#else
        fprintf(stderr, "msmtarget: --io comedi: this msmtarget was built without comedilib "
                        "(install libcomedi-dev and rebuild)\n");
        return 2;
#endif
    } else {
        if (!S.cfg.plant[0]) {
            fprintf(stderr, "msmtarget: --io sim needs a plant file (--plant FILE or plant = "
                            "in the config)\n");
            return 2;
        }
        if (S.cfg.selftest) {
            fprintf(stderr, "msmtarget: --selftest is for --io comedi (the real card)\n");
            return 2;
        }
        if (msm_io_sim_create(&S.io, S.cfg.plant, err, sizeof err) != 0) {
            fprintf(stderr, "msmtarget: %s\n", err);
            return 2;
        }
    }
    S.have_io = 1;
    if (S.cfg.selftest) {
        int rc = msm_io_selftest(&S.io, 0.1, 0.2, 1000.0, stdout);
        S.io.destroy(&S.io);
        return rc ? 1 : 0;
    }
    if (msm_key_load(S.cfg.key_file, N.key, sizeof N.key, &N.keylen, err, sizeof err) != 0) {
        fprintf(stderr, "msmtarget: %s\n", err);
        return 2;
    }
    if (make_dir(S.cfg.log_dir) != 0) {
        fprintf(stderr, "msmtarget: log_dir %s: %s\n", S.cfg.log_dir, strerror(errno));
        return 2;
    }
    msm_log_clear(&N.log);
    r = msm_log_load(&N.log, S.cfg.log_dir, err, sizeof err);
    if (r < 0)
        say("%s", err);
    if (r == 1) {
        atomic_store(&S.state, ST_ENDED);
        atomic_store(&S.ticks, N.log.n);
        say("pending log from an earlier run: run_id %llu, %llu records, end %s%s",
            (unsigned long long)N.log.run_id, (unsigned long long)N.log.n, ename(N.log.end),
            N.log.end == MSM_END_NONE ? " (the target stopped mid-run)" : "");
    }
    N.fd = open_socket();
    if (N.fd < 0)
        return 2;

    struct sigaction sa = {0};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL); /* no SA_RESTART: poll returns EINTR */
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    if (!S.cfg.no_rt && mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
        say("mlockall not permitted (%s); memory is not locked", strerror(errno));
    pthread_mutex_init(&S.mu, NULL);
    pthread_cond_init(&S.cv, NULL);
    pthread_t loop_thread;
    if ((r = pthread_create(&loop_thread, NULL, loop_main, NULL)) != 0) {
        say("cannot start the loop thread: %s", strerror(r));
        return 2;
    }
    if (announce() != 0)
        g_signal = SIGTERM;

    static uint8_t buf[MSM_PROTO_MAX_DGRAM + 1]; /* +1: a longer datagram is seen as such */
    int exit_code = 0;
    while (!g_signal) {
        struct pollfd pf = {N.fd, POLLIN, 0};
        int st = atomic_load(&S.state);
        (void)poll(&pf, 1, st == ST_RUNNING ? 1 : 20);
        /* bounded batches: the log and the telemetry are serviced even under a flood */
        for (int i = 0; i < 256 && !g_signal; i++) {
            struct peer from;
            from.len = sizeof from.a;
            ssize_t n = recvfrom(N.fd, buf, sizeof buf, MSG_DONTWAIT, (struct sockaddr *)&from.a,
                                 &from.len);
            if (n < 0)
                break;
            on_datagram(buf, (size_t)n, &from);
            if ((i & 31) == 31 && service_run())
                g_signal = -1;
        }
        if (service_run())
            break;
        if (N.live && atomic_load(&S.state) != ST_RUNNING && now_ns() - N.last_ns > SESSION_TIMEOUT_NS)
            session_end("idle for 2 s");
    }
    if (g_signal > 0)
        say("signal %d: stopping", (int)g_signal);
    shutdown_run();
    pthread_mutex_lock(&S.mu);
    S.thread_quit = 1;
    pthread_cond_signal(&S.cv);
    pthread_mutex_unlock(&S.mu);
    pthread_join(loop_thread, NULL);
    if (S.have_io) {
        S.io.close(&S.io);
        S.io.destroy(&S.io);
    }
    disarm();
    msm_log_free(&N.log);
    free(N.up);
    close(N.fd);
    return exit_code;
}
