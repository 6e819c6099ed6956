/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0x0000.
 * Check value: CRC("123456789") = 0x29B1. Nibble table: 32 bytes of const data, two table
 * steps per byte (small enough for the AVR's flash, fast enough for the M4). */
#include "crc16.h"

static const uint16_t k_crc_nibble[16] = {
    0x0000u, 0x1021u, 0x2042u, 0x3063u, 0x4084u, 0x50A5u, 0x60C6u, 0x70E7u,
    0x8108u, 0x9129u, 0xA14Au, 0xB16Bu, 0xC18Cu, 0xD1ADu, 0xE1CEu, 0xF1EFu,
};

uint16_t sl_crc16_ccitt_false(const uint8_t *data, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;

    if (data == NULL) {
        return crc;
    }
    for (i = 0u; i < n; ++i) {
        const uint8_t b = data[i];
        crc = (uint16_t)((uint16_t)(crc << 4) ^ k_crc_nibble[((crc >> 12) ^ (uint16_t)(b >> 4)) & 0x0Fu]);
        crc = (uint16_t)((uint16_t)(crc << 4) ^ k_crc_nibble[((crc >> 12) ^ (uint16_t)(b & 0x0Fu)) & 0x0Fu]);
    }
    return crc;
}
