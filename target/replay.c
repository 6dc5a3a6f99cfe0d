/* msmtarget-replay: run one parameter set on the sim plant, unpaced, and write its log.
 *
 *   msmtarget-replay SET_FILE PLANT_FILE OUT_LOG [--rated LO HI]
 *
 * The same parse, loop and sim I/O as msmtarget, without clock, network or policy: for
 * golden-trace tests against msmctl's numba kernel. Prints one line,
 * "end=E records=N" (E as docs/target.md's ends), or "refused reason=R field=F".
 * Exit 0: completed or diverged; 2: the set (or the plant, for it) refused it; 1: usage,
 * file or I/O errors. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "io.h"
#include "msm.h"

static int usage(void)
{
    fprintf(stderr, "usage: msmtarget-replay SET_FILE PLANT_FILE OUT_LOG [--rated LO HI]\n");
    return 1;
}

static int parse_double(const char *s, double *out)
{
    char *end;
    errno = 0;
    *out = strtod(s, &end);
    return errno == 0 && end != s && *end == '\0';
}

/* the whole set file, into malloc's (8-byte aligned) memory; refuses a file beyond
 * max_bytes before allocating for it */
static uint8_t *read_set(const char *path, uint64_t max_bytes, size_t *len, int *too_big)
{
    *too_big = 0;
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "msmtarget-replay: %s: %s\n", path, strerror(errno));
        return NULL;
    }
    uint8_t *buf = NULL;
    if (fseek(f, 0, SEEK_END) != 0)
        goto fail;
    long size = ftell(f);
    if (size < 0 || fseek(f, 0, SEEK_SET) != 0)
        goto fail;
    if ((uint64_t)size > max_bytes) {
        *too_big = 1;
        fclose(f);
        return NULL;
    }
    buf = malloc(size ? (size_t)size : 1u);
    if (!buf || fread(buf, 1, (size_t)size, f) != (size_t)size)
        goto fail;
    fclose(f);
    *len = (size_t)size;
    return buf;
fail:
    fprintf(stderr, "msmtarget-replay: %s: cannot read\n", path);
    free(buf);
    fclose(f);
    return NULL;
}

int main(int argc, char **argv)
{
    struct msm_bounds b = {
        .rated_lo = 0.0, .rated_hi = 5.0,
        .fs_min = 1.0, .fs_max = 20000.0,
        .max_samples = 7200000u,
        .max_set_bytes = (uint64_t)256 << 20,
        .heartbeat_min = 0.05, .heartbeat_max = 10.0,
        .max_substeps = 1000u,
    };
    if (argc == 7 && strcmp(argv[4], "--rated") == 0) {
        if (!parse_double(argv[5], &b.rated_lo) || !parse_double(argv[6], &b.rated_hi))
            return usage();
    } else if (argc != 4) {
        return usage();
    }

    size_t len = 0;
    int too_big;
    uint8_t *set = read_set(argv[1], b.max_set_bytes, &len, &too_big);
    if (!set) {
        if (too_big) {
            printf("refused reason=%d field=0\n", MSM_R_SIZE);
            return 2;
        }
        return 1;
    }
    struct msm_params p;
    uint32_t field = 0;
    int r = msm_params_parse(set, len, &b, &p, &field);
    if (r != MSM_OK) {
        printf("refused reason=%d field=%u\n", r, field);
        free(set);
        return 2;
    }

    struct msm_io io;
    char err[256];
    if (msm_io_sim_create(&io, argv[2], err, sizeof err) != 0) {
        fprintf(stderr, "msmtarget-replay: %s\n", err);
        free(set);
        return 1;
    }
    r = io.open(&io, &p);
    if (r != MSM_OK) {
        printf("refused reason=%d field=0\n", r);
        io.destroy(&io);
        free(set);
        return 2;
    }
    struct msm_loop L;
    if (msm_loop_init(&L, &p, &b) != 0) {
        fprintf(stderr, "msmtarget-replay: no memory for the loop\n");
        io.destroy(&io);
        free(set);
        return 1;
    }
    FILE *out = fopen(argv[3], "wb");
    if (!out) {
        fprintf(stderr, "msmtarget-replay: %s: %s\n", argv[3], strerror(errno));
        msm_loop_free(&L);
        io.destroy(&io);
        free(set);
        return 1;
    }

    int end = MSM_END_COMPLETED, status = 0;
    uint64_t k;
    for (k = 0; k < p.n_samples; k++) {
        struct msm_record rec;
        int e = msm_loop_tick(&L, &io, k, &rec);
        if (e != MSM_END_NONE) { /* the tick did not complete: not logged (as the kernel) */
            end = e;
            break;
        }
        if (fwrite(&rec, sizeof rec, 1, out) != 1) {
            fprintf(stderr, "msmtarget-replay: %s: write failed\n", argv[3]);
            status = 1;
            break;
        }
    }
    io.close(&io);
    if (fclose(out) != 0) {
        fprintf(stderr, "msmtarget-replay: %s: write failed\n", argv[3]);
        status = 1;
    }
    printf("end=%d records=%llu\n", end, (unsigned long long)k);
    if (end == MSM_END_IO_FAULT)
        status = 1;
    msm_loop_free(&L);
    io.destroy(&io);
    free(set);
    return status;
}
