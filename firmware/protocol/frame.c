#include "frame.h"
#include <string.h>
#include "crc32.h"

void put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
void put_u32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; ++i) p[i] = (uint8_t)(v >> (8 * i)); }
uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
uint32_t get_u32(const uint8_t *p) { return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24); }

void put_f64(uint8_t *p, double v)
{
    uint64_t u;
    memcpy(&u, &v, 8);
    for (int i = 0; i < 8; ++i) p[i] = (uint8_t)(u >> (8 * i));
}

double get_f64(const uint8_t *p)
{
    uint64_t u = 0;
    double v;
    for (int i = 0; i < 8; ++i) u |= (uint64_t)p[i] << (8 * i);
    memcpy(&v, &u, 8);
    return v;
}

size_t frame_build(uint8_t type, uint16_t seq, const uint8_t *payload, uint16_t len, uint8_t *out, size_t cap)
{
    uint8_t raw[FRAME_MAX_RAW];
    if (len > FRAME_MAX_PAYLOAD)
        return 0;
    raw[0] = type;
    put_u16(raw + 1, seq);
    put_u16(raw + 3, len);
    if (len)
        memcpy(raw + 5, payload, len);
    put_u32(raw + 5 + len, crc32_update(0, raw, 5u + len));
    size_t n = cobs_encode(raw, 9u + len, out, cap);
    if (n == 0 || n >= cap)
        return 0;
    out[n] = 0;
    return n + 1;
}

frame_status_t frame_decode(const uint8_t *enc, size_t n, frame_t *f)
{
    uint8_t raw[FRAME_MAX_ENCODED];
    size_t m = 0;
    if (n > FRAME_MAX_ENCODED)
        return FRAME_BAD_OVERSIZE;
    cobs_status_t cs = cobs_decode(enc, n, raw, sizeof raw, &m);
    if (cs == COBS_TRUNCATED)
        return FRAME_BAD_TRUNCATED;
    if (cs != COBS_OK)
        return FRAME_BAD_COBS;
    if (m < FRAME_OVERHEAD)
        return FRAME_BAD_TRUNCATED;
    uint16_t len = get_u16(raw + 3);
    if (len > FRAME_MAX_PAYLOAD)
        return FRAME_BAD_PAYLOAD;
    if (m < FRAME_OVERHEAD + (size_t)len)
        return FRAME_BAD_TRUNCATED;
    if (m > FRAME_OVERHEAD + (size_t)len)
        return FRAME_BAD_PAYLOAD;
    if (get_u32(raw + 5 + len) != crc32_update(0, raw, 5u + len))
        return FRAME_BAD_CRC;
    f->type = raw[0];
    f->seq = get_u16(raw + 1);
    f->len = len;
    memcpy(f->payload, raw + 5, len);
    return FRAME_OK;
}

void frame_parser_init(frame_parser_t *p) { p->n = 0; p->dropping = 0; }

frame_status_t frame_parser_feed(frame_parser_t *p, uint8_t byte, frame_t *f)
{
    if (byte == 0) {
        frame_status_t s = FRAME_NONE;
        if (!p->dropping && p->n > 0)
            s = frame_decode(p->buf, p->n, f);
        p->n = 0;
        p->dropping = 0;
        return s;
    }
    if (p->dropping)
        return FRAME_NONE;
    if (p->n >= FRAME_MAX_ENCODED) { /* no delimiter in sight: garbage; resynchronise at the next 0x00 */
        p->n = 0;
        p->dropping = 1;
        return FRAME_BAD_OVERSIZE;
    }
    p->buf[p->n++] = byte;
    return FRAME_NONE;
}

const char *frame_status_name(frame_status_t s)
{
    switch (s) {
    case FRAME_OK: return "ok";
    case FRAME_BAD_CRC: return "crc";
    case FRAME_BAD_TRUNCATED: return "truncated";
    case FRAME_BAD_COBS: return "cobs";
    case FRAME_BAD_PAYLOAD: return "payload";
    case FRAME_BAD_OVERSIZE: return "oversize";
    default: return "none";
    }
}
