/* msmtarget: protocol v3 codec. OpenSSL libcrypto only: HMAC() for the MAC, CRYPTO_memcmp
 * to compare it in constant time. Every length is checked before a byte is read. */
#include "proto.h"

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>

const char *const msm_dec_name[MSM_DEC_COUNT] = {
    "ok", "short", "long", "magic", "version", "mac",
};

void msm_proto_context(uint8_t ctx[MSM_PROTO_CTX], uint64_t host_nonce, uint64_t target_nonce)
{
    msm_put_u64(ctx, host_nonce);
    msm_put_u64(ctx + 8, target_nonce);
}

/* HMAC-SHA256(key, ctx || msg)[:16]. The two pieces are concatenated in a stack buffer
 * (at most 16 + 16 + 8192 bytes): one-shot HMAC() is not deprecated in OpenSSL 3 and keeps
 * this free of per-call allocation-heavy EVP_MAC fetches. */
static int mac16(uint8_t out[MSM_PROTO_MAC], const uint8_t *key, size_t keylen,
                 const uint8_t ctx[MSM_PROTO_CTX], const uint8_t *msg, size_t n)
{
    uint8_t buf[MSM_PROTO_CTX + MSM_PROTO_HDR + MSM_PROTO_MAX_PAYLOAD];
    uint8_t md[EVP_MAX_MD_SIZE];
    unsigned int mdlen = 0;
    if (n > sizeof buf - MSM_PROTO_CTX || keylen > (size_t)2147483647)
        return -1;
    memcpy(buf, ctx, MSM_PROTO_CTX);
    memcpy(buf + MSM_PROTO_CTX, msg, n);
    if (!HMAC(EVP_sha256(), key, (int)keylen, buf, MSM_PROTO_CTX + n, md, &mdlen) || mdlen < 16)
        return -1;
    memcpy(out, md, MSM_PROTO_MAC);
    return 0;
}

static const uint8_t zero_ctx[MSM_PROTO_CTX];

size_t msm_proto_encode(uint8_t *out, size_t cap, const uint8_t *key, size_t keylen,
                        const uint8_t ctx[MSM_PROTO_CTX], uint8_t kind, uint32_t session,
                        uint32_t seq, const void *payload, size_t n)
{
    size_t total = MSM_PROTO_HDR + n + (key ? MSM_PROTO_MAC : 0);
    if (n > MSM_PROTO_MAX_PAYLOAD || cap < total || (n && !payload))
        return 0;
    memcpy(out, "MSMC", 4);
    out[4] = MSM_PROTO_VERSION;
    out[5] = kind;
    msm_put_u16(out + 6, (uint16_t)n);
    msm_put_u32(out + 8, session);
    msm_put_u32(out + 12, seq);
    if (n)
        memmove(out + MSM_PROTO_HDR, payload, n); /* payload may already sit in out */
    if (key) {
        const uint8_t *c = (msm_kind_zero_ctx(kind) || !ctx) ? zero_ctx : ctx;
        if (mac16(out + MSM_PROTO_HDR + n, key, keylen, c, out, MSM_PROTO_HDR + n) != 0)
            return 0;
    }
    return total;
}

int msm_proto_peek(const uint8_t *buf, size_t len, int with_mac, struct msm_hdr *h)
{
    if (len < 4)
        return MSM_DEC_SHORT;
    if (memcmp(buf, "MSMC", 4) != 0)
        return MSM_DEC_MAGIC;
    /* the version byte first: a v2 datagram (72 bytes) is refused by name, not by size */
    if (len < 5)
        return MSM_DEC_SHORT;
    if (buf[4] != MSM_PROTO_VERSION)
        return MSM_DEC_VERSION;
    size_t tail = with_mac ? MSM_PROTO_MAC : 0;
    if (len < MSM_PROTO_HDR + tail)
        return MSM_DEC_SHORT;
    uint16_t n = msm_get_u16(buf + 6);
    if (n > MSM_PROTO_MAX_PAYLOAD)
        return MSM_DEC_LONG;
    if (len < MSM_PROTO_HDR + (size_t)n + tail)
        return MSM_DEC_SHORT;
    if (len > MSM_PROTO_HDR + (size_t)n + tail)
        return MSM_DEC_LONG;
    h->version = buf[4];
    h->kind = buf[5];
    h->length = n;
    h->session = msm_get_u32(buf + 8);
    h->seq = msm_get_u32(buf + 12);
    return MSM_DEC_OK;
}

int msm_proto_decode(const uint8_t *buf, size_t len, const uint8_t *key, size_t keylen,
                     const uint8_t *ctx, struct msm_hdr *h)
{
    int r = msm_proto_peek(buf, len, 1, h);
    if (r != MSM_DEC_OK)
        return r;
    const uint8_t *c = msm_kind_zero_ctx(h->kind) ? zero_ctx : ctx;
    if (!c || !key)
        return MSM_DEC_MAC;
    uint8_t mac[MSM_PROTO_MAC];
    size_t n = MSM_PROTO_HDR + h->length;
    if (mac16(mac, key, keylen, c, buf, n) != 0)
        return MSM_DEC_MAC;
    if (CRYPTO_memcmp(mac, buf + n, MSM_PROTO_MAC) != 0)
        return MSM_DEC_MAC;
    return MSM_DEC_OK;
}

void msm_record_encode(uint8_t out[MSM_RECORD_BYTES], const struct msm_record *r)
{
    const double f[9] = {r->r, r->u, r->u_ff, r->u_fb, r->x, r->h, r->y_meas, r->y, r->y_model};
    msm_put_u64(out, r->k);
    for (int i = 0; i < 9; i++)
        msm_put_f64(out + 8 + 8 * i, f[i]);
    msm_put_u32(out + 80, r->flags);
    msm_put_u32(out + 84, r->wake_ns);
    msm_put_u32(out + 88, r->exec_ns);
    msm_put_u32(out + 92, r->reserved);
}

void msm_record_decode(struct msm_record *r, const uint8_t in[MSM_RECORD_BYTES])
{
    double f[9];
    r->k = msm_get_u64(in);
    for (int i = 0; i < 9; i++)
        f[i] = msm_get_f64(in + 8 + 8 * i);
    r->r = f[0]; r->u = f[1]; r->u_ff = f[2]; r->u_fb = f[3]; r->x = f[4];
    r->h = f[5]; r->y_meas = f[6]; r->y = f[7]; r->y_model = f[8];
    r->flags = msm_get_u32(in + 80);
    r->wake_ns = msm_get_u32(in + 84);
    r->exec_ns = msm_get_u32(in + 88);
    r->reserved = msm_get_u32(in + 92);
}
