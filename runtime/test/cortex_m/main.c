/*
 * main.c - the rolldesign runtime on recorded traces, on the emulated Cortex-M4F (target.c,
 * startup.c, link.ld) and on the host (host.c), so that tests/test_cortex_m_qemu.py can compare
 * the two outputs line for line, and both with the Python reference.
 *
 * Input: fw_input.h, written by the test. It includes the generated headers and defines
 *   FW_VEHICLES(X)      X(prefix, PREFIX) for each vehicle (a header with gains)
 *   FW_N_TRACES         the number of traces
 *   fw_trace_start[]    [FW_N_TRACES + 1] sample offsets of the traces in the two tables
 *   fw_trace_ay[]       a_y, m/s^2, and
 *   fw_trace_phi[]      phi, rad: the sensor samples as exact float literals
 * For each vehicle and trace: rd_init, then rd_step on every sample. Output, one line each:
 *   "dwt ..."                              target only: the DWT probe (target.c)
 *   "run <vehicle> <trace> <samples>"      before each run
 *   "<selected> <bits>"                    per sample: the model in force and the brake force
 *                                          as the 8 hex digits of its IEEE single bits
 *   "measure <vehicle> <trace> <samples> <insn sum> <insn min> <insn max> <stack max>"
 *                                          target only: instructions of each rd_step call and
 *                                          its stack high-water mark in bytes (target.c)
 *   "end <status>"
 * Exit status (also in "end"): 0, or 10 + the first rd_status that was not RD_OK.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "platform.h"
#include "rolldesign_runtime.h"

#include "fw_input.h"

#define FW_CONFIG(p, P) RD_CONFIG(p, P),
#define FW_NAME(p, P) #p,
static const rd_config fw_vehicles[] = {FW_VEHICLES(FW_CONFIG)};
static const char *const fw_vehicle_names[] = {FW_VEHICLES(FW_NAME)};
#define FW_N_VEHICLES (sizeof fw_vehicles / sizeof fw_vehicles[0])

static rd_state fw_state;

/* Output is collected into lines and flushed in blocks: one semihosting call per block. */
static char fw_buf[4096];
static size_t fw_len;

static void flush(void)
{
    if (fw_len > 0u) {
        fw_buf[fw_len] = '\0';
        plat_write(fw_buf);
        fw_len = 0u;
    }
}

static void put(const char *s)
{
    size_t n = strlen(s);
    if (fw_len + n + 1u > sizeof fw_buf) {
        flush();
    }
    memcpy(fw_buf + fw_len, s, n);
    fw_len += n;
}

static void put_dec(uint32_t v)
{
    char d[11];
    size_t i = sizeof d - 1u;
    d[i] = '\0';
    do {
        d[--i] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    put(d + i);
}

static void put_hex(uint32_t v)
{
    static const char hex[] = "0123456789abcdef";
    char d[9];
    unsigned int i;
    for (i = 0u; i < 8u; ++i) {
        d[i] = hex[(v >> (28u - 4u * i)) & 0xFu];
    }
    d[8] = '\0';
    put(d);
}

static uint32_t float_bits(rd_real_t f)
{
    uint32_t b;
    memcpy(&b, &f, sizeof b); /* rd_real_t is float: the header and this build agree (RD_CONFIG) */
    return b;
}

/* One vehicle on one trace; returns the first status that was not RD_OK (RD_OK if none). */
static rd_status run(unsigned int v, unsigned int t)
{
    size_t k, k0 = (size_t)fw_trace_start[t], k1 = (size_t)fw_trace_start[t + 1u];
    uint32_t sum = 0u, lo = UINT32_MAX, hi = 0u, stack = 0u;
    rd_status first = rd_init(&fw_state, &fw_vehicles[v]);
    put("run ");
    put(fw_vehicle_names[v]);
    put(" ");
    put_dec(t);
    put(" ");
    put_dec((uint32_t)(k1 - k0));
    put("\n");
    if (first != RD_OK) {
        return first;
    }
    for (k = k0; k < k1; ++k) {
        rd_output out;
        plat_measure m;
        rd_status s = plat_step(&fw_state, fw_trace_ay[k], fw_trace_phi[k], &out, &m);
        if (s != RD_OK && first == RD_OK) {
            first = s;
        }
        put_dec(out.selected);
        put(" ");
        put_hex(float_bits(out.brake_force_n));
        put("\n");
        sum += m.insns;
        lo = m.insns < lo ? m.insns : lo;
        hi = m.insns > hi ? m.insns : hi;
        stack = m.stack_bytes > stack ? m.stack_bytes : stack;
    }
    if (plat_measures()) {
        put("measure ");
        put(fw_vehicle_names[v]);
        put(" ");
        put_dec(t);
        put(" ");
        put_dec((uint32_t)(k1 - k0));
        put(" ");
        put_dec(sum);
        put(" ");
        put_dec(lo);
        put(" ");
        put_dec(hi);
        put(" ");
        put_dec(stack);
        put("\n");
    }
    return first;
}

int main(void)
{
    unsigned int v, t;
    int status = 0;
    plat_init();
    for (v = 0u; v < (unsigned int)FW_N_VEHICLES; ++v) {
        for (t = 0u; t < (unsigned int)FW_N_TRACES; ++t) {
            rd_status s = run(v, t);
            if (s != RD_OK && status == 0) {
                status = 10 + (int)s;
            }
        }
    }
    put("end ");
    put_dec((uint32_t)status);
    put("\n");
    flush();
    plat_exit(status);
    return status;
}
