/*
 * startup.c - the smallest start-up a Cortex-M4F needs, for QEMU's mps2-an386 board: the vector
 * table (initial stack pointer, reset and fault handlers, the board's 32 interrupts), a reset
 * handler that enables the FPU, copies .data, zeroes .bss and runs main, and a fault handler
 * that reports over semihosting and exits, so that a fault fails the test instead of hanging it.
 * Symbols of link.ld: __stack_top, __data_load, __data_start, __data_end, __bss_start, __bss_end.
 */
#include <stdint.h>

#include "platform.h"

extern uint32_t __stack_top[];
extern uint32_t __data_load[];
extern uint32_t __data_start[];
extern uint32_t __data_end[];
extern uint32_t __bss_start[];
extern uint32_t __bss_end[];

int main(void);
void Reset_Handler(void);
void Fault_Handler(void);

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)
#define SCB_CFSR (*(volatile uint32_t *)0xE000ED28u)

#define N_SYSTEM_VECTORS 15u /* after the initial SP: reset .. SysTick */
#define N_IRQ_VECTORS 32u    /* mps2-an385/an386: num-irq 32 */

typedef void (*vector_fn)(void);
typedef struct vector_table {
    uint32_t *initial_sp;
    vector_fn handlers[N_SYSTEM_VECTORS + N_IRQ_VECTORS];
} vector_table;

/* KEEP(*(.isr_vector)) in link.ld places it at address 0 and keeps it under --gc-sections. */
__attribute__((used, section(".isr_vector"))) const vector_table fw_vectors = {
    __stack_top,
    {
        Reset_Handler, /* reset */
        Fault_Handler, /* NMI */
        Fault_Handler, /* HardFault */
        Fault_Handler, /* MemManage */
        Fault_Handler, /* BusFault */
        Fault_Handler, /* UsageFault */
        0, 0, 0, 0,    /* reserved */
        Fault_Handler, /* SVCall */
        Fault_Handler, /* DebugMonitor */
        0,             /* reserved */
        Fault_Handler, /* PendSV */
        Fault_Handler, /* SysTick: its interrupt is never enabled here */
        Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
        Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
        Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
        Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
        Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
        Fault_Handler, Fault_Handler,
    },
};

void Reset_Handler(void)
{
    uint32_t *src = __data_load;
    uint32_t *dst = __data_start;
    /* CP10 and CP11 (the FPU) full access before any floating-point instruction: main and the
     * runtime are built with -mfloat-abi=hard. */
    SCB_CPACR |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    while (dst < __data_end) {
        *dst++ = *src++;
    }
    for (dst = __bss_start; dst < __bss_end; ++dst) {
        *dst = 0u;
    }
    plat_exit(main());
}

/* Any fault or unexpected exception: say so and exit with status 126 (the test fails). */
void Fault_Handler(void)
{
    static const char hex[] = "0123456789abcdef";
    char line[] = "fault cfsr=00000000\n";
    uint32_t cfsr = SCB_CFSR;
    unsigned int i;
    for (i = 0u; i < 8u; ++i) {
        line[11u + i] = hex[(cfsr >> (28u - 4u * i)) & 0xFu];
    }
    plat_write(line);
    plat_exit(126);
}
