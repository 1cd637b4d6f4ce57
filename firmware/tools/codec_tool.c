/* Cross-test tool of the C codec against the Python one (tests/test_firmware.py).
 *
 *   codec_tool decode WIRE.bin OUT.txt   one line per delimited piece: "OK type seq payload_hex" or "BAD reason"
 *   codec_tool encode SPEC.txt OUT.bin   lines "type seq payload_hex" -> wire bytes (COBS frames)
 *   codec_tool session IN.bin OUT.bin    feed host bytes to the firmware (host HAL), write what it answers */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "../app/trial.h"
#include "../hal/host.h"
#include "../protocol/frame.h"

static unsigned char *slurp(const char *path, size_t *n)
{
    FILE *f = fopen(path, "rb");
    if (!f) { perror(path); exit(2); }
    fseek(f, 0, SEEK_END);
    long len = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *b = malloc((size_t)len + 1);
    if (!b || fread(b, 1, (size_t)len, f) != (size_t)len) { perror(path); exit(2); }
    fclose(f);
    *n = (size_t)len;
    return b;
}

static int decode(const char *in, const char *out)
{
    size_t n;
    unsigned char *b = slurp(in, &n);
    FILE *o = fopen(out, "w");
    frame_parser_t p;
    static frame_t f;
    frame_parser_init(&p);
    for (size_t i = 0; i < n; ++i) {
        frame_status_t s = frame_parser_feed(&p, b[i], &f);
        if (s == FRAME_OK) {
            fprintf(o, "OK %u %u ", f.type, f.seq);
            for (unsigned k = 0; k < f.len; ++k) fprintf(o, "%02x", f.payload[k]);
            fprintf(o, "\n");
        } else if (s != FRAME_NONE) {
            fprintf(o, "BAD %s\n", frame_status_name(s));
        }
    }
    fclose(o);
    free(b);
    return 0;
}

static int encode(const char *in, const char *out)
{
    FILE *i = fopen(in, "r"), *o = fopen(out, "wb");
    static char line[2 * FRAME_MAX_PAYLOAD + 64];
    static uint8_t payload[FRAME_MAX_PAYLOAD], wire[FRAME_MAX_WIRE];
    if (!i || !o) { perror("open"); return 2; }
    while (fgets(line, sizeof line, i)) {
        unsigned type, seq;
        char hex[2 * FRAME_MAX_PAYLOAD + 2] = "";
        if (sscanf(line, "%u %u %2050s", &type, &seq, hex) < 2) continue;
        size_t len = strlen(hex) / 2;
        for (size_t k = 0; k < len; ++k) { unsigned v; sscanf(hex + 2 * k, "%2x", &v); payload[k] = (uint8_t)v; }
        size_t n = frame_build((uint8_t)type, (uint16_t)seq, payload, (uint16_t)len, wire, sizeof wire);
        if (n == 0) return 3;
        fwrite(wire, 1, n, o);
    }
    fclose(i);
    fclose(o);
    return 0;
}

static fw_t fw;
static int session(const char *in, const char *out)
{
    static const fw_config_t cfg = {1e-3, -1.5, 1.5, 400.0, 400.0, 0, 0.12, 0.5e-3, "reference firmware (host)"};
    size_t n;
    unsigned char *b = slurp(in, &n);
    host_reset();
    fw_init(&fw, &cfg);
    fw_rx_bytes(&fw, b, n);
    while (fw.state == ST_RUNNING) fw_tick(&fw);
    FILE *o = fopen(out, "wb");
    fwrite(host_tx, 1, host_tx_n, o);
    fclose(o);
    free(b);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 4 && strcmp(argv[1], "decode") == 0) return decode(argv[2], argv[3]);
    if (argc == 4 && strcmp(argv[1], "encode") == 0) return encode(argv[2], argv[3]);
    if (argc == 4 && strcmp(argv[1], "session") == 0) return session(argv[2], argv[3]);
    fprintf(stderr, "usage: codec_tool decode|encode|session IN OUT\n");
    return 2;
}
