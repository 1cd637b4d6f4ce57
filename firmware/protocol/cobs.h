/* COBS, consistent overhead byte stuffing (Cheshire & Baker, IEEE/ACM Trans. Netw. 7(2), 1999).
 * The encoding holds no 0x00, so 0x00 delimits frames; n bytes encode to at most n + 1 + n/254 bytes.
 * Byte-for-byte the same algorithm as nnilc_opt.rig.serial.protocol.cobs_encode (tested on recorded frames). */
#ifndef NNILC_COBS_H
#define NNILC_COBS_H
#include <stddef.h>
#include <stdint.h>

#define COBS_MAX_ENCODED(n) ((n) + 1u + (n) / 254u)

typedef enum { COBS_OK = 0, COBS_ZERO_INSIDE = 1, COBS_TRUNCATED = 2, COBS_NO_ROOM = 3 } cobs_status_t;

/* Encode n bytes of in into out (capacity cap); returns the encoded length, 0 when out is too small. */
size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
/* Decode n COBS bytes (no delimiter) into out (capacity cap); *out_n receives the decoded length. */
cobs_status_t cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_n);

#endif
