/* protocol v3 codec: round trips, forged MACs, truncated/oversized, other versions */
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "proto.h"

static uint8_t key[32], key2[32], ctx[16], ctx2[16];
static uint8_t dg[MSM_PROTO_MAX_DGRAM + 8], pay[MSM_PROTO_MAX_PAYLOAD + 8];

static void round_trip(uint8_t kind, size_t n)
{
    for (size_t i = 0; i < n; i++)
        pay[i] = (uint8_t)(i * 7 + 3);
    size_t len = msm_proto_encode(dg, sizeof dg, key, sizeof key, ctx, kind, 0x11223344u,
                                  0x55667788u, pay, n);
    CHECK(len == 16 + n + 16);
    struct msm_hdr h;
    CHECK(msm_proto_decode(dg, len, key, sizeof key, ctx, &h) == MSM_DEC_OK);
    CHECK(h.kind == kind && h.length == n && h.session == 0x11223344u && h.seq == 0x55667788u);
    CHECK(memcmp(dg + 16, pay, n) == 0);
    CHECK(dg[8] == 0x44 && dg[11] == 0x11); /* little-endian */
    /* forged: any flipped bit anywhere fails (header, payload, MAC) */
    int all = 1;
    for (size_t i = 0; i < len; i += (len > 200 ? 97 : 1)) {
        dg[i] ^= 0x10;
        int r = msm_proto_decode(dg, len, key, sizeof key, ctx, &h);
        /* flipping magic/version/length gives those errors instead of MAC */
        if (r == MSM_DEC_OK)
            all = 0;
        dg[i] ^= 0x10;
    }
    CHECK(all);
    CHECK(msm_proto_decode(dg, len, key2, sizeof key2, ctx, &h) == MSM_DEC_MAC);
    if (!msm_kind_zero_ctx(kind)) {
        CHECK(msm_proto_decode(dg, len, key, sizeof key, ctx2, &h) == MSM_DEC_MAC);
        CHECK(msm_proto_decode(dg, len, key, sizeof key, NULL, &h) == MSM_DEC_MAC);
    } else {
        CHECK(msm_proto_decode(dg, len, key, sizeof key, ctx2, &h) == MSM_DEC_OK);
        CHECK(msm_proto_decode(dg, len, key, sizeof key, NULL, &h) == MSM_DEC_OK);
    }
    /* truncated at every length: never OK */
    int trunc_ok = 1;
    for (size_t cut = 0; cut < len; cut += (len > 200 ? 13 : 1)) {
        int r = msm_proto_decode(dg, cut, key, sizeof key, ctx, &h);
        if (r == MSM_DEC_OK || (cut >= 5 && r != MSM_DEC_SHORT))
            trunc_ok = 0;
    }
    CHECK(trunc_ok);
    CHECK(msm_proto_decode(dg, len + 1, key, sizeof key, ctx, &h) == MSM_DEC_LONG);
}

int main(void)
{
    for (int i = 0; i < 32; i++) {
        key[i] = (uint8_t)(i + 1);
        key2[i] = (uint8_t)(i + 1);
    }
    key2[31] ^= 1;
    msm_proto_context(ctx, 0x0102030405060708ull, 0x1112131415161718ull);
    msm_proto_context(ctx2, 0x0102030405060708ull, 0x1112131415161719ull);
    CHECK(ctx[0] == 0x08 && ctx[7] == 0x01 && ctx[8] == 0x18 && ctx[15] == 0x11);

    round_trip(MSM_K_HELLO, 16);
    round_trip(MSM_K_WELCOME, 144);
    round_trip(MSM_K_STATUS, 0);
    round_trip(MSM_K_REPLY, 1);
    round_trip(MSM_K_UPLOAD, MSM_PROTO_MAX_PAYLOAD);

    struct msm_hdr h;
    /* too long a payload / too small a buffer: not encoded */
    CHECK(msm_proto_encode(dg, sizeof dg, key, 32, ctx, MSM_K_UPLOAD, 1, 1, pay,
                           MSM_PROTO_MAX_PAYLOAD + 1) == 0);
    CHECK(msm_proto_encode(dg, 40, key, 32, ctx, MSM_K_REPLY, 1, 1, pay, 9) == 0);
    /* a length field beyond 8192 */
    size_t len = msm_proto_encode(dg, sizeof dg, key, 32, ctx, MSM_K_REPLY, 1, 1, pay, 8);
    msm_put_u16(dg + 6, 8193);
    CHECK(msm_proto_decode(dg, len, key, 32, ctx, &h) == MSM_DEC_LONG);
    msm_put_u16(dg + 6, 100); /* says more than there is */
    CHECK(msm_proto_decode(dg, len, key, 32, ctx, &h) == MSM_DEC_SHORT);
    /* magic */
    len = msm_proto_encode(dg, sizeof dg, key, 32, ctx, MSM_K_REPLY, 1, 1, pay, 8);
    dg[0] = 'X';
    CHECK(msm_proto_decode(dg, len, key, 32, ctx, &h) == MSM_DEC_MAGIC);
    CHECK(msm_proto_decode((const uint8_t *)"MS", 2, key, 32, ctx, &h) == MSM_DEC_SHORT);
    CHECK(msm_proto_decode((const uint8_t *)"MSMC", 4, key, 32, ctx, &h) == MSM_DEC_SHORT);
    /* v1 and v2 datagrams (72 bytes, MSMC, version 1 or 2) are refused by name */
    uint8_t v2[72] = {'M', 'S', 'M', 'C', 2, 1};
    CHECK(msm_proto_decode(v2, sizeof v2, key, 32, ctx, &h) == MSM_DEC_VERSION);
    v2[4] = 1;
    CHECK(msm_proto_decode(v2, sizeof v2, key, 32, ctx, &h) == MSM_DEC_VERSION);
    CHECK(msm_proto_decode(v2, 5, key, 32, ctx, &h) == MSM_DEC_VERSION);
    CHECK(strcmp(msm_dec_name[MSM_DEC_VERSION], "version") == 0);
    /* TELEMETRY_PLAIN: no MAC */
    len = msm_proto_encode(dg, sizeof dg, NULL, 0, ctx, MSM_K_TELEMETRY_PLAIN, 5, 6, pay, 24);
    CHECK(len == 16 + 24);
    CHECK(msm_proto_peek(dg, len, 0, &h) == MSM_DEC_OK && h.kind == MSM_K_TELEMETRY_PLAIN);
    CHECK(msm_proto_decode(dg, len, key, 32, ctx, &h) != MSM_DEC_OK);
    /* garbage never decodes */
    srand(7);
    int garbage_ok = 1;
    for (int t = 0; t < 20000; t++) {
        size_t n = (size_t)(rand() % 200);
        for (size_t i = 0; i < n; i++)
            dg[i] = (uint8_t)rand();
        if (t % 2 && n >= 6) {
            memcpy(dg, "MSMC", 4);
            dg[4] = 3;
            msm_put_u16(dg + 6, (uint16_t)(n >= 32 ? n - 32 : 0));
        }
        if (msm_proto_decode(dg, n, key, 32, ctx, &h) == MSM_DEC_OK)
            garbage_ok = 0;
    }
    CHECK(garbage_ok);
    /* a record's 96 bytes */
    struct msm_record r = {.k = 0x0102030405060708ull, .r = 1.5, .u = -2.25, .u_ff = 3,
                           .u_fb = 4, .x = 5, .h = 6, .y_meas = 7, .y = 8, .y_model = 9,
                           .flags = 0xA, .wake_ns = 11, .exec_ns = 12, .reserved = 0};
    uint8_t b[MSM_RECORD_BYTES];
    msm_record_encode(b, &r);
    CHECK(b[0] == 8 && b[7] == 1);
    CHECK(msm_get_f64(b + 8) == 1.5 && msm_get_f64(b + 16) == -2.25 && msm_get_f64(b + 72) == 9);
    CHECK(msm_get_u32(b + 80) == 0xA && msm_get_u32(b + 84) == 11 && msm_get_u32(b + 88) == 12);
    struct msm_record r2;
    msm_record_decode(&r2, b);
    CHECK(memcmp(&r, &r2, sizeof r) == 0);
    return DONE();
}
