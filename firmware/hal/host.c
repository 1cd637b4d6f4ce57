/* Host implementation of hal.h for the unit tests: the UART is a byte buffer, the position a variable. */
#include "host.h"
#include <string.h>

uint8_t host_tx[HOST_TX_CAP];
size_t host_tx_n;
double host_position_mm;
double host_last_command_V;
int host_tick_enabled;
uint16_t host_fault;
size_t host_tx_limit = HOST_TX_CAP;

int hal_uart_write(const uint8_t *data, size_t n)
{
    if (host_tx_n + n > host_tx_limit)
        return -1;
    memcpy(host_tx + host_tx_n, data, n);
    host_tx_n += n;
    return 0;
}

double hal_read_position_mm(void) { return host_position_mm; }
void hal_write_command_V(double v) { host_last_command_V = v; }
void hal_control_tick_enable(int on) { host_tick_enabled = on; }
uint16_t hal_fault_status(void) { return host_fault; }
void host_reset(void) { host_tx_n = 0; host_position_mm = 0; host_last_command_V = 0; host_tick_enabled = 0; host_fault = 0; host_tx_limit = HOST_TX_CAP; }
