/* msmtarget: config file and command line (config.h). */
#include "config.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

static void home_path(char *out, size_t cap, const char *xdg, const char *fallback,
                      const char *tail)
{
    const char *x = getenv(xdg);
    const char *home = getenv("HOME");
    if (x && *x)
        snprintf(out, cap, "%s/%s", x, tail);
    else
        snprintf(out, cap, "%s/%s/%s", home && *home ? home : ".", fallback, tail);
}

void msm_config_defaults(struct msm_config *c)
{
    memset(c, 0, sizeof *c);
    snprintf(c->io, sizeof c->io, "sim");
    snprintf(c->bind_host, sizeof c->bind_host, "0.0.0.0");
    c->port = 47474;
    /* the host's default key file (msmctl.backends.protocol.default_key_file) */
    const char *env = getenv("MSMCTL_KEY_FILE");
    if (env && *env)
        snprintf(c->key_file, sizeof c->key_file, "%s", env);
    else
        home_path(c->key_file, sizeof c->key_file, "XDG_CONFIG_HOME", ".config", "msmctl/target.key");
    home_path(c->log_dir, sizeof c->log_dir, "XDG_STATE_HOME", ".local/state", "msmtarget");
    c->b.rated_lo = 0.0;
    c->b.rated_hi = 5.0;
    c->b.fs_min = 100.0;
    c->b.fs_max = 100000.0;
    c->b.max_samples = 2000000;          /* 192 MB of log */
    c->b.max_set_bytes = 64u << 20;
    c->b.heartbeat_min = 0.05;
    c->b.heartbeat_max = 10.0;
    c->b.max_substeps = 1000;
    snprintf(c->comedi.device, sizeof c->comedi.device, "/dev/comedi0");
    c->comedi.ai_subdev = 0;
    c->comedi.ao_subdev = 1;
    /* no defaults for the gains: a wrong one drives the coil wrong; they must be set */
    c->comedi.a_per_v = NAN;
    c->comedi.m_per_v = NAN;
    c->comedi.m_offset = 0.0;
}

int msm_parse_hostport(const char *s, char *host, size_t hostcap, uint16_t *port)
{
    const char *colon = strrchr(s, ':');
    if (!colon || colon == s || (size_t)(colon - s) >= hostcap)
        return -1;
    char *end;
    errno = 0;
    unsigned long p = strtoul(colon + 1, &end, 10);
    if (errno || end == colon + 1 || *end || p > 65535 || colon[1] == '-')
        return -1;
    memcpy(host, s, (size_t)(colon - s));
    host[colon - s] = '\0';
    *port = (uint16_t)p;
    return 0;
}

static int parse_f64(const char *v, double *out)
{
    char *end;
    errno = 0;
    double d = strtod(v, &end);
    if (errno || end == v || *end || !isfinite(d))
        return -1;
    *out = d;
    return 0;
}

static int parse_u64(const char *v, uint64_t *out)
{
    char *end;
    if (!isdigit((unsigned char)v[0]))
        return -1;
    errno = 0;
    unsigned long long u = strtoull(v, &end, 10);
    if (errno || *end)
        return -1;
    *out = u;
    return 0;
}

static int parse_uint(const char *v, unsigned *out)
{
    uint64_t u;
    if (parse_u64(v, &u) || u > 65535)
        return -1;
    *out = (unsigned)u;
    return 0;
}

static int copy_str(char *dst, size_t cap, const char *v)
{
    size_t n = strlen(v);
    if (n == 0 || n >= cap)
        return -1;
    memcpy(dst, v, n + 1);
    return 0;
}

/* one key = value; 0 ok, -1 bad value, -2 unknown key */
static int set_key(struct msm_config *c, const char *k, const char *v)
{
#define F64(name, dst) if (!strcmp(k, name)) return parse_f64(v, dst)
#define U64(name, dst) if (!strcmp(k, name)) return parse_u64(v, dst)
#define UINT(name, dst) if (!strcmp(k, name)) return parse_uint(v, dst)
#define STR(name, dst) if (!strcmp(k, name)) return copy_str(dst, sizeof dst, v)
    if (!strcmp(k, "io"))
        return (!strcmp(v, "sim") || !strcmp(v, "comedi")) ? copy_str(c->io, sizeof c->io, v) : -1;
    if (!strcmp(k, "bind"))
        return msm_parse_hostport(v, c->bind_host, sizeof c->bind_host, &c->port);
    STR("key_file", c->key_file);
    STR("log_dir", c->log_dir);
    STR("plant", c->plant);
    F64("rated_lo", &c->b.rated_lo);
    F64("rated_hi", &c->b.rated_hi);
    F64("fs_min", &c->b.fs_min);
    F64("fs_max", &c->b.fs_max);
    U64("max_samples", &c->b.max_samples);
    U64("max_set_bytes", &c->b.max_set_bytes);
    F64("heartbeat_min", &c->b.heartbeat_min);
    F64("heartbeat_max", &c->b.heartbeat_max);
    STR("device", c->comedi.device);
    UINT("ai_subdevice", &c->comedi.ai_subdev);
    UINT("ai_channel", &c->comedi.ai_chan);
    UINT("ai_range", &c->comedi.ai_range);
    UINT("ao_subdevice", &c->comedi.ao_subdev);
    UINT("ao_channel", &c->comedi.ao_chan);
    UINT("ao_range", &c->comedi.ao_range);
    F64("a_per_v", &c->comedi.a_per_v);
    F64("m_per_v", &c->comedi.m_per_v);
    F64("m_offset", &c->comedi.m_offset);
#undef F64
#undef U64
#undef UINT
#undef STR
    return -2;
}

/* the cross-field checks: the key to blame, or NULL */
static const char *check_bounds(const struct msm_config *c, const char **why)
{
    const struct msm_bounds *b = &c->b;
    if (!(b->rated_lo < b->rated_hi)) { *why = "must be > rated_lo"; return "rated_hi"; }
    if (!(b->fs_min > 0)) { *why = "must be > 0"; return "fs_min"; }
    if (!(b->fs_max >= b->fs_min)) { *why = "must be >= fs_min"; return "fs_max"; }
    if (b->max_samples < 1 || b->max_samples > (UINT64_C(1) << 32)) { *why = "must be 1..2^32"; return "max_samples"; }
    if (b->max_set_bytes < 512 || b->max_set_bytes > (UINT64_C(1) << 40)) { *why = "must be 512..2^40"; return "max_set_bytes"; }
    if (!(b->heartbeat_min > 0)) { *why = "must be > 0"; return "heartbeat_min"; }
    if (!(b->heartbeat_max >= b->heartbeat_min)) { *why = "must be >= heartbeat_min"; return "heartbeat_max"; }
    if (!isnan(c->comedi.a_per_v) && !(c->comedi.a_per_v > 0)) { *why = "must be > 0"; return "a_per_v"; }
    if (!isnan(c->comedi.m_per_v) && !(c->comedi.m_per_v != 0)) { *why = "must be nonzero"; return "m_per_v"; }
    return NULL;
}

static char *trim(char *s)
{
    while (isspace((unsigned char)*s))
        s++;
    char *e = s + strlen(s);
    while (e > s && isspace((unsigned char)e[-1]))
        *--e = '\0';
    return s;
}

int msm_config_file(struct msm_config *c, const char *path, char *err, size_t errlen)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        return 2;
    }
    char line[8192];
    unsigned lineno = 0;
    /* where each cross-checked key was set, to name its line */
    static const char *const checked[] = {"rated_hi", "fs_min", "fs_max", "max_samples",
        "max_set_bytes", "heartbeat_min", "heartbeat_max", "a_per_v", "m_per_v"};
    unsigned where[sizeof checked / sizeof checked[0]] = {0};
    while (fgets(line, sizeof line, f)) {
        lineno++;
        size_t len = strlen(line);
        if (len == sizeof line - 1 && line[len - 1] != '\n') {
            snprintf(err, errlen, "%s:%u: line too long", path, lineno);
            fclose(f);
            return 2;
        }
        char *hash = strchr(line, '#');
        if (hash)
            *hash = '\0';
        char *s = trim(line);
        if (!*s)
            continue;
        char *eq = strchr(s, '=');
        if (!eq) {
            snprintf(err, errlen, "%s:%u: %s: expected `key = value`", path, lineno, s);
            fclose(f);
            return 2;
        }
        *eq = '\0';
        char *k = trim(s), *v = trim(eq + 1);
        int r = set_key(c, k, v);
        if (r == -2) {
            snprintf(err, errlen, "%s:%u: %s: unknown key", path, lineno, k);
            fclose(f);
            return 2;
        }
        if (r != 0) {
            snprintf(err, errlen, "%s:%u: %s: bad value '%s'", path, lineno, k, v);
            fclose(f);
            return 2;
        }
        for (size_t i = 0; i < sizeof checked / sizeof checked[0]; i++)
            if (!strcmp(k, checked[i]))
                where[i] = lineno;
        if (!strcmp(k, "rated_lo"))
            where[0] = where[0] ? where[0] : lineno;
    }
    fclose(f);
    const char *why, *bad = check_bounds(c, &why);
    if (bad) {
        unsigned ln = 0;
        for (size_t i = 0; i < sizeof checked / sizeof checked[0]; i++)
            if (!strcmp(bad, checked[i]))
                ln = where[i];
        snprintf(err, errlen, "%s:%u: %s: %s", path, ln, bad, why);
        return 2;
    }
    return 0;
}

static const char usage[] =
    "usage: msmtarget [--config FILE] [--bind HOST:PORT] [--io sim|comedi] [--plant FILE]\n"
    "                 [--key-file FILE] [--log-dir DIR] [--port-file FILE] [--runs N]\n"
    "                 [--selftest] [--no-rt]\n"
    "The rated current range is set in the config file only (rated_lo, rated_hi).\n";

int msm_config_args(struct msm_config *c, int argc, char **argv, char *err, size_t errlen)
{
    msm_config_defaults(c);
    /* --config first, so the other flags override the file wherever they stand */
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--config")) {
            if (i + 1 >= argc) {
                snprintf(err, errlen, "--config needs a file");
                return 2;
            }
            snprintf(c->config_file, sizeof c->config_file, "%s", argv[++i]);
        }
    }
    if (c->config_file[0]) {
        int r = msm_config_file(c, c->config_file, err, errlen);
        if (r)
            return r;
    }
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        int takes = 1;
        int bad = 0;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            fputs(usage, stdout);
            return 1;
        } else if (!strcmp(a, "--selftest")) {
            c->selftest = 1;
            takes = 0;
        } else if (!strcmp(a, "--no-rt")) {
            c->no_rt = 1;
            takes = 0;
        } else if (!strcmp(a, "--rated")) {
            snprintf(err, errlen, "--rated: the rated range is set in the config file only "
                                  "(rated_lo, rated_hi)");
            return 2;
        } else if (!v && (!strcmp(a, "--config") || !strcmp(a, "--bind") || !strcmp(a, "--io") ||
                          !strcmp(a, "--plant") || !strcmp(a, "--key-file") ||
                          !strcmp(a, "--log-dir") || !strcmp(a, "--port-file") ||
                          !strcmp(a, "--runs"))) {
            snprintf(err, errlen, "%s needs a value", a);
            return 2;
        } else if (!strcmp(a, "--config")) {
            /* read above */
        } else if (!strcmp(a, "--bind")) {
            bad = msm_parse_hostport(v, c->bind_host, sizeof c->bind_host, &c->port);
        } else if (!strcmp(a, "--io")) {
            bad = set_key(c, "io", v);
        } else if (!strcmp(a, "--plant")) {
            bad = copy_str(c->plant, sizeof c->plant, v);
        } else if (!strcmp(a, "--key-file")) {
            bad = copy_str(c->key_file, sizeof c->key_file, v);
        } else if (!strcmp(a, "--log-dir")) {
            bad = copy_str(c->log_dir, sizeof c->log_dir, v);
        } else if (!strcmp(a, "--port-file")) {
            bad = copy_str(c->port_file, sizeof c->port_file, v);
        } else if (!strcmp(a, "--runs")) {
            bad = parse_u64(v, &c->runs);
        } else {
            snprintf(err, errlen, "unknown argument '%s' (--help)", a);
            return 2;
        }
        if (bad) {
            snprintf(err, errlen, "%s: bad value '%s'", a, v);
            return 2;
        }
        i += takes;
    }
    return 0;
}

int msm_key_load(const char *path, uint8_t *key, size_t cap, size_t *len, char *err,
                 size_t errlen)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(err, errlen, "%s: %s (create one with `msmctl target` or pass --key-file)",
                 path, strerror(errno));
        return -1;
    }
    struct stat st;
    if (fstat(fileno(f), &st) != 0) {
        snprintf(err, errlen, "%s: %s", path, strerror(errno));
        fclose(f);
        return -1;
    }
    /* like ssh: a shared secret that others can read is no secret */
    if (st.st_mode & (S_IRWXG | S_IRWXO)) {
        snprintf(err, errlen, "%s: key file is accessible by others than its owner (mode %o); "
                 "chmod 600 it", path, (unsigned)(st.st_mode & 07777));
        fclose(f);
        return -1;
    }
    char text[2 * MSM_KEY_MAX + 64];
    size_t n = fread(text, 1, sizeof text - 1, f);
    fclose(f);
    text[n] = '\0';
    char *s = trim(text);
    size_t digits = strlen(s);
    if (digits % 2 || digits / 2 < MSM_KEY_MIN || digits / 2 > cap) {
        snprintf(err, errlen, "%s: expected a hex key of at least 32 hex digits", path);
        return -1;
    }
    for (size_t i = 0; i < digits / 2; i++) {
        unsigned v = 0;
        for (int j = 0; j < 2; j++) {
            int ch = (unsigned char)s[2 * i + j];
            if (!isxdigit(ch)) {
                snprintf(err, errlen, "%s: expected a hex key of at least 32 hex digits", path);
                return -1;
            }
            v = v * 16 + (unsigned)(isdigit(ch) ? ch - '0' : tolower(ch) - 'a' + 10);
        }
        key[i] = (uint8_t)v;
    }
    *len = digits / 2;
    return 0;
}
