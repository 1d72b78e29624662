/**
 * ddmr_e2e.c - see ddmr_e2e.h. Allocation free, no floating point, MISRA-friendly style.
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

uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data_p, size_t size)
{
    size_t i;

    for (i = 0u; i < size; i++) {
        crc = (uint16_t)((uint16_t)(crc << 8) ^ ddmr_crc16_table[(uint8_t)((crc >> 8) ^ data_p[i])]);
    }

    return crc;
}

uint16_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p)
{
    uint8_t id_bytes[2];
    uint16_t crc;

    id_bytes[0] = (uint8_t)(data_id & 0xffu);
    id_bytes[1] = (uint8_t)(data_id >> 8);
    crc = ddmr_crc16(0xffffu, &data_p[2], DDMR_FRAME_DLC - 2u);

    return ddmr_crc16(crc, id_bytes, 2u);
}

void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p)
{
    uint16_t crc = ddmr_e2e_crc(data_id, data_p);

    data_p[0] = (uint8_t)(crc & 0xffu);
    data_p[1] = (uint8_t)(crc >> 8);
}

uint16_t ddmr_e2e_counter(const uint8_t *data_p, uint8_t counter_bits)
{
    uint16_t mask = (uint16_t)((1u << counter_bits) - 1u);

    return (uint16_t)(((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8)) & mask);
}

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p)
{
    state_p->last_tick = 0u;
    state_p->last_counter = 0u;
    state_p->synced = 0u;
    state_p->timed = 0u;
}

ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t counter_bits,
                                uint16_t window,
                                uint16_t *lost_p)
{
    uint16_t mask;
    uint16_t half;
    uint16_t counter;
    uint16_t delta;
    ddmr_rx_status_t status;

    if (lost_p != NULL) {
        *lost_p = 0u;
    }

    if (dlc != DDMR_FRAME_DLC) {
        return DDMR_RX_WRONG_DLC;
    }

    if (ddmr_e2e_crc(data_id, data_p) != (uint16_t)((uint16_t)data_p[0] | (uint16_t)((uint16_t)data_p[1] << 8))) {
        return DDMR_RX_BAD_CRC;
    }

    mask = (uint16_t)((1u << counter_bits) - 1u);
    half = (uint16_t)((1u << (counter_bits - 1u)) - 1u);
    if ((window == 0u) || (window > half)) {
        window = half;
    }
    counter = ddmr_e2e_counter(data_p, counter_bits);

    if (state_p->synced == 0u) {
        status = DDMR_RX_OK;
    } else {
        delta = (uint16_t)((uint16_t)(counter - state_p->last_counter) & mask);

        if (delta == 1u) {
            status = DDMR_RX_OK;
        } else if (delta == 0u) {
            return DDMR_RX_REPEAT;
        } else if (delta <= window) {
            status = DDMR_RX_SKIP;
            if (lost_p != NULL) {
                *lost_p = (uint16_t)(delta - 1u);
            }
        } else {
            return DDMR_RX_STALE;
        }
    }

    state_p->last_counter = counter;
    state_p->synced = 1u;

    return status;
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
                                      uint16_t data_id,
                                      const uint8_t *data_p,
                                      uint8_t dlc,
                                      uint8_t counter_bits,
                                      uint32_t now_tick,
                                      uint16_t *lost_p)
{
    uint16_t window = 0u;
    ddmr_rx_status_t status;

    if ((state_p->synced != 0u) && (state_p->timed != 0u)) {
        window = ddmr_e2e_fresh_window((uint32_t)(now_tick - state_p->last_tick), counter_bits);
    }
    status = ddmr_e2e_check(state_p, data_id, data_p, dlc, counter_bits, window, lost_p);
    if (ddmr_rx_accepted(status) != 0) {
        state_p->last_tick = now_tick;
        state_p->timed = 1u;
    }

    return status;
}

int ddmr_e2e_announce(const uint8_t *data_p, uint8_t *boot_p, uint8_t *version_p)
{
    int rebooted = 0;

    if (data_p[3] != DDMR_PROTOCOL_VERSION) {
        if (version_p != NULL) {
            *version_p = data_p[3];
        }
        return -1;
    }

    if (data_p[4] != *boot_p) {
        rebooted = (*boot_p != 0u) ? 1 : 0;
        *boot_p = data_p[4];
    }

    return rebooted;
}
