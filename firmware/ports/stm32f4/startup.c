/* Reset and vector table of the STM32F4 port: FPU on, .data copied, .bss zeroed, main(). */
#include <stdint.h>

#include "regs.h"

/* The port's handlers (main.c). */

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);
#ifdef BOX_QEMU
void USART2_IRQHandler(void); /* the CAN wire as slcan */
#define IRQS 39 /* up to USART2 (IRQ 38) */
#else
#define IRQS 38 /* up to USART1 (IRQ 37) */
#endif

void Reset_Handler(void);
void Default_Handler(void);

void Reset_Handler(void)
{
    SCB_CPACR |= 0xFu << 20; /* CP10, CP11: the FPU, before any float code */
    for (uint32_t *src = &_sidata, *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    main();
    for (;;) {
    }
}

void Default_Handler(void)
{
    for (;;) { /* an unexpected exception: the amplifier enable drops with the watchdog of
                  the amplifier stage (docs/hardware.md), the box stops answering */
    }
}

typedef void (*vector_t)(void);

/* 16 system exceptions, then the peripheral interrupts up to the last one used; the ones never
 * enabled stay 0. */
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16 + IRQS] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = Default_Handler,  /* NMI */
    [3] = Default_Handler,  /* HardFault */
    [4] = Default_Handler,  /* MemManage */
    [5] = Default_Handler,  /* BusFault */
    [6] = Default_Handler,  /* UsageFault */
    [11] = Default_Handler, /* SVCall */
    [12] = Default_Handler, /* DebugMonitor */
    [14] = Default_Handler, /* PendSV */
    [15] = SysTick_Handler,
    [16 + 20] = CAN1_RX0_IRQHandler,
    [16 + 37] = USART1_IRQHandler,
#ifdef BOX_QEMU
    [16 + 38] = USART2_IRQHandler,
#endif
};
