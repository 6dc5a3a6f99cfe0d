/* msmtarget: the target's config file and command line.
 * The file: `key = value` lines, '#' starts a comment; keys below. The rated current
 * range (rated_lo, rated_hi) comes from this file only: no flag, no host can change it. */
#ifndef MSM_CONFIG_H
#define MSM_CONFIG_H

#include <stddef.h>
#include <stdint.h>

#include "io.h"
#include "msm.h"
#include "proto.h"

struct msm_config {
    char io[16];                 /* "sim" | "comedi" */
    char bind_host[256];
    uint16_t port;
    char key_file[4096];
    char log_dir[4096];
    char plant[4096];
    struct msm_bounds b;
    struct msm_comedi_conf comedi;
    /* command line only */
    char config_file[4096];
    char port_file[4096];
    uint64_t runs;               /* exit after this many ended runs (0: never) */
    int selftest, no_rt;
};

/* the defaults (documented in docs/target.md) */
void msm_config_defaults(struct msm_config *c);
/* read `path` into c. 0, or 2 with one line "FILE:LINE: key: why" in err */
int msm_config_file(struct msm_config *c, const char *path, char *err, size_t errlen);
/* defaults, then --config FILE, then the other flags. 0 ok, 1 --help printed, or 2 with a
 * one-line reason in err */
int msm_config_args(struct msm_config *c, int argc, char **argv, char *err, size_t errlen);
/* the key: a hex key file readable by its owner only, >= 32 hex digits. 0 or -1 (err) */
int msm_key_load(const char *path, uint8_t *key, size_t cap, size_t *len, char *err,
                 size_t errlen);
/* "HOST:PORT" -> host, port; 0 or -1 */
int msm_parse_hostport(const char *s, char *host, size_t hostcap, uint16_t *port);

#endif
