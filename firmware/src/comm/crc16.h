/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0. Check("123456789") = 0x29B1. */
#ifndef SL_CRC16_H
#define SL_CRC16_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

uint16_t sl_crc16_ccitt_false(const uint8_t *data, size_t n);

#ifdef __cplusplus
}
#endif

#endif
