/* Frames of the rig protocol v2 (docs/rig-protocol.md section 2):
 *
 *     COBS( type:u8 | seq:u16 | len:u16 | payload[len] | crc32:u32 ) | 0x00      (little-endian)
 *
 * frame_build() writes one frame ready for the UART; frame_parser_feed() takes received bytes one at a
 * time and reports a frame, a bad frame (with the same reason classes as the Python codec) or nothing. */
#ifndef NNILC_FRAME_H
#define NNILC_FRAME_H
#include <stddef.h>
#include <stdint.h>
#include "cobs.h"

#define PROTOCOL_VERSION 2u /* v2: RIG_INFO ends with the controller's integrator index */
#define FRAME_MAX_PAYLOAD 1024u
#define FRAME_OVERHEAD 9u
#define FRAME_MAX_RAW (FRAME_MAX_PAYLOAD + FRAME_OVERHEAD)
#define FRAME_MAX_ENCODED (FRAME_MAX_RAW + 1u + FRAME_MAX_RAW / 254u)
#define FRAME_MAX_WIRE (FRAME_MAX_ENCODED + 1u)

enum {
    MSG_HELLO = 0x01, MSG_TABLE_BEGIN = 0x02, MSG_TABLE_CHUNK = 0x03, MSG_TABLE_END = 0x04, MSG_ARM = 0x05,
    MSG_START = 0x06, MSG_ABORT = 0x07, MSG_CLEAR = 0x08,
    MSG_RIG_INFO = 0x81, MSG_ACK = 0x82, MSG_NAK = 0x83, MSG_TABLE_CRC = 0x84, MSG_ARMED = 0x85, MSG_SAMPLES = 0x86,
    MSG_TRIAL_END = 0x87, MSG_ERROR = 0x8E, MSG_FAULT = 0x8F
};

typedef enum {
    FRAME_NONE = 0,       /* no complete frame yet */
    FRAME_OK = 1,
    FRAME_BAD_CRC = 2,
    FRAME_BAD_TRUNCATED = 3,
    FRAME_BAD_COBS = 4,
    FRAME_BAD_PAYLOAD = 5,
    FRAME_BAD_OVERSIZE = 6
} frame_status_t;

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint16_t len;
    uint8_t payload[FRAME_MAX_PAYLOAD];
} frame_t;

typedef struct {
    uint8_t buf[FRAME_MAX_ENCODED];
    size_t n;
    int dropping;
} frame_parser_t;

/* Build a frame into out (at least FRAME_MAX_WIRE bytes); returns its length with the delimiter, 0 on error. */
size_t frame_build(uint8_t type, uint16_t seq, const uint8_t *payload, uint16_t len, uint8_t *out, size_t cap);
/* Decode COBS bytes without the delimiter. */
frame_status_t frame_decode(const uint8_t *enc, size_t n, frame_t *f);
void frame_parser_init(frame_parser_t *p);
/* Feed one byte; returns FRAME_NONE, FRAME_OK (f filled) or a FRAME_BAD_* status. */
frame_status_t frame_parser_feed(frame_parser_t *p, uint8_t byte, frame_t *f);
const char *frame_status_name(frame_status_t s);

/* Little-endian helpers. */
void put_u16(uint8_t *p, uint16_t v);
void put_u32(uint8_t *p, uint32_t v);
void put_f64(uint8_t *p, double v);
uint16_t get_u16(const uint8_t *p);
uint32_t get_u32(const uint8_t *p);
double get_f64(const uint8_t *p);

#endif
