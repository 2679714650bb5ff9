# Host and Cortex-M4 builds of the rolldesign runtime and its minimal example.
#
#   rolldesign synth specs/mmst_table2.yaml --out generated     # the header (and .c) the example uses
#   make -C runtime host GEN=../generated/mmst_table2           # build + run the contract test
#   make -C runtime arm  GEN=../generated/mmst_table2           # Cortex-M4F image + its size
#
# CFLAGS are the ones the tests use; -ffp-contract=off is implied by the runtime's own pragma
# but is stated here too, for other translation units that must reproduce the host bit for bit.
# STRICT (the runtime and the example) adds the warnings of docs/misra.md; the contract test
# compares floats for exact equality on purpose and is built with WARN.
GEN      ?= ../generated/mmst_table2
HEADER   ?= mmst_table2
CC       ?= cc
ARM_CC   ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
BUILD    ?= build
WARN     := -std=c99 -Wall -Wextra -Werror -pedantic -Wconversion -Wdouble-promotion -Wshadow
STRICT   := $(WARN) -Wcast-qual -Wstrict-prototypes -Wmissing-prototypes -Wfloat-equal -Wundef
CFLAGS   ?= -O2 -ffp-contract=off
ARMFLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2 -ffp-contract=off
INC      := -I. -Iexamples -I$(GEN)
# The generated tables (output.c_layout: split, the default): $(GEN)/$(HEADER).c; none for a
# header-only header.
TABLES   := $(wildcard $(GEN)/$(HEADER).c)
HEADER_UC := $(shell echo $(HEADER) | tr a-z A-Z)

.PHONY: host arm clean

host: $(BUILD)/rd_contract_test $(BUILD)/example
	$(BUILD)/rd_contract_test

$(BUILD)/rd_contract_test: test/rd_contract_test.c rolldesign_runtime.c rolldesign_runtime.h $(TABLES) | $(BUILD)
	$(CC) $(WARN) $(CFLAGS) $(INC) -DRD_TEST_HEADER='"$(HEADER).h"' -DRD_TEST_P=$(HEADER) \
	    -DRD_TEST_PU=$(HEADER_UC) test/rd_contract_test.c rolldesign_runtime.c $(TABLES) -o $@

$(BUILD)/example: examples/host_main.c examples/rollover_controller.c rolldesign_runtime.c $(TABLES) | $(BUILD)
	$(CC) $(STRICT) $(CFLAGS) $(INC) examples/host_main.c examples/rollover_controller.c \
	    rolldesign_runtime.c $(TABLES) -o $@

arm: $(BUILD)/fw.elf
	$(ARM_SIZE) $(BUILD)/fw.elf

$(BUILD)/fw.elf: examples/firmware_main.c examples/rollover_controller.c rolldesign_runtime.c $(TABLES) | $(BUILD)
	$(ARM_CC) $(STRICT) $(ARMFLAGS) $(INC) --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections \
	    examples/firmware_main.c examples/rollover_controller.c rolldesign_runtime.c $(TABLES) -o $@

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
