/* Host unit tests of the codec and the trial state machine (make test). Each CHECK prints what failed. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "../app/trial.h"
#include "../hal/host.h"
#include "../protocol/cobs.h"
#include "../protocol/crc32.h"
#include "../protocol/frame.h"

static int failures = 0, checks = 0;
#define CHECK(c) do { ++checks; if (!(c)) { ++failures; printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #c); } } while (0)

static fw_t fw;
static const fw_config_t CFG = {.ts = 1e-3, .v_min = -1.5, .v_max = 1.5, .stroke_mm = 400.0, .u_abs_max = 400.0,
                                .architecture = 0, .n_c = 1, .Ac = {{1.0}}, .Br = {0.5e-3}, .By = {-0.5e-3},
                                .Cc = {1.0}, .Dr = 0.12, .Dy = -0.12, .integrator = 0, .name = "host test rig"};
static uint16_t host_seq;

static void host_send(uint8_t type, const uint8_t *p, uint16_t len)
{
    uint8_t wire[FRAME_MAX_WIRE];
    size_t n = frame_build(type, host_seq++, p, len, wire, sizeof wire);
    fw_rx_bytes(&fw, wire, n);
}

/* The frames the firmware sent since the last call, decoded. */
static int replies(frame_t *out, int max)
{
    frame_parser_t p;
    int k = 0;
    frame_parser_init(&p);
    for (size_t i = 0; i < host_tx_n && k < max; ++i)
        if (frame_parser_feed(&p, host_tx[i], &out[k]) == FRAME_OK) ++k;
    host_tx_n = 0;
    return k;
}

static frame_t rep[64];

static uint32_t upload(uint8_t t, const double *v, uint32_t n, uint16_t chunk)
{
    uint8_t p[FRAME_MAX_PAYLOAD];
    uint16_t chunks = (uint16_t)((n + chunk - 1) / chunk);
    p[0] = t; put_u32(p + 1, n); put_u16(p + 5, chunk); put_u16(p + 7, chunks);
    host_send(MSG_TABLE_BEGIN, p, 9);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_ACK);
    for (uint16_t i = 0; i < chunks; ++i) {
        uint16_t cnt = (uint16_t)((n - i * chunk) < chunk ? n - i * chunk : chunk);
        p[0] = t; put_u16(p + 1, i); put_u16(p + 3, cnt);
        for (uint16_t j = 0; j < cnt; ++j) put_f64(p + 5 + 8 * j, v[i * chunk + j]);
        host_send(MSG_TABLE_CHUNK, p, (uint16_t)(5 + 8 * cnt));
        CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_ACK && get_u16(rep[0].payload + 1) == i);
    }
    p[0] = t;
    host_send(MSG_TABLE_END, p, 1);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_TABLE_CRC);
    return get_u32(rep[0].payload + 5);
}

static uint32_t crc_of(const double *v, uint32_t n)
{
    uint8_t b[8];
    uint32_t c = 0;
    for (uint32_t i = 0; i < n; ++i) { put_f64(b, v[i]); c = crc32_update(c, b, 8); }
    return c;
}

static int arm(uint32_t n, uint32_t cu, uint32_t cr)
{
    uint8_t p[12];
    put_u32(p, n); put_u32(p + 4, cu); put_u32(p + 8, cr);
    host_send(MSG_ARM, p, 12);
    CHECK(replies(rep, 64) == 1);
    return rep[0].type == MSG_ARMED ? 0 : (int)get_u16(rep[0].payload);
}

static void test_crc_cobs_frame(void)
{
    CHECK(crc32_update(0, (const uint8_t *)"123456789", 9) == 0xCBF43926u);
    uint8_t in[600], enc[700], dec[700];
    size_t m;
    for (int len = 0; len <= 600; len += 37) {
        for (int i = 0; i < len; ++i) in[i] = (uint8_t)((i * 7) % 5 == 0 ? 0 : i * 13 + 1);
        size_t n = cobs_encode(in, (size_t)len, enc, sizeof enc);
        CHECK(n > 0 && n <= COBS_MAX_ENCODED((size_t)len));
        CHECK(memchr(enc, 0, n) == NULL);
        CHECK(cobs_decode(enc, n, dec, sizeof dec, &m) == COBS_OK && m == (size_t)len && memcmp(in, dec, m) == 0);
    }
    uint8_t wire[FRAME_MAX_WIRE];
    frame_t f;
    frame_parser_t p;
    size_t n = frame_build(0x86, 513, (const uint8_t *)"ab\0cd", 5, wire, sizeof wire);
    frame_parser_init(&p);
    frame_status_t s = FRAME_NONE;
    for (size_t i = 0; i < n; ++i) s = frame_parser_feed(&p, wire[i], &f);
    CHECK(s == FRAME_OK && f.type == 0x86 && f.seq == 513 && f.len == 5 && memcmp(f.payload, "ab\0cd", 5) == 0);
    wire[4] ^= 0x20; /* a bit error */
    if (wire[4] == 0) wire[4] = 1;
    for (size_t i = 0; i < n; ++i) s = frame_parser_feed(&p, wire[i], &f);
    CHECK(s != FRAME_OK);
    /* garbage longer than any frame, then a good frame: resynchronised */
    int oversize = 0;
    for (int i = 0; i < 3000; ++i) oversize += frame_parser_feed(&p, (uint8_t)(i % 255 + 1), &f) == FRAME_BAD_OVERSIZE;
    CHECK(oversize == 1);
    frame_parser_feed(&p, 0, &f);
    n = frame_build(0x82, 7, (const uint8_t *)"x", 1, wire, sizeof wire);
    for (size_t i = 0; i < n; ++i) s = frame_parser_feed(&p, wire[i], &f);
    CHECK(s == FRAME_OK && f.seq == 7);
}

#define N 25
static void test_state_machine(void)
{
    static double r[N], u[N], z[N];
    for (int i = 0; i < N; ++i) { r[i] = 10.0 * sin(0.1 * i); u[i] = 0.5 * cos(0.2 * i); z[i] = 0.0; }
    host_reset();
    CHECK(fw_init(&fw, &CFG) == 0);
    uint8_t v = PROTOCOL_VERSION;
    host_send(MSG_HELLO, &v, 1);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_RIG_INFO && rep[0].payload[0] == PROTOCOL_VERSION);
    /* the PI of paper Eq. 17: n_c = 1, six doubles, the name, then the integrator index 0 */
    CHECK(rep[0].payload[54] == 1 && rep[0].len == 55 + 6 * 8 + 1 + 13 + 1 && rep[0].payload[rep[0].len - 1] == 0);
    /* ARM before any table: refused */
    CHECK(arm(N, 0, 0) == ERR_BAD_LENGTH && fw.state == ST_IDLE);
    uint32_t cr = upload(TABLE_REFERENCE, r, N, 8), cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(cr == crc_of(r, N) && cu == crc_of(u, N));
    /* a CRC mismatch: refused, learned zeroed */
    CHECK(arm(N, cu ^ 1u, cr) == ERR_CRC_MISMATCH && fw.state != ST_ARMED && fw_learned_max_abs(&fw) == 0.0);
    /* a value outside the limits: refused, learned zeroed */
    u[3] = 400.5;
    cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(arm(N, cu, cr) == ERR_OUT_OF_LIMITS && fw_learned_max_abs(&fw) == 0.0 && !fw.armed);
    u[3] = NAN;
    cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(arm(N, cu, cr) == ERR_OUT_OF_LIMITS && fw_learned_max_abs(&fw) == 0.0);
    u[3] = 0.1;
    cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(arm(N, cu, cr) == 0 && fw.state == ST_ARMED);
    /* run: N ticks, SAMPLES every 10, TRIAL_END with the stream's CRC; the command never leaves the limits */
    uint8_t p[4];
    put_u32(p, 7);
    host_send(MSG_START, p, 4);
    CHECK(fw.state == ST_RUNNING);
    host_position_mm = -300.0; /* a huge error: the request saturates */
    int sat = 0;
    for (int k = 0; k < N; ++k) {
        fw_tick(&fw);
        CHECK(host_last_command_V <= 1.5 && host_last_command_V >= -1.5);
        sat += host_last_command_V == 1.5;
    }
    CHECK(sat > 0);
    int nr = replies(rep, 64);
    CHECK(nr == 4 && rep[0].type == MSG_SAMPLES && rep[3].type == MSG_TRIAL_END);
    CHECK(get_u32(rep[3].payload) == 7 && get_u32(rep[3].payload + 4) == N && (get_u16(rep[3].payload + 8) & FLAG_SATURATED));
    uint32_t c = 0;
    for (int i = 0; i < 3; ++i) c = crc32_update(c, rep[i].payload + 5, (size_t)rep[i].payload[4] * FW_SAMPLE_BYTES);
    CHECK(c == get_u32(rep[3].payload + 10));
    CHECK(get_f64(rep[0].payload + 5 + 32) == u[0] && get_f64(rep[0].payload + 5) == r[0]);
    /* the table ran once: zeroed, DONE, START refused */
    CHECK(fw.state == ST_DONE && fw_learned_max_abs(&fw) == 0.0);
    host_send(MSG_START, p, 4);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_ERROR && get_u16(rep[0].payload) == ERR_BAD_STATE);
    /* out-of-order chunk: NAK */
    uint8_t b[9 + 8];
    b[0] = 0; put_u32(b + 1, N); put_u16(b + 5, 8); put_u16(b + 7, 4);
    host_send(MSG_TABLE_BEGIN, b, 9);
    replies(rep, 64);
    b[0] = 0; put_u16(b + 1, 1); put_u16(b + 3, 1); put_f64(b + 5, 0.0);
    host_send(MSG_TABLE_CHUNK, b, 13);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_NAK && rep[0].payload[3] == ERR_OUT_OF_ORDER);
    /* a hardware fault mid-trial: FAULT frame, learned zeroed, 0 V, CLEAR back to IDLE */
    cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(arm(N, cu, cr) == 0);
    host_send(MSG_START, p, 4);
    fw_tick(&fw);
    host_fault = 1;
    fw_tick(&fw);
    CHECK(fw.state == ST_FAULT && fw_learned_max_abs(&fw) == 0.0 && host_last_command_V == 0.0);
    nr = replies(rep, 64);
    CHECK(nr >= 1 && rep[nr - 1].type == MSG_FAULT);
    host_fault = 0;
    CHECK(arm(N, cu, cr) == ERR_BAD_STATE);
    host_send(MSG_CLEAR, NULL, 0);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_ACK && fw.state == ST_IDLE);
    /* ABORT mid-trial zeroes the learned signal */
    cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(arm(N, cu, cr) == 0);
    host_send(MSG_START, p, 4);
    fw_tick(&fw);
    host_send(MSG_ABORT, NULL, 0);
    CHECK(fw.state == ST_IDLE && fw_learned_max_abs(&fw) == 0.0);
    replies(rep, 64);
    /* a transmit overrun mid-trial: FAULT */
    cu = upload(TABLE_LEARNED, u, N, 8);
    CHECK(arm(N, cu, cr) == 0);
    host_send(MSG_START, p, 4);
    host_tx_limit = host_tx_n;
    for (int k = 0; k < 12; ++k) fw_tick(&fw);
    CHECK(fw.state == ST_FAULT && fw_learned_max_abs(&fw) == 0.0);
    host_tx_limit = HOST_TX_CAP;
    /* a corrupted host frame is answered with ERROR BAD_FRAME */
    replies(rep, 64);
    uint8_t wire[FRAME_MAX_WIRE];
    size_t n = frame_build(MSG_HELLO, 1, &v, 1, wire, sizeof wire);
    wire[2] ^= 0x40;
    if (wire[2] == 0) wire[2] = 3;
    fw_rx_bytes(&fw, wire, n);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_ERROR && get_u16(rep[0].payload) == ERR_BAD_FRAME);
    (void)z;
}

/* A two-state PID (integrator and filtered derivative) at 2 kHz: RIG_INFO carries its matrices and
 * integrator; the control law is the state space, with the integrator held while the request is saturated. */
static void test_state_space_controller(void)
{
    fw_config_t c = CFG;
    const double ts = 5e-4, kp = 0.12, ki = 0.5, kd = 2e-4, tf = 2e-3, a = tf / (tf + ts), b = kd / (tf + ts);
    c.ts = ts;
    c.n_c = 2;
    c.Ac[0][0] = 1.0; c.Ac[0][1] = 0.0; c.Ac[1][0] = 0.0; c.Ac[1][1] = a;
    c.Br[0] = ki * ts; c.Br[1] = 1.0; c.By[0] = -ki * ts; c.By[1] = -1.0;
    c.Cc[0] = 1.0; c.Cc[1] = b * (a - 1.0);
    c.Dr = kp + b; c.Dy = -(kp + b);
    c.integrator = 0;
    host_reset();
    CHECK(fw_init(&fw, &c) == 0);
    uint8_t v = PROTOCOL_VERSION;
    host_send(MSG_HELLO, &v, 1);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_RIG_INFO);
    CHECK(rep[0].payload[54] == 2 && rep[0].len == 55 + 12 * 8 + 1 + 13 + 1 && rep[0].payload[rep[0].len - 1] == 0);
    CHECK(get_f64(rep[0].payload + 55 + 3 * 8) == a && get_f64(rep[0].payload + 55 + 10 * 8) == kp + b);
    /* a saturating trial: a 50 mm step against y = 0 requests 6 V and more; the integrator is held */
    static double r[N], z[N];
    for (int i = 0; i < N; ++i) { r[i] = 50.0; z[i] = 0.0; }
    uint32_t cr = upload(TABLE_REFERENCE, r, N, 8), cu = upload(TABLE_LEARNED, z, N, 8);
    CHECK(arm(N, cu, cr) == 0);
    uint8_t p[4];
    put_u32(p, 1);
    host_send(MSG_START, p, 4);
    host_position_mm = 0.0;
    for (int k = 0; k < N; ++k) {
        fw_tick(&fw);
        CHECK(host_last_command_V <= 1.5 && host_last_command_V >= -1.5);
    }
    CHECK(fw.state == ST_DONE && fw.xc[0] == 0.0 && fw.xc[1] != 0.0); /* held integrator, running derivative */
    /* an invalid description (integrator index beyond n_c): FAULT for good, nothing but HELLO answered */
    c.integrator = 2;
    host_reset();
    CHECK(fw_init(&fw, &c) == -1 && fw.state == ST_FAULT);
    host_send(MSG_CLEAR, NULL, 0);
    CHECK(replies(rep, 64) == 1 && rep[0].type == MSG_ERROR && fw.state == ST_FAULT);
    CHECK(arm(N, cu, cr) == ERR_BAD_STATE && !fw.armed);
}

int main(void)
{
    test_crc_cobs_frame();
    test_state_machine();
    test_state_space_controller();
    printf("%d checks, %d failures\n", checks, failures);
    return failures != 0;
}
