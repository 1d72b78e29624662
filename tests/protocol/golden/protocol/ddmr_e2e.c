/**
 * ddmr_e2e.c - see ddmr_e2e.h. Allocation free, no floating point, no 64-bit arithmetic,
 * MISRA-friendly style.
 */

#include "ddmr_e2e.h"

static const uint16_t ddmr_crc16_table[256] = {
    0x0000u, 0x1021u, 0x2042u, 0x3063u, 0x4084u, 0x50a5u, 0x60c6u, 0x70e7u,
    0x8108u, 0x9129u, 0xa14au, 0xb16bu, 0xc18cu, 0xd1adu, 0xe1ceu, 0xf1efu,
    0x1231u, 0x0210u, 0x3273u, 0x2252u, 0x52b5u, 0x4294u, 0x72f7u, 0x62d6u,
    0x9339u, 0x8318u, 0xb37bu, 0xa35au, 0xd3bdu, 0xc39cu, 0xf3ffu, 0xe3deu,
    0x2462u, 0x3443u, 0x0420u, 0x1401u, 0x64e6u, 0x74c7u, 0x44a4u, 0x5485u,
    0xa56au, 0xb54bu, 0x8528u, 0x9509u, 0xe5eeu, 0xf5cfu, 0xc5acu, 0xd58du,
    0x3653u, 0x2672u, 0x1611u, 0x0630u, 0x76d7u, 0x66f6u, 0x5695u, 0x46b4u,
    0xb75bu, 0xa77au, 0x9719u, 0x8738u, 0xf7dfu, 0xe7feu, 0xd79du, 0xc7bcu,
    0x48c4u, 0x58e5u, 0x6886u, 0x78a7u, 0x0840u, 0x1861u, 0x2802u, 0x3823u,
    0xc9ccu, 0xd9edu, 0xe98eu, 0xf9afu, 0x8948u, 0x9969u, 0xa90au, 0xb92bu,
    0x5af5u, 0x4ad4u, 0x7ab7u, 0x6a96u, 0x1a71u, 0x0a50u, 0x3a33u, 0x2a12u,
    0xdbfdu, 0xcbdcu, 0xfbbfu, 0xeb9eu, 0x9b79u, 0x8b58u, 0xbb3bu, 0xab1au,
    0x6ca6u, 0x7c87u, 0x4ce4u, 0x5cc5u, 0x2c22u, 0x3c03u, 0x0c60u, 0x1c41u,
    0xedaeu, 0xfd8fu, 0xcdecu, 0xddcdu, 0xad2au, 0xbd0bu, 0x8d68u, 0x9d49u,
    0x7e97u, 0x6eb6u, 0x5ed5u, 0x4ef4u, 0x3e13u, 0x2e32u, 0x1e51u, 0x0e70u,
    0xff9fu, 0xefbeu, 0xdfddu, 0xcffcu, 0xbf1bu, 0xaf3au, 0x9f59u, 0x8f78u,
    0x9188u, 0x81a9u, 0xb1cau, 0xa1ebu, 0xd10cu, 0xc12du, 0xf14eu, 0xe16fu,
    0x1080u, 0x00a1u, 0x30c2u, 0x20e3u, 0x5004u, 0x4025u, 0x7046u, 0x6067u,
    0x83b9u, 0x9398u, 0xa3fbu, 0xb3dau, 0xc33du, 0xd31cu, 0xe37fu, 0xf35eu,
    0x02b1u, 0x1290u, 0x22f3u, 0x32d2u, 0x4235u, 0x5214u, 0x6277u, 0x7256u,
    0xb5eau, 0xa5cbu, 0x95a8u, 0x8589u, 0xf56eu, 0xe54fu, 0xd52cu, 0xc50du,
    0x34e2u, 0x24c3u, 0x14a0u, 0x0481u, 0x7466u, 0x6447u, 0x5424u, 0x4405u,
    0xa7dbu, 0xb7fau, 0x8799u, 0x97b8u, 0xe75fu, 0xf77eu, 0xc71du, 0xd73cu,
    0x26d3u, 0x36f2u, 0x0691u, 0x16b0u, 0x6657u, 0x7676u, 0x4615u, 0x5634u,
    0xd94cu, 0xc96du, 0xf90eu, 0xe92fu, 0x99c8u, 0x89e9u, 0xb98au, 0xa9abu,
    0x5844u, 0x4865u, 0x7806u, 0x6827u, 0x18c0u, 0x08e1u, 0x3882u, 0x28a3u,
    0xcb7du, 0xdb5cu, 0xeb3fu, 0xfb1eu, 0x8bf9u, 0x9bd8u, 0xabbbu, 0xbb9au,
    0x4a75u, 0x5a54u, 0x6a37u, 0x7a16u, 0x0af1u, 0x1ad0u, 0x2ab3u, 0x3a92u,
    0xfd2eu, 0xed0fu, 0xdd6cu, 0xcd4du, 0xbdaau, 0xad8bu, 0x9de8u, 0x8dc9u,
    0x7c26u, 0x6c07u, 0x5c64u, 0x4c45u, 0x3ca2u, 0x2c83u, 0x1ce0u, 0x0cc1u,
    0xef1fu, 0xff3eu, 0xcf5du, 0xdf7cu, 0xaf9bu, 0xbfbau, 0x8fd9u, 0x9ff8u,
    0x6e17u, 0x7e36u, 0x4e55u, 0x5e74u, 0x2e93u, 0x3eb2u, 0x0ed1u, 0x1ef0u,
};

static const uint8_t ddmr_crc8_table[256] = {
    0x00u, 0x1du, 0x3au, 0x27u, 0x74u, 0x69u, 0x4eu, 0x53u, 0xe8u, 0xf5u, 0xd2u, 0xcfu,
    0x9cu, 0x81u, 0xa6u, 0xbbu, 0xcdu, 0xd0u, 0xf7u, 0xeau, 0xb9u, 0xa4u, 0x83u, 0x9eu,
    0x25u, 0x38u, 0x1fu, 0x02u, 0x51u, 0x4cu, 0x6bu, 0x76u, 0x87u, 0x9au, 0xbdu, 0xa0u,
    0xf3u, 0xeeu, 0xc9u, 0xd4u, 0x6fu, 0x72u, 0x55u, 0x48u, 0x1bu, 0x06u, 0x21u, 0x3cu,
    0x4au, 0x57u, 0x70u, 0x6du, 0x3eu, 0x23u, 0x04u, 0x19u, 0xa2u, 0xbfu, 0x98u, 0x85u,
    0xd6u, 0xcbu, 0xecu, 0xf1u, 0x13u, 0x0eu, 0x29u, 0x34u, 0x67u, 0x7au, 0x5du, 0x40u,
    0xfbu, 0xe6u, 0xc1u, 0xdcu, 0x8fu, 0x92u, 0xb5u, 0xa8u, 0xdeu, 0xc3u, 0xe4u, 0xf9u,
    0xaau, 0xb7u, 0x90u, 0x8du, 0x36u, 0x2bu, 0x0cu, 0x11u, 0x42u, 0x5fu, 0x78u, 0x65u,
    0x94u, 0x89u, 0xaeu, 0xb3u, 0xe0u, 0xfdu, 0xdau, 0xc7u, 0x7cu, 0x61u, 0x46u, 0x5bu,
    0x08u, 0x15u, 0x32u, 0x2fu, 0x59u, 0x44u, 0x63u, 0x7eu, 0x2du, 0x30u, 0x17u, 0x0au,
    0xb1u, 0xacu, 0x8bu, 0x96u, 0xc5u, 0xd8u, 0xffu, 0xe2u, 0x26u, 0x3bu, 0x1cu, 0x01u,
    0x52u, 0x4fu, 0x68u, 0x75u, 0xceu, 0xd3u, 0xf4u, 0xe9u, 0xbau, 0xa7u, 0x80u, 0x9du,
    0xebu, 0xf6u, 0xd1u, 0xccu, 0x9fu, 0x82u, 0xa5u, 0xb8u, 0x03u, 0x1eu, 0x39u, 0x24u,
    0x77u, 0x6au, 0x4du, 0x50u, 0xa1u, 0xbcu, 0x9bu, 0x86u, 0xd5u, 0xc8u, 0xefu, 0xf2u,
    0x49u, 0x54u, 0x73u, 0x6eu, 0x3du, 0x20u, 0x07u, 0x1au, 0x6cu, 0x71u, 0x56u, 0x4bu,
    0x18u, 0x05u, 0x22u, 0x3fu, 0x84u, 0x99u, 0xbeu, 0xa3u, 0xf0u, 0xedu, 0xcau, 0xd7u,
    0x35u, 0x28u, 0x0fu, 0x12u, 0x41u, 0x5cu, 0x7bu, 0x66u, 0xddu, 0xc0u, 0xe7u, 0xfau,
    0xa9u, 0xb4u, 0x93u, 0x8eu, 0xf8u, 0xe5u, 0xc2u, 0xdfu, 0x8cu, 0x91u, 0xb6u, 0xabu,
    0x10u, 0x0du, 0x2au, 0x37u, 0x64u, 0x79u, 0x5eu, 0x43u, 0xb2u, 0xafu, 0x88u, 0x95u,
    0xc6u, 0xdbu, 0xfcu, 0xe1u, 0x5au, 0x47u, 0x60u, 0x7du, 0x2eu, 0x33u, 0x14u, 0x09u,
    0x7fu, 0x62u, 0x45u, 0x58u, 0x0bu, 0x16u, 0x31u, 0x2cu, 0x97u, 0x8au, 0xadu, 0xb0u,
    0xe3u, 0xfeu, 0xd9u, 0xc4u,
};

uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data_p, size_t size)
{
    size_t i;

    for (i = 0u; i < size; i++) {
        crc = (uint16_t)((uint16_t)(crc << 8) ^ ddmr_crc16_table[(uint8_t)((crc >> 8) ^ data_p[i])]);
    }

    return crc;
}

static void put_u32(uint8_t *b_p, uint32_t v)
{
    b_p[0] = (uint8_t)(v & 0xffu);
    b_p[1] = (uint8_t)((v >> 8) & 0xffu);
    b_p[2] = (uint8_t)((v >> 16) & 0xffu);
    b_p[3] = (uint8_t)((v >> 24) & 0xffu);
}

static uint32_t get_u32(const uint8_t *b_p)
{
    return (uint32_t)b_p[0] | ((uint32_t)b_p[1] << 8) | ((uint32_t)b_p[2] << 16) | ((uint32_t)b_p[3] << 24);
}

static uint16_t frame_crc(const uint8_t *data_p)
{
    return (uint16_t)((uint16_t)data_p[0] | (uint16_t)((uint16_t)data_p[1] << 8));
}

uint16_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p, uint32_t n, uint32_t s_sender,
                      uint32_t s_receiver)
{
    uint8_t tail[14];
    uint16_t crc;

    put_u32(&tail[0], n);
    put_u32(&tail[4], s_sender);
    put_u32(&tail[8], s_receiver);
    tail[12] = (uint8_t)(data_id & 0xffu);
    tail[13] = (uint8_t)(data_id >> 8);
    crc = ddmr_crc16(0xffffu, &data_p[2], DDMR_FRAME_DLC - 2u);

    return ddmr_crc16(crc, tail, sizeof(tail));
}

void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p, uint32_t n, uint32_t s_sender, uint32_t s_receiver)
{
    uint16_t crc = ddmr_e2e_crc(data_id, data_p, n, s_sender, s_receiver);

    data_p[0] = (uint8_t)(crc & 0xffu);
    data_p[1] = (uint8_t)(crc >> 8);
}

void ddmr_e2e_seal(const ddmr_e2e_session_t *session_p, uint16_t data_id, uint8_t *data_p,
                   uint8_t counter_bits, uint32_t n)
{
    uint16_t mask = (uint16_t)((1u << counter_bits) - 1u);
    uint16_t word = (uint16_t)((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8));

    word = (uint16_t)((word & (uint16_t)~mask) | ((uint16_t)n & mask));
    data_p[2] = (uint8_t)(word & 0xffu);
    data_p[3] = (uint8_t)(word >> 8);
    ddmr_e2e_protect(data_id, data_p, n, session_p->own, session_p->peer);
}

uint16_t ddmr_e2e_crc_v2(uint16_t data_id, const uint8_t *data_p)
{
    uint8_t id_bytes[2];
    uint16_t crc;

    id_bytes[0] = (uint8_t)(data_id & 0xffu);
    id_bytes[1] = (uint8_t)(data_id >> 8);
    crc = ddmr_crc16(0xffffu, &data_p[2], DDMR_FRAME_DLC - 2u);

    return ddmr_crc16(crc, id_bytes, 2u);
}

uint8_t ddmr_e2e_crc8_v1(uint16_t data_id, const uint8_t *data_p)
{
    uint8_t crc = ddmr_crc8_table[(uint8_t)(0xffu ^ (data_id & 0xffu))];
    uint8_t i;

    crc = ddmr_crc8_table[(uint8_t)(crc ^ (uint8_t)(data_id >> 8))];
    for (i = 1u; i < DDMR_FRAME_DLC; i++) {
        crc = ddmr_crc8_table[(uint8_t)(crc ^ data_p[i])];
    }

    return (uint8_t)(crc ^ 0xffu);
}

uint8_t ddmr_e2e_old_version(uint16_t data_id, const uint8_t *data_p, int heartbeat)
{
    if ((data_p[3] != DDMR_PROTOCOL_VERSION) && (ddmr_e2e_crc_v2(data_id, data_p) == frame_crc(data_p))) {
        return data_p[3];
    }
    if ((heartbeat != 0) && (ddmr_e2e_crc8_v1(data_id, data_p) == data_p[0])) {
        return 1u;
    }

    return 0u;
}

uint16_t ddmr_e2e_counter(const uint8_t *data_p, uint8_t counter_bits)
{
    uint16_t mask = (uint16_t)((1u << counter_bits) - 1u);

    return (uint16_t)(((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8)) & mask);
}

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p)
{
    state_p->last_n = 0u;
    state_p->last_tick = 0u;
    state_p->synced = 0u;
    state_p->timed = 0u;
}

int ddmr_e2e_rx_resync_to(ddmr_e2e_rx_state_t *state_p, uint32_t n_next)
{
    if (n_next == 0u) {
        return 0;
    }
    if ((state_p->synced != 0u) && ((uint32_t)(n_next - 1u) <= state_p->last_n)) {
        return 0;
    }
    state_p->last_n = n_next - 1u;
    state_p->synced = 1u;
    state_p->timed = 0u;

    return 1;
}

static ddmr_rx_status_t bad_crc(uint16_t data_id, const uint8_t *data_p, uint8_t opts,
                                ddmr_e2e_rx_info_t *info_p)
{
    uint8_t v = 0u;

    if ((opts & DDMR_E2E_VERSIONED) != 0u) {
        v = ddmr_e2e_old_version(data_id, data_p, 1);
    }
    if (v != 0u) {
        if (info_p != NULL) {
            info_p->peer_version = v;
        }
        return DDMR_RX_WRONG_VERSION;
    }

    return DDMR_RX_BAD_CRC;
}

ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                const ddmr_e2e_session_t *session_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t counter_bits,
                                uint16_t window,
                                uint8_t opts,
                                ddmr_e2e_rx_info_t *info_p)
{
    uint16_t mask;
    uint16_t half;
    uint16_t counter;
    uint16_t delta;
    uint32_t last;
    uint32_t cand;

    if (info_p != NULL) {
        info_p->n = 0u;
        info_p->lost = 0u;
        info_p->peer_version = 0u;
    }
    if (dlc != DDMR_FRAME_DLC) {
        return DDMR_RX_WRONG_DLC;
    }
    if (session_p->peer == 0u) {
        /* nothing from the peer can be checked; a protocol-1/2 heartbeat is told apart */
        return (bad_crc(data_id, data_p, opts, info_p) == DDMR_RX_WRONG_VERSION) ? DDMR_RX_WRONG_VERSION
                                                                               : DDMR_RX_WRONG_SESSION;
    }

    mask = (uint16_t)((1u << counter_bits) - 1u);
    half = (uint16_t)((1u << (counter_bits - 1u)) - 1u);
    if ((window == 0u) || (window > half)) {
        window = half;
    }
    /* L = -1 (nothing accepted in this pair) is 0xFFFFFFFF here: its low bits are the
     * mask, so delta is (c + 1) mod 2^bits as for the spec's -1 */
    last = (state_p->synced != 0u) ? state_p->last_n : 0xFFFFFFFFu;
    counter = ddmr_e2e_counter(data_p, counter_bits);
    delta = (uint16_t)((uint16_t)(counter - (uint16_t)last) & mask);

    if ((state_p->synced == 0u) && ((delta == 0u) || (delta > window))) {
        /* n' would be -1 or below: n starts at 0 in a pair, such a frame was never sent */
        return bad_crc(data_id, data_p, opts, info_p);
    }
    if (delta == 0u) {
        cand = last;
    } else if (delta <= window) {
        cand = last + delta;
    } else {
        uint32_t back = (uint32_t)((uint16_t)((uint16_t)last - counter) & mask);

        if (back > last) { /* the newest older n with these bits would be negative */
            return bad_crc(data_id, data_p, opts, info_p);
        }
        cand = last - back;
    }
    if (ddmr_e2e_crc(data_id, data_p, cand, session_p->peer, session_p->own) != frame_crc(data_p)) {
        return bad_crc(data_id, data_p, opts, info_p);
    }
    if (((opts & DDMR_E2E_VERSIONED) != 0u) && (data_p[3] != DDMR_PROTOCOL_VERSION)) {
        if (info_p != NULL) {
            info_p->peer_version = data_p[3];
        }
        return DDMR_RX_WRONG_VERSION;
    }
    if (delta == 0u) {
        return DDMR_RX_REPEAT;
    }
    if (delta > window) {
        return DDMR_RX_STALE;
    }
    state_p->last_n = cand;
    state_p->synced = 1u;
    if (info_p != NULL) {
        info_p->n = cand;
        info_p->lost = (uint16_t)(delta - 1u);
    }

    return (delta == 1u) ? DDMR_RX_OK : DDMR_RX_SKIP;
}

uint16_t ddmr_e2e_fresh_window(uint32_t elapsed_ticks, uint8_t counter_bits)
{
    uint32_t half = (1u << (counter_bits - 1u)) - 1u;
    uint32_t w = half;

    if (elapsed_ticks < half) {
        w = elapsed_ticks + DDMR_FRESHNESS_SLACK_PERIODS;
        if (w > half) {
            w = half;
        }
    }

    return (uint16_t)w;
}

ddmr_rx_status_t ddmr_e2e_check_fresh(ddmr_e2e_rx_state_t *state_p,
                                      const ddmr_e2e_session_t *session_p,
                                      uint16_t data_id,
                                      const uint8_t *data_p,
                                      uint8_t dlc,
                                      uint8_t counter_bits,
                                      uint32_t now_tick,
                                      uint8_t opts,
                                      ddmr_e2e_rx_info_t *info_p)
{
    uint16_t window = 0u;
    ddmr_rx_status_t status;

    if ((state_p->synced != 0u) && (state_p->timed != 0u)) {
        window = ddmr_e2e_fresh_window((uint32_t)(now_tick - state_p->last_tick), counter_bits);
    }
    status = ddmr_e2e_check(state_p, session_p, data_id, data_p, dlc, counter_bits, window, opts, info_p);
    if (ddmr_rx_accepted(status) != 0) {
        state_p->last_tick = now_tick;
        state_p->timed = 1u;
    }

    return status;
}

void ddmr_e2e_session_init(ddmr_e2e_session_t *session_p, uint32_t own)
{
    session_p->own = own;
    session_p->peer = 0u;
    session_p->hello_from = 0u;
    session_p->peer_floor = 0u;
}

int ddmr_e2e_session_renew(ddmr_e2e_session_t *session_p)
{
    if (session_p->own == 0xFFFFFFFFu) {
        return -1;
    }
    session_p->own = session_p->own + 1u;

    return 0;
}

ddmr_rx_status_t ddmr_e2e_session_rx(ddmr_e2e_session_t *session_p,
                                     uint16_t data_id,
                                     const uint8_t *data_p,
                                     uint8_t dlc,
                                     uint8_t *events_p,
                                     uint8_t *version_p)
{
    uint32_t s;
    uint16_t got;
    uint8_t v;

    *events_p = 0u;
    if (dlc != DDMR_FRAME_DLC) {
        return DDMR_RX_WRONG_DLC;
    }
    s = get_u32(&data_p[4]);
    got = frame_crc(data_p);
    if (ddmr_e2e_crc(data_id, data_p, 0u, s, session_p->own) == got) {
        /* folded with our session: sent after the peer learnt this boot's session */
        if (data_p[3] != DDMR_PROTOCOL_VERSION) {
            if (version_p != NULL) {
                *version_p = data_p[3];
            }
            return DDMR_RX_WRONG_VERSION;
        }
        if (s < session_p->peer_floor) {
            return DDMR_RX_STALE; /* older than a session the peer named since our boot */
        }
        if ((s == session_p->peer) && (s != 0u)) {
            session_p->peer_floor = s;
            return DDMR_RX_OK; /* a refresh */
        }
        if (s <= session_p->peer) { /* s 0 is no session */
            return DDMR_RX_STALE; /* an older session of the peer, replayed */
        }
        session_p->peer_floor = s;
        *events_p = (uint8_t)(DDMR_SESSION_PAIR | DDMR_SESSION_REPLY
                              | ((session_p->peer != 0u) ? DDMR_SESSION_NEW : 0u));
        session_p->peer = s;
        session_p->hello_from = 0u;
        return DDMR_RX_OK;
    }
    if (ddmr_e2e_crc(data_id, data_p, 0u, s, 0u) == got) {
        /* a hello: the peer knows no session of ours */
        if (data_p[3] != DDMR_PROTOCOL_VERSION) {
            if (version_p != NULL) {
                *version_p = data_p[3];
            }
            return DDMR_RX_WRONG_VERSION;
        }
        if ((s == 0u) || (s < session_p->peer) || (s < session_p->peer_floor)) {
            return DDMR_RX_STALE;
        }
        session_p->peer_floor = s;
        if (s == session_p->peer) {
            return DDMR_RX_OK; /* sent before the peer learnt ours, crossing its answer: nothing changes */
        }
        if (session_p->peer != 0u) { /* the peer rebooted: its earlier session is over */
            *events_p = (uint8_t)(DDMR_SESSION_NEW | DDMR_SESSION_PAIR);
            session_p->peer = 0u;
        }
        *events_p = (uint8_t)(*events_p | DDMR_SESSION_REPLY);
        session_p->hello_from = s;
        return DDMR_RX_OK;
    }
    v = ddmr_e2e_old_version(data_id, data_p, 0);
    if (v != 0u) {
        if (version_p != NULL) {
            *version_p = v;
        }
        return DDMR_RX_WRONG_VERSION;
    }

    return DDMR_RX_BAD_CRC;
}

uint32_t ddmr_e2e_session_fold(ddmr_e2e_session_t *session_p, int reply)
{
    uint32_t fold = session_p->peer;

    if ((fold == 0u) && (reply != 0)) {
        fold = session_p->hello_from;
    }
    if (reply != 0) {
        session_p->hello_from = 0u;
    }

    return fold;
}

void ddmr_e2e_session_frame(ddmr_e2e_session_t *session_p, uint16_t data_id, uint8_t counter, int reply,
                            uint8_t *data_p)
{
    uint32_t fold = ddmr_e2e_session_fold(session_p, reply);

    data_p[2] = counter;
    data_p[3] = (uint8_t)DDMR_PROTOCOL_VERSION;
    put_u32(&data_p[4], session_p->own);
    ddmr_e2e_protect(data_id, data_p, 0u, session_p->own, fold);
}
