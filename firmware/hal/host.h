#ifndef NNILC_HAL_HOST_H
#define NNILC_HAL_HOST_H
#include "hal.h"

#define HOST_TX_CAP (1u << 22)
extern uint8_t host_tx[HOST_TX_CAP];
extern size_t host_tx_n;
extern double host_position_mm;
extern double host_last_command_V;
extern int host_tick_enabled;
extern uint16_t host_fault;
extern size_t host_tx_limit;
void host_reset(void);

#endif
