/* The trial state machine of the rig firmware (protocol v2, docs/rig-protocol.md section 4):
 *
 *     IDLE --TABLE_BEGIN--> TABLE --TABLE_END--> IDLE (table stored, TABLE_CRC echoed)
 *     IDLE --ARM(crc)--> ARMED    only if both tables are stored, their CRC-32 equal the ARM's and every
 *                                 value is finite and within the limits; otherwise ERROR, learned table zeroed
 *     ARMED --START--> RUNNING --(N ticks, SAMPLES every 10)--> DONE (learned table consumed: zeroed)
 *     any --ABORT--> IDLE (learned zeroed);   any fault --> FAULT (learned zeroed, 0 V) --CLEAR--> IDLE
 *
 * Hardware-independent: it talks to the board only through hal/hal.h. */
#ifndef NNILC_TRIAL_H
#define NNILC_TRIAL_H
#include <stdint.h>
#include "../protocol/frame.h"

#ifndef FW_N_MAX
#define FW_N_MAX 8192u /* two tables of doubles: 128 KiB of the H743's 1 MiB SRAM */
#endif
#define FW_SAMPLES_PER_FRAME 10u
#define FW_SAMPLE_BYTES 42u

typedef enum { ST_IDLE = 0, ST_TABLE, ST_ARMED, ST_RUNNING, ST_DONE, ST_FAULT } fw_state_t;
enum { TABLE_LEARNED = 0, TABLE_REFERENCE = 1 };
enum { FLAG_SATURATED = 0x1, FLAG_FAULT = 0x2, FLAG_TX_OVERRUN = 0x4, FLAG_SENSOR_RANGE = 0x8, FLAG_ABORTED = 0x10 };
enum {
    ERR_BAD_FRAME = 1, ERR_BAD_STATE = 2, ERR_BAD_LENGTH = 3, ERR_OUT_OF_ORDER = 4, ERR_INCOMPLETE = 5,
    ERR_CRC_MISMATCH = 6, ERR_OUT_OF_LIMITS = 7, ERR_VERSION = 8, ERR_OVERRUN = 9, ERR_SENSOR = 10, ERR_WATCHDOG = 11
};

#define FW_NC_MAX 8u          /* most controller states (RIG_INFO carries up to 8) */
#define FW_NO_INTEGRATOR 0xFFu /* fw_config_t.integrator of a controller without an integrator state */

/* What the rig is (reported in RIG_INFO at HELLO; the host refuses a rig whose fields differ from its
 * configuration, firmware/README.md). The controller is a discrete state space at ts, in mm and V:
 *
 *     v[k]    = Cc x[k] + Dr r_c[k] + Dy y[k]   (+ u[k] in the parallel architecture)
 *     x[k+1]  = Ac x[k] + Br r_c[k] + By y[k],  r_c = r + u (serial) or r (parallel)
 *
 * with conditional integration as anti-windup: state `integrator` keeps its value on a sample whose request
 * v is beyond a limit when its update would drive v further out (FW_NO_INTEGRATOR: no state is held).
 * fw_set_pi() fills it with the PI of paper Eq. 17; any other controller: copy the matrices the host's
 * configuration describes (`nnilc-opt rig info CONFIG --c` prints them as a C initializer). */
typedef struct {
    double ts, v_min, v_max, stroke_mm, u_abs_max;
    uint8_t architecture; /* 0 serial, 1 parallel */
    uint8_t n_c;          /* 1..FW_NC_MAX */
    double Ac[FW_NC_MAX][FW_NC_MAX];
    double Br[FW_NC_MAX], By[FW_NC_MAX], Cc[FW_NC_MAX];
    double Dr, Dy;
    uint8_t integrator;   /* 0..n_c-1, or FW_NO_INTEGRATOR */
    const char *name;
} fw_config_t;

/* The PI of paper Eq. 17 on the error in mm: x[k+1] = x[k] + ki e[k], v[k] = x[k] + kp e[k]
 * (n_c = 1, Ac = 1, Br = ki, By = -ki, Cc = 1, Dr = kp, Dy = -kp, integrator 0; ki per sample). */
void fw_set_pi(fw_config_t *cfg, double kp, double ki);

typedef struct {
    fw_config_t cfg;
    fw_state_t state;
    uint8_t bad_config; /* fw_init refused the controller description */
    double table[2][FW_N_MAX];
    uint32_t n[2];
    uint8_t stored[2];
    /* upload in progress */
    uint8_t up_table;
    uint32_t up_n;
    uint16_t up_chunk, up_chunks, up_next;
    /* armed and running trial */
    uint8_t armed;
    uint32_t armed_n, trial, k;
    double xc[FW_NC_MAX];
    uint16_t flags_or;
    uint32_t stream_crc;
    uint8_t frame_buf[5 + FW_SAMPLES_PER_FRAME * FW_SAMPLE_BYTES];
    uint8_t in_frame;
    uint16_t tx_seq;
    frame_parser_t parser;
} fw_t;

/* Boot: every table zero. Returns 0, or -1 for an invalid controller description (n_c outside 1..FW_NC_MAX,
 * an integrator index >= n_c, a non-finite entry): the firmware then stays in FAULT and never runs a trial. */
int fw_init(fw_t *fw, const fw_config_t *cfg);
/* Bytes from the UART (main loop, not the ISR). */
void fw_rx_bytes(fw_t *fw, const uint8_t *data, size_t n);
/* One decoded frame from the host. */
void fw_on_frame(fw_t *fw, const frame_t *f);
/* The control interrupt, every ts seconds. */
void fw_tick(fw_t *fw);
/* Enter FAULT: learned table zeroed, disarmed, 0 V, FAULT frame sent. */
void fw_fault(fw_t *fw, uint16_t code, const char *text);
/* Largest |value| of the learned table as stored (0 when none). */
double fw_learned_max_abs(const fw_t *fw);
uint32_t fw_table_crc(const fw_t *fw, int table);

#endif
