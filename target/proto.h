/* msmtarget: the protocol v3 codec (docs/target.md section 4). One datagram: a 16-byte
 * header, N payload bytes, then HMAC-SHA256(key, context || header || payload)[:16]
 * (TELEMETRY_PLAIN: no MAC). Little-endian helpers for payloads are here too. */
#ifndef MSM_PROTO_H
#define MSM_PROTO_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "msm.h"

#define MSM_PROTO_VERSION 3u
#define MSM_PROTO_HDR 16u
#define MSM_PROTO_MAC 16u
#define MSM_PROTO_MAX_PAYLOAD 8192u
#define MSM_PROTO_MAX_DGRAM (MSM_PROTO_HDR + MSM_PROTO_MAX_PAYLOAD + MSM_PROTO_MAC)
#define MSM_PROTO_CTX 16u
#define MSM_KEY_MIN 16u   /* bytes: 32 hex digits */
#define MSM_KEY_MAX 512u

enum msm_kind {
    MSM_K_HELLO = 1, MSM_K_WELCOME = 2, MSM_K_UPLOAD = 3, MSM_K_ARM = 4, MSM_K_START = 5,
    MSM_K_STOP = 6, MSM_K_STATUS = 7, MSM_K_SWAP = 8, MSM_K_FETCH = 9, MSM_K_LOGINFO = 10,
    MSM_K_DISCARD = 11, MSM_K_HEARTBEAT = 12, MSM_K_BYE = 13,
    MSM_K_REPLY = 20, MSM_K_TELEMETRY = 21, MSM_K_TELEMETRY_PLAIN = 22,
};

/* why a datagram was dropped: one counter each */
enum msm_dec {
    MSM_DEC_OK = 0,
    MSM_DEC_SHORT,    /* shorter than header + MAC, or than its length field says */
    MSM_DEC_LONG,     /* longer than its length field says, or length > 8192 */
    MSM_DEC_MAGIC,    /* not "MSMC" */
    MSM_DEC_VERSION,  /* MSMC of another version (v1, v2, ...): refused by name */
    MSM_DEC_MAC,      /* MAC does not verify (or no session to verify it under) */
    MSM_DEC_COUNT
};
extern const char *const msm_dec_name[MSM_DEC_COUNT];

struct msm_hdr {
    uint8_t version, kind;
    uint16_t length;
    uint32_t session, seq;
};

/* does `kind` use the zero context (HELLO, WELCOME)? */
static inline int msm_kind_zero_ctx(uint8_t kind)
{
    return kind == MSM_K_HELLO || kind == MSM_K_WELCOME;
}

/* context of a session: host_nonce || target_nonce, little-endian */
void msm_proto_context(uint8_t ctx[MSM_PROTO_CTX], uint64_t host_nonce, uint64_t target_nonce);

/* Encode one datagram into out[0..cap). `ctx` is the session context (ignored for HELLO
 * and WELCOME, which use zeros); key NULL means no MAC (TELEMETRY_PLAIN). Returns the
 * datagram's length, or 0 if it does not fit / the payload is too long / HMAC fails. */
size_t msm_proto_encode(uint8_t *out, size_t cap, const uint8_t *key, size_t keylen,
                        const uint8_t ctx[MSM_PROTO_CTX], uint8_t kind, uint32_t session,
                        uint32_t seq, const void *payload, size_t n);

/* Parse the header and check sizes, magic and version (no MAC). On MSM_DEC_OK *h is
 * filled and the payload is buf[16 .. 16+h->length). `with_mac` 0 for a datagram
 * without MAC (TELEMETRY_PLAIN). */
int msm_proto_peek(const uint8_t *buf, size_t len, int with_mac, struct msm_hdr *h);

/* Peek, then verify the MAC under `ctx` (NULL: no session, so only HELLO/WELCOME can
 * verify). Constant-time compare. Returns MSM_DEC_OK or why not. */
int msm_proto_decode(const uint8_t *buf, size_t len, const uint8_t *key, size_t keylen,
                     const uint8_t *ctx, struct msm_hdr *h);

/* the little-endian helpers msm_get_* / msm_put_* are in msm.h */

/* one log record <-> its 96 wire bytes (docs/target.md section 3) */
#define MSM_RECORD_BYTES 96u
void msm_record_encode(uint8_t out[MSM_RECORD_BYTES], const struct msm_record *r);
void msm_record_decode(struct msm_record *r, const uint8_t in[MSM_RECORD_BYTES]);

#endif
