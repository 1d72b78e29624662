/* PROTOTYPE of the v3 E2E core in C (not part of the firmware build): the same semantics as
 * hil/protocol/freshness_v3.py, checked bit for bit by tests/hil/test_protocol_freshness_v3_c.py.
 * To be folded into the ddmr_e2e.c template (hil/protocol/c_e2e.py) when v3 lands. C99, no
 * allocation, no 64-bit arithmetic. */
#include <stddef.h>
#include <stdint.h>

#define V3_VERSION 3u

enum {
    V3_OK = 0, V3_SKIP = 1, V3_REPEAT = 2, V3_STALE = 3, V3_BAD_CRC = 4,
    V3_WRONG_VERSION = 8, V3_WRONG_SESSION = 9, V3_ANNOUNCE = 11
};

/* receive state of one message: synced == 0 means "nothing accepted in this pair" (L = -1) */
typedef struct {
    uint32_t last_n;
    uint8_t synced;
} v3_rx_t;

static uint16_t crc_byte(uint16_t crc, uint8_t b)
{
    uint8_t i;

    crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)b << 8));
    for (i = 0u; i < 8u; i++) {
        crc = (uint16_t)(((crc & 0x8000u) != 0u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1));
    }
    return crc;
}

static uint16_t crc_u32(uint16_t crc, uint32_t v)
{
    uint8_t i;

    for (i = 0u; i < 4u; i++) {
        crc = crc_byte(crc, (uint8_t)(v >> (8u * i)));
    }
    return crc;
}

/* CRC-16/CCITT-FALSE over bytes 2..7, FV = s_sender << 32 | n (little endian), s_receiver
 * (little endian), data ID low, high */
uint16_t v3_crc(uint16_t data_id, const uint8_t *data_p, uint32_t n, uint32_t s_sender, uint32_t s_receiver)
{
    uint16_t crc = 0xFFFFu;
    uint8_t i;

    for (i = 2u; i < 8u; i++) {
        crc = crc_byte(crc, data_p[i]);
    }
    crc = crc_u32(crc, n);
    crc = crc_u32(crc, s_sender);
    crc = crc_u32(crc, s_receiver);
    crc = crc_byte(crc, (uint8_t)(data_id & 0xFFu));
    return crc_byte(crc, (uint8_t)(data_id >> 8));
}

static uint16_t frame_crc(const uint8_t *data_p)
{
    return (uint16_t)((uint16_t)data_p[0] | (uint16_t)((uint16_t)data_p[1] << 8));
}

/* A data frame: s_peer 0 = no peer session known -> V3_WRONG_SESSION. window 0 = the plain
 * window 2^(bits-1) - 1. On OK / SKIP *n_p is the reconstructed n and the state moved. */
int v3_check(v3_rx_t *st_p, uint16_t data_id, const uint8_t *data_p, uint8_t bits, uint16_t window,
             uint32_t s_peer, uint32_t s_own, uint32_t *n_p)
{
    uint16_t mask = (uint16_t)((1u << bits) - 1u);
    uint16_t half = (uint16_t)((1u << (bits - 1u)) - 1u);
    uint32_t last = (st_p->synced != 0u) ? st_p->last_n : 0xFFFFFFFFu;
    uint16_t counter = (uint16_t)(((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8)) & mask);
    uint16_t delta = (uint16_t)((uint16_t)(counter - (uint16_t)last) & mask);
    uint32_t cand;

    if (s_peer == 0u) {
        return V3_WRONG_SESSION;
    }
    if ((window == 0u) || (window > half)) {
        window = half;
    }
    /* before the first frame of a pair only 1..window can be genuine (n starts at 0) */
    if ((st_p->synced == 0u) && ((delta == 0u) || (delta > window))) {
        return V3_BAD_CRC;
    }
    if (delta == 0u) {
        cand = last;
    } else if (delta <= window) {
        cand = last + delta;
    } else {
        uint32_t back = (uint32_t)((uint16_t)((uint16_t)last - counter) & mask);

        if (back > last) { /* an older n with these bits would be negative: never sent */
            return V3_BAD_CRC;
        }
        cand = last - back;
    }
    if (v3_crc(data_id, data_p, cand, s_peer, s_own) != frame_crc(data_p)) {
        return V3_BAD_CRC;
    }
    if (delta == 0u) {
        return V3_REPEAT;
    }
    if (delta > window) {
        return V3_STALE;
    }
    st_p->last_n = cand;
    st_p->synced = 1u;
    if (n_p != NULL) {
        *n_p = cand;
    }
    return (delta == 1u) ? V3_OK : V3_SKIP;
}

/* An announce (counter, version, own session in bytes 4..7). *peer_p: the peer session
 * learnt (0: none), *hello_p: a hello to answer. *pair_changed_p = 1: reset every receive
 * state of the peer's messages and every send count. */
int v3_announce(uint16_t data_id, const uint8_t *data_p, uint32_t s_own, uint32_t *peer_p, uint32_t *hello_p,
                int *pair_changed_p)
{
    uint32_t s = (uint32_t)data_p[4] | ((uint32_t)data_p[5] << 8) | ((uint32_t)data_p[6] << 16)
                 | ((uint32_t)data_p[7] << 24);
    uint16_t got = frame_crc(data_p);

    *pair_changed_p = 0;
    if (v3_crc(data_id, data_p, 0u, s, s_own) == got) { /* folded with our session */
        if (data_p[3] != V3_VERSION) {
            return V3_WRONG_VERSION;
        }
        if (s == *peer_p) {
            return V3_REPEAT;
        }
        if (s < *peer_p) {
            return V3_STALE;
        }
        *peer_p = s;
        *hello_p = 0u;
        *pair_changed_p = 1;
        return V3_ANNOUNCE;
    }
    if (v3_crc(data_id, data_p, 0u, s, 0u) == got) { /* a hello */
        if (data_p[3] != V3_VERSION) {
            return V3_WRONG_VERSION;
        }
        if (s > *peer_p) {
            if (*peer_p != 0u) {
                *peer_p = 0u;
                *pair_changed_p = 1;
            }
            *hello_p = s;
            return V3_ANNOUNCE;
        }
        return V3_STALE;
    }
    return V3_BAD_CRC;
}

/* The fold of an announce to send: a known peer session wins over a pending hello. */
uint32_t v3_announce_fold(uint32_t peer, uint32_t *hello_p, int reply)
{
    uint32_t fold = (peer != 0u) ? peer : ((reply != 0) ? *hello_p : 0u);

    if (reply != 0) {
        *hello_p = 0u;
    }
    return fold;
}
