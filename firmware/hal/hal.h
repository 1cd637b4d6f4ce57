/* The hardware layer the trial state machine needs (docs/rig-protocol.md section 5).
 *
 * hal/stm32h743.c implements it for the rig (TIM6 at 1 kHz, ADC/encoder read, DAC write, USART1 at
 * 1,000,000 bit/s 8N1 with DMA) as weak functions to be completed with the board's CubeMX HAL handles;
 * hal/host.c implements it for the host unit tests (a buffer as the UART, a settable position). */
#ifndef NNILC_HAL_H
#define NNILC_HAL_H
#include <stddef.h>
#include <stdint.h>

/* Queue bytes for transmission; returns 0 when they were queued, -1 when the transmit queue is full. */
int hal_uart_write(const uint8_t *data, size_t n);
/* Measured position, mm (sensor reading of this sample). */
double hal_read_position_mm(void);
/* Apply the command, V: the caller guarantees v_min <= v <= v_max; the HAL clamps again (defence in depth). */
void hal_write_command_V(double v);
/* Enable or disable the control interrupt, every fw_config_t.ts seconds (1 kHz at ts = 1e-3). */
void hal_control_tick_enable(int on);
/* Hardware fault status (amplifier over-current, sensor lost): 0 when healthy. */
uint16_t hal_fault_status(void);

#endif
