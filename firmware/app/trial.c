#include "trial.h"
#include <math.h>
#include <string.h>
#include "../hal/hal.h"
#include "../protocol/crc32.h"

static void send(fw_t *fw, uint8_t type, const uint8_t *p, uint16_t len)
{
    uint8_t wire[FRAME_MAX_WIRE];
    size_t n = frame_build(type, fw->tx_seq++, p, len, wire, sizeof wire);
    if (n == 0 || hal_uart_write(wire, n) != 0) {
        fw->flags_or |= FLAG_TX_OVERRUN;
        if (fw->state == ST_RUNNING) { /* the stream cannot be trusted any more */
            fw->state = ST_FAULT;
            memset(fw->table[TABLE_LEARNED], 0, sizeof fw->table[TABLE_LEARNED]);
            fw->stored[TABLE_LEARNED] = 0;
            fw->armed = 0;
            hal_write_command_V(0.0);
        }
    }
}

static void ack(fw_t *fw, uint8_t of, uint16_t index)
{
    uint8_t p[3] = {of, 0, 0};
    put_u16(p + 1, index);
    send(fw, MSG_ACK, p, 3);
}

static void nak(fw_t *fw, uint8_t of, uint16_t index, uint8_t reason)
{
    uint8_t p[4] = {of, 0, 0, reason};
    put_u16(p + 1, index);
    send(fw, MSG_NAK, p, 4);
}

static void error_msg(fw_t *fw, uint8_t type, uint16_t code, const char *text)
{
    uint8_t p[2 + 200];
    size_t t = text ? strlen(text) : 0;
    if (t > 200) t = 200;
    put_u16(p, code);
    memcpy(p + 2, text, t);
    send(fw, type, p, (uint16_t)(2 + t));
}

static void zero_learned(fw_t *fw)
{
    memset(fw->table[TABLE_LEARNED], 0, sizeof fw->table[TABLE_LEARNED]);
    fw->stored[TABLE_LEARNED] = 0;
    fw->armed = 0;
}

void fw_set_pi(fw_config_t *cfg, double kp, double ki)
{
    memset(cfg->Ac, 0, sizeof cfg->Ac);
    memset(cfg->Br, 0, sizeof cfg->Br);
    memset(cfg->By, 0, sizeof cfg->By);
    memset(cfg->Cc, 0, sizeof cfg->Cc);
    cfg->n_c = 1;
    cfg->Ac[0][0] = 1.0;
    cfg->Br[0] = ki;
    cfg->By[0] = -ki;
    cfg->Cc[0] = 1.0;
    cfg->Dr = kp;
    cfg->Dy = -kp;
    cfg->integrator = 0;
}

static int controller_valid(const fw_config_t *c)
{
    if (c->n_c < 1 || c->n_c > FW_NC_MAX) return 0;
    if (c->integrator != FW_NO_INTEGRATOR && c->integrator >= c->n_c) return 0;
    if (!isfinite(c->Dr) || !isfinite(c->Dy) || !(c->ts > 0.0)) return 0;
    for (unsigned i = 0; i < c->n_c; ++i) {
        if (!isfinite(c->Br[i]) || !isfinite(c->By[i]) || !isfinite(c->Cc[i])) return 0;
        for (unsigned j = 0; j < c->n_c; ++j)
            if (!isfinite(c->Ac[i][j])) return 0;
    }
    return 1;
}

int fw_init(fw_t *fw, const fw_config_t *cfg)
{
    memset(fw, 0, sizeof *fw); /* boot: every table zero */
    fw->cfg = *cfg;
    fw->state = ST_IDLE;
    frame_parser_init(&fw->parser);
    if (!controller_valid(cfg)) { /* never run a trial with a controller that is not described */
        fw->state = ST_FAULT;
        fw->bad_config = 1;
        return -1;
    }
    return 0;
}

uint32_t fw_table_crc(const fw_t *fw, int t)
{
    uint8_t b[8];
    uint32_t c = 0;
    for (uint32_t i = 0; i < fw->n[t]; ++i) {
        put_f64(b, fw->table[t][i]);
        c = crc32_update(c, b, 8);
    }
    return c;
}

double fw_learned_max_abs(const fw_t *fw)
{
    double m = 0.0;
    if (!fw->stored[TABLE_LEARNED]) return 0.0;
    for (uint32_t i = 0; i < fw->n[TABLE_LEARNED]; ++i)
        if (fabs(fw->table[TABLE_LEARNED][i]) > m) m = fabs(fw->table[TABLE_LEARNED][i]);
    return m;
}

void fw_fault(fw_t *fw, uint16_t code, const char *text)
{
    zero_learned(fw);
    fw->state = ST_FAULT;
    fw->flags_or |= FLAG_FAULT;
    hal_write_command_V(0.0);
    error_msg(fw, MSG_FAULT, code, text);
}

static void rig_info(fw_t *fw)
{
    const fw_config_t *c = &fw->cfg;
    uint8_t p[FRAME_MAX_PAYLOAD];
    size_t o = 0, nl = c->name ? strlen(c->name) : 0;
    const unsigned n = c->n_c <= FW_NC_MAX ? c->n_c : FW_NC_MAX;
    if (nl > 64) nl = 64;
    p[o++] = PROTOCOL_VERSION;
    p[o++] = c->architecture;
    put_f64(p + o, c->ts); o += 8;
    put_f64(p + o, c->v_min); o += 8;
    put_f64(p + o, c->v_max); o += 8;
    put_f64(p + o, c->stroke_mm); o += 8;
    put_f64(p + o, c->u_abs_max); o += 8;
    put_u32(p + o, FW_N_MAX); o += 4;
    put_f64(p + o, 1.0); o += 8; /* time scale: real time */
    p[o++] = (uint8_t)n;         /* n_c, then Ac (row-major), Br, By, Cc, Dr, Dy */
    for (unsigned i = 0; i < n; ++i)
        for (unsigned j = 0; j < n; ++j) { put_f64(p + o, c->Ac[i][j]); o += 8; }
    for (unsigned i = 0; i < n; ++i) { put_f64(p + o, c->Br[i]); o += 8; }
    for (unsigned i = 0; i < n; ++i) { put_f64(p + o, c->By[i]); o += 8; }
    for (unsigned i = 0; i < n; ++i) { put_f64(p + o, c->Cc[i]); o += 8; }
    put_f64(p + o, c->Dr); o += 8;
    put_f64(p + o, c->Dy); o += 8;
    p[o++] = (uint8_t)nl;
    memcpy(p + o, c->name, nl);
    o += nl;
    p[o++] = c->integrator; /* v2: the state the anti-windup holds (0xFF none) */
    send(fw, MSG_RIG_INFO, p, (uint16_t)o);
}

/* The arming check: finite, |u| <= u_abs_max, |r| <= stroke/2, serial |r + u| <= stroke/2. */
static int tables_within_limits(const fw_t *fw, uint32_t n)
{
    const double half = fw->cfg.stroke_mm / 2.0;
    for (uint32_t i = 0; i < n; ++i) {
        double u = fw->table[TABLE_LEARNED][i], r = fw->table[TABLE_REFERENCE][i];
        if (!isfinite(u) || !isfinite(r)) return 0;
        if (fabs(u) > fw->cfg.u_abs_max || fabs(r) > half) return 0;
        if (fw->cfg.architecture == 0 && fabs(r + u) > half) return 0;
    }
    return 1;
}

static void on_table_begin(fw_t *fw, const frame_t *f)
{
    if (f->len != 9) { nak(fw, f->type, 0, ERR_BAD_LENGTH); return; }
    uint8_t t = f->payload[0];
    uint32_t n = get_u32(f->payload + 1);
    uint16_t chunk = get_u16(f->payload + 5), chunks = get_u16(f->payload + 7);
    if (fw->state == ST_RUNNING) { nak(fw, f->type, 0, ERR_BAD_STATE); return; }
    if (t > 1 || n < 1 || n > FW_N_MAX || chunk < 1 || chunk > FRAME_MAX_PAYLOAD / 8u - 1u
        || chunks != (n + chunk - 1u) / chunk) {
        nak(fw, f->type, 0, ERR_BAD_LENGTH);
        return;
    }
    fw->armed = 0; /* a new upload disarms */
    fw->stored[t] = 0;
    memset(fw->table[t], 0, sizeof fw->table[t]);
    fw->up_table = t; fw->up_n = n; fw->up_chunk = chunk; fw->up_chunks = chunks; fw->up_next = 0;
    fw->state = ST_TABLE;
    ack(fw, f->type, 0);
}

static void on_table_chunk(fw_t *fw, const frame_t *f)
{
    if (f->len < 5) { nak(fw, f->type, 0, ERR_BAD_LENGTH); return; }
    uint8_t t = f->payload[0];
    uint16_t idx = get_u16(f->payload + 1), cnt = get_u16(f->payload + 3);
    if (fw->state != ST_TABLE || t != fw->up_table) { nak(fw, f->type, idx, ERR_BAD_STATE); return; }
    if (idx != fw->up_next) { nak(fw, f->type, idx, ERR_OUT_OF_ORDER); return; }
    uint32_t b = (uint32_t)idx * fw->up_chunk;
    uint32_t want = fw->up_n - b < fw->up_chunk ? fw->up_n - b : fw->up_chunk;
    if (cnt != want || f->len != 5u + 8u * cnt) { nak(fw, f->type, idx, ERR_BAD_LENGTH); return; }
    for (uint32_t i = 0; i < cnt; ++i)
        fw->table[t][b + i] = get_f64(f->payload + 5 + 8 * i);
    fw->up_next++;
    ack(fw, f->type, idx);
}

static void on_table_end(fw_t *fw, const frame_t *f)
{
    if (f->len != 1 || fw->state != ST_TABLE || f->payload[0] != fw->up_table) { nak(fw, f->type, 0, ERR_BAD_STATE); return; }
    if (fw->up_next != fw->up_chunks) { nak(fw, f->type, 0, ERR_INCOMPLETE); return; }
    uint8_t t = fw->up_table, p[9];
    fw->n[t] = fw->up_n;
    fw->stored[t] = 1;
    fw->state = ST_IDLE;
    p[0] = t;
    put_u32(p + 1, fw->n[t]);
    put_u32(p + 5, fw_table_crc(fw, t));
    send(fw, MSG_TABLE_CRC, p, 9);
}

static void on_arm(fw_t *fw, const frame_t *f)
{
    if (f->len != 12) { error_msg(fw, MSG_ERROR, ERR_BAD_LENGTH, "ARM: payload"); return; }
    uint32_t n = get_u32(f->payload), cu = get_u32(f->payload + 4), cr = get_u32(f->payload + 8);
    if (fw->state != ST_IDLE && fw->state != ST_DONE && fw->state != ST_ARMED) {
        error_msg(fw, MSG_ERROR, ERR_BAD_STATE, "ARM: not idle");
        return;
    }
    if (!fw->stored[0] || !fw->stored[1] || fw->n[0] != n || fw->n[1] != n) {
        error_msg(fw, MSG_ERROR, ERR_BAD_LENGTH, "ARM: tables not stored");
        return;
    }
    if (fw_table_crc(fw, 0) != cu || fw_table_crc(fw, 1) != cr) {
        zero_learned(fw);
        error_msg(fw, MSG_ERROR, ERR_CRC_MISMATCH, "ARM: the tables' CRC differ from the ARM's; learned zeroed");
        return;
    }
    if (!tables_within_limits(fw, n)) {
        zero_learned(fw);
        error_msg(fw, MSG_ERROR, ERR_OUT_OF_LIMITS, "ARM refused: a table value is outside the limits; learned zeroed");
        return;
    }
    fw->armed = 1;
    fw->armed_n = n;
    fw->state = ST_ARMED;
    uint8_t p[20];
    put_u32(p, n); put_u32(p + 4, cu); put_u32(p + 8, cr);
    put_f64(p + 12, fw_learned_max_abs(fw));
    send(fw, MSG_ARMED, p, 20);
}

static void on_start(fw_t *fw, const frame_t *f)
{
    if (f->len != 4 || fw->state != ST_ARMED || !fw->armed) {
        error_msg(fw, MSG_ERROR, ERR_BAD_STATE, "START: not armed");
        return;
    }
    fw->trial = get_u32(f->payload);
    fw->k = 0; memset(fw->xc, 0, sizeof fw->xc); fw->flags_or = 0; fw->stream_crc = 0; fw->in_frame = 0;
    fw->state = ST_RUNNING;
    hal_control_tick_enable(1);
}

void fw_on_frame(fw_t *fw, const frame_t *f)
{
    switch (f->type) {
    case MSG_HELLO: rig_info(fw); return;
    default: break;
    }
    if (fw->bad_config) { /* fw_init refused the controller: nothing but HELLO is answered, no trial runs */
        error_msg(fw, MSG_ERROR, ERR_BAD_STATE, "invalid controller in fw_config_t (fw_init): no trial runs");
        return;
    }
    switch (f->type) {
    case MSG_ABORT:
        zero_learned(fw);
        fw->state = ST_IDLE;
        hal_write_command_V(0.0);
        ack(fw, MSG_ABORT, 0);
        return;
    case MSG_CLEAR:
        if (fw->state == ST_FAULT) fw->state = ST_IDLE;
        ack(fw, MSG_CLEAR, 0);
        return;
    default: break;
    }
    if (fw->state == ST_FAULT) { error_msg(fw, MSG_ERROR, ERR_BAD_STATE, "in FAULT: CLEAR first"); return; }
    switch (f->type) {
    case MSG_TABLE_BEGIN: on_table_begin(fw, f); break;
    case MSG_TABLE_CHUNK: on_table_chunk(fw, f); break;
    case MSG_TABLE_END: on_table_end(fw, f); break;
    case MSG_ARM: on_arm(fw, f); break;
    case MSG_START: on_start(fw, f); break;
    default: error_msg(fw, MSG_ERROR, ERR_BAD_STATE, "unexpected message"); break;
    }
}

void fw_rx_bytes(fw_t *fw, const uint8_t *data, size_t n)
{
    static frame_t f;
    for (size_t i = 0; i < n; ++i) {
        frame_status_t s = frame_parser_feed(&fw->parser, data[i], &f);
        if (s == FRAME_OK)
            fw_on_frame(fw, &f);
        else if (s != FRAME_NONE)
            error_msg(fw, MSG_ERROR, ERR_BAD_FRAME, frame_status_name(s));
    }
}

static void flush_samples(fw_t *fw)
{
    if (!fw->in_frame) return;
    uint32_t first = fw->k - fw->in_frame;
    put_u32(fw->frame_buf, first);
    fw->frame_buf[4] = fw->in_frame;
    fw->stream_crc = crc32_update(fw->stream_crc, fw->frame_buf + 5, (size_t)fw->in_frame * FW_SAMPLE_BYTES);
    send(fw, MSG_SAMPLES, fw->frame_buf, (uint16_t)(5 + fw->in_frame * FW_SAMPLE_BYTES));
    fw->in_frame = 0;
}

void fw_tick(fw_t *fw)
{
    if (fw->state != ST_RUNNING) return;
    uint16_t hw = hal_fault_status();
    if (hw) { fw_fault(fw, ERR_SENSOR, "hardware fault; learned signal zeroed"); return; }
    const fw_config_t *c = &fw->cfg;
    const uint32_t k = fw->k;
    double r = fw->table[TABLE_REFERENCE][k], u = fw->table[TABLE_LEARNED][k];
    double y = hal_read_position_mm();
    const unsigned n = c->n_c;
    const double rc = (c->architecture == 0) ? r + u : r; /* the controller's reference */
    double v = 0.0, xn[FW_NC_MAX];
    for (unsigned i = 0; i < n; ++i) v += c->Cc[i] * fw->xc[i];        /* v = Cc x + Dr r_c + Dy y (+ u) */
    v = v + c->Dr * rc + c->Dy * y + (c->architecture == 1 ? u : 0.0);
    for (unsigned i = 0; i < n; ++i) {                                  /* x' = Ac x + Br r_c + By y */
        double acc = 0.0;
        for (unsigned j = 0; j < n; ++j) acc += c->Ac[i][j] * fw->xc[j];
        xn[i] = acc + c->Br[i] * rc + c->By[i] * y;
    }
    /* conditional integration (anti-windup): no integrator update driving a saturated request further out */
    if (c->integrator != FW_NO_INTEGRATOR) {
        const unsigned i = c->integrator;
        const double inc = xn[i] - fw->xc[i];
        if ((v > c->v_max && inc > 0) || (v < c->v_min && inc < 0)) xn[i] = fw->xc[i];
    }
    for (unsigned i = 0; i < n; ++i) fw->xc[i] = xn[i];
    double va = v > c->v_max ? c->v_max : (v < c->v_min ? c->v_min : v);
    hal_write_command_V(va); /* never outside [v_min, v_max] */
    uint16_t flags = (uint16_t)((v != va ? FLAG_SATURATED : 0) | (fabs(y) >= c->stroke_mm / 2.0 ? FLAG_SENSOR_RANGE : 0));
    uint8_t *s = fw->frame_buf + 5 + fw->in_frame * FW_SAMPLE_BYTES;
    put_f64(s, r); put_f64(s + 8, y); put_f64(s + 16, v); put_f64(s + 24, va); put_f64(s + 32, u);
    put_u16(s + 40, flags);
    fw->flags_or |= flags;
    fw->in_frame++;
    fw->k++;
    if (fw->in_frame == FW_SAMPLES_PER_FRAME || fw->k == fw->armed_n)
        flush_samples(fw);
    if (fw->state != ST_RUNNING) return; /* a transmit overrun faulted the trial */
    if (fw->k == fw->armed_n) {
        uint8_t p[14];
        put_u32(p, fw->trial); put_u32(p + 4, fw->armed_n); put_u16(p + 8, fw->flags_or); put_u32(p + 10, fw->stream_crc);
        zero_learned(fw); /* a table runs once */
        fw->state = ST_DONE;
        hal_write_command_V(0.0);
        send(fw, MSG_TRIAL_END, p, 14);
    }
}
