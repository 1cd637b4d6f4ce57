/* CRC-32 (zlib / IEEE 802.3: reflected polynomial 0xEDB88320, init and final XOR 0xFFFFFFFF).
 * Protocol v2, docs/rig-protocol.md section 2. Check value: crc32("123456789") = 0xCBF43926. */
#ifndef NNILC_CRC32_H
#define NNILC_CRC32_H
#include <stddef.h>
#include <stdint.h>

/* Continue a CRC: crc32_update(0, data, n) is the CRC of data; chaining calls gives the CRC of the concatenation. */
uint32_t crc32_update(uint32_t crc, const uint8_t *data, size_t n);

#endif
