/* Cross-test tool of the C codec against the Python one (tests/test_firmware.py).
 *
 *   codec_tool decode WIRE.bin OUT.txt   one line per delimited piece: "OK type seq payload_hex" or "BAD reason"
 *   codec_tool encode SPEC.txt OUT.bin   lines "type seq payload_hex" -> wire bytes (COBS frames)
 *   codec_tool session IN.bin OUT.bin [CTL.txt]
 *                                        feed host bytes to the firmware (host HAL), write what it answers; the
 *                                        position follows 2 sin(0.07 k) mm during a trial; CTL.txt (optional):
 *                                        "ts n_c integrator" then Ac (row-major), Br, By, Cc, Dr, Dy */
#include <math.h>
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
static int session(const char *in, const char *out, const char *ctl)
{
    fw_config_t cfg = {.ts = 1e-3, .v_min = -1.5, .v_max = 1.5, .stroke_mm = 400.0, .u_abs_max = 400.0,
                       .architecture = 0, .name = "reference firmware (host)"};
    fw_set_pi(&cfg, 0.12, 0.5e-3);
    if (ctl) {
        FILE *c = fopen(ctl, "r");
        unsigned n, integ;
        int ok = c && fscanf(c, "%lf %u %u", &cfg.ts, &n, &integ) == 3 && n >= 1 && n <= FW_NC_MAX;
        if (ok) {
            cfg.n_c = (uint8_t)n;
            cfg.integrator = (uint8_t)integ;
            for (unsigned i = 0; ok && i < n * n; ++i) ok = fscanf(c, "%lf", &cfg.Ac[i / n][i % n]) == 1;
            for (unsigned i = 0; ok && i < n; ++i) ok = fscanf(c, "%lf", &cfg.Br[i]) == 1;
            for (unsigned i = 0; ok && i < n; ++i) ok = fscanf(c, "%lf", &cfg.By[i]) == 1;
            for (unsigned i = 0; ok && i < n; ++i) ok = fscanf(c, "%lf", &cfg.Cc[i]) == 1;
            ok = ok && fscanf(c, "%lf %lf", &cfg.Dr, &cfg.Dy) == 2;
        }
        if (c) fclose(c);
        if (!ok) { fprintf(stderr, "%s: bad controller file\n", ctl); return 2; }
    }
    size_t n;
    unsigned char *b = slurp(in, &n);
    host_reset();
    if (fw_init(&fw, &cfg) != 0) { fprintf(stderr, "fw_init refused the controller\n"); return 2; }
    fw_rx_bytes(&fw, b, n);
    for (unsigned k = 0; fw.state == ST_RUNNING; ++k) {
        host_position_mm = 2.0 * sin(0.07 * k);
        fw_tick(&fw);
    }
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
    if ((argc == 4 || argc == 5) && strcmp(argv[1], "session") == 0)
        return session(argv[2], argv[3], argc == 5 ? argv[4] : NULL);
    fprintf(stderr, "usage: codec_tool decode|encode IN OUT | session IN OUT [CTL]\n");
    return 2;
}
