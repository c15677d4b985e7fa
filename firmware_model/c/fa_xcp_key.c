/* fa_xcp_key.c: the XCP slave's seed and key (firmware_model/xcp_key.py, docs/reference/xcp.md): SipHash-2-4
 * under the board's 16-byte secret. seed n = H(0xA5 | nonce | n | 0), then 4 bytes of H(0xA5 | nonce | n | 1);
 * key = H(resource | seed). A board with an algorithm of its own defines fa_xcp_compute_key (this one is weak). */
#include "fa_node.h"

#if FA_XCP

#define ROTL(x, b) (uint64_t)(((x) << (b)) | ((x) >> (64 - (b))))

static uint64_t load64(const uint8_t *p) {
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = v << 8 | p[i];
    return v;
}

static void sip_rounds(uint64_t v[4], int n) {
    for (int i = 0; i < n; i++) {
        v[0] += v[1];
        v[1] = ROTL(v[1], 13) ^ v[0];
        v[0] = ROTL(v[0], 32);
        v[2] += v[3];
        v[3] = ROTL(v[3], 16) ^ v[2];
        v[0] += v[3];
        v[3] = ROTL(v[3], 21) ^ v[0];
        v[2] += v[1];
        v[1] = ROTL(v[1], 17) ^ v[2];
        v[2] = ROTL(v[2], 32);
    }
}

void fa_siphash24(const uint8_t key[16], const uint8_t *msg, uint32_t len, uint8_t out[8]) {
    const uint64_t k0 = load64(key), k1 = load64(key + 8);
    uint64_t v[4] = {k0 ^ 0x736F6D6570736575ull, k1 ^ 0x646F72616E646F6Dull, k0 ^ 0x6C7967656E657261ull,
                     k1 ^ 0x7465646279746573ull};
    const uint32_t whole = len - len % 8u;
    for (uint32_t at = 0; at < whole; at += 8u) {
        const uint64_t m = load64(msg + at);
        v[3] ^= m;
        sip_rounds(v, 2);
        v[0] ^= m;
    }
    uint64_t m = (uint64_t)(len & 0xFFu) << 56;
    for (uint32_t i = 0; i < len % 8u; i++) m |= (uint64_t)msg[whole + i] << (8u * i);
    v[3] ^= m;
    sip_rounds(v, 2);
    v[0] ^= m;
    v[2] ^= 0xFFu;
    sip_rounds(v, 4);
    const uint64_t h = v[0] ^ v[1] ^ v[2] ^ v[3];
    for (int i = 0; i < 8; i++) out[i] = (uint8_t)(h >> (8 * i));
}

void fa_xcp_compute_seed(const uint8_t secret[16], const uint8_t nonce[8], uint32_t n, uint8_t seed[12]) {
    uint8_t msg[14], h[8];
    msg[0] = 0xA5u;
    for (int i = 0; i < 8; i++) msg[1 + i] = nonce[i];
    for (int i = 0; i < 4; i++) msg[9 + i] = (uint8_t)(n >> (8 * i));
    msg[13] = 0u;
    fa_siphash24(secret, msg, sizeof msg, seed);
    msg[13] = 1u;
    fa_siphash24(secret, msg, sizeof msg, h);
    for (int i = 0; i < 4; i++) seed[8 + i] = h[i];
}

__attribute__((weak)) void fa_xcp_compute_key(const uint8_t secret[16], uint8_t resource, const uint8_t seed[12],
                                              uint8_t key[8]) {
    uint8_t msg[1 + FA_XCP_SEED_BYTES];
    msg[0] = resource;
    for (int i = 0; i < FA_XCP_SEED_BYTES; i++) msg[1 + i] = seed[i];
    fa_siphash24(secret, msg, sizeof msg, key);
}

#endif
