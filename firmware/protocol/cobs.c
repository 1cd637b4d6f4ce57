#include "cobs.h"

size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t o = 0, code_at = 0;
    uint8_t code = 1;
    if (cap < 1)
        return 0;
    code_at = o++;
    for (size_t i = 0; i < n; ++i) {
        if (in[i] == 0) {
            out[code_at] = code;
            if (o >= cap)
                return 0;
            code_at = o++;
            code = 1;
        } else {
            if (o >= cap)
                return 0;
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                if (o >= cap)
                    return 0;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

cobs_status_t cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_n)
{
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0)
            return COBS_ZERO_INSIDE;
        size_t end = i + code;
        if (end > n)
            return COBS_TRUNCATED;
        for (size_t k = i + 1; k < end; ++k) {
            if (in[k] == 0)
                return COBS_ZERO_INSIDE;
            if (o >= cap)
                return COBS_NO_ROOM;
            out[o++] = in[k];
        }
        i = end;
        if (code != 0xFF && i < n) {
            if (o >= cap)
                return COBS_NO_ROOM;
            out[o++] = 0;
        }
    }
    *out_n = o;
    return COBS_OK;
}
