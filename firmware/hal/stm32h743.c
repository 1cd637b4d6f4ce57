/* STM32H743 implementation of hal.h (reference; not built by the host Makefile).
 *
 * Weak functions: a board file with the CubeMX handles (htim6, hadc1 or the encoder timer, hdac1,
 * huart1 + hdma_usart1_tx) overrides them. The 1 kHz TIM6 update interrupt calls fw_tick(); the
 * UART receive DMA (circular, idle-line interrupt) hands bytes to fw_rx_bytes() from the main loop. */
#include "hal.h"
#include "../app/trial.h"

#define WEAK __attribute__((weak))

extern fw_t g_fw;                          /* the firmware instance (app/main.c) */
static volatile uint8_t tx_ring[8192];     /* DMA transmit ring: 8 KiB = 180 ms of the 43.7 kB/s stream */
static volatile uint32_t tx_head, tx_tail;

WEAK int hal_uart_write(const uint8_t *data, size_t n)
{
    uint32_t used = tx_head - tx_tail;
    if (used + n > sizeof tx_ring)
        return -1; /* overrun: the caller raises TX_OVERRUN and FAULT */
    for (size_t i = 0; i < n; ++i)
        tx_ring[(tx_head + i) % sizeof tx_ring] = data[i];
    tx_head += (uint32_t)n;
    /* HAL_UART_Transmit_DMA(&huart1, ...) from tx_tail when the DMA is idle; the TC callback advances tx_tail */
    return 0;
}

WEAK double hal_read_position_mm(void)
{
    /* e.g. 16-bit ADC over 400 mm: (HAL_ADC_GetValue(&hadc1) - 32768) * 400.0 / 65536.0 */
    return 0.0;
}

WEAK void hal_write_command_V(double v)
{
    if (v > 1.5) v = 1.5;
    if (v < -1.5) v = -1.5;
    /* HAL_DAC_SetValue(&hdac1, DAC_CHANNEL_1, DAC_ALIGN_12B_R, (uint32_t)((v + 1.5) / 3.0 * 4095.0)); */
    (void)v;
}

WEAK void hal_control_tick_enable(int on)
{
    /* on ? HAL_TIM_Base_Start_IT(&htim6) : HAL_TIM_Base_Stop_IT(&htim6); */
    (void)on;
}

WEAK uint16_t hal_fault_status(void) { return 0; /* amplifier fault pin, sensor watchdog */ }

/* TIM6 update interrupt, at 1/ts (1 kHz for ts = 1e-3; set the timer from fw_config_t.ts) */
void TIM6_DAC_IRQHandler(void) { fw_tick(&g_fw); }
