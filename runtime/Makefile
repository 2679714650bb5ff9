# Host and Cortex-M4 builds of the rolldesign runtime and its minimal example.
#
#   rolldesign synth specs/mmst_table2.yaml --out generated     # the header the example uses
#   make -C runtime host GEN=../generated/mmst_table2           # build + run the contract test
#   make -C runtime arm  GEN=../generated/mmst_table2           # Cortex-M4F image + its size
#
# CFLAGS are the ones the tests use; -ffp-contract=off is implied by the runtime's own pragma
# but is stated here too, for other translation units that must reproduce the host bit for bit.
GEN      ?= ../generated/mmst_table2
HEADER   ?= mmst_table2
CC       ?= cc
ARM_CC   ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
BUILD    ?= build
WARN     := -std=c99 -Wall -Wextra -Werror -pedantic -Wconversion -Wdouble-promotion -Wshadow
CFLAGS   ?= -O2 -ffp-contract=off
ARMFLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2 -ffp-contract=off
INC      := -I. -Iexamples -I$(GEN)
HEADER_UC := $(shell echo $(HEADER) | tr a-z A-Z)

.PHONY: host arm clean

host: $(BUILD)/rd_contract_test $(BUILD)/example
	$(BUILD)/rd_contract_test

$(BUILD)/rd_contract_test: test/rd_contract_test.c rolldesign_runtime.c rolldesign_runtime.h | $(BUILD)
	$(CC) $(WARN) $(CFLAGS) $(INC) -DRD_TEST_HEADER='"$(HEADER).h"' -DRD_TEST_P=$(HEADER) \
	    -DRD_TEST_PU=$(HEADER_UC) test/rd_contract_test.c rolldesign_runtime.c -o $@

$(BUILD)/example: examples/host_main.c examples/rollover_controller.c rolldesign_runtime.c | $(BUILD)
	$(CC) $(WARN) $(CFLAGS) $(INC) examples/host_main.c examples/rollover_controller.c \
	    rolldesign_runtime.c -o $@

arm: $(BUILD)/fw.elf
	$(ARM_SIZE) $(BUILD)/fw.elf

$(BUILD)/fw.elf: examples/firmware_main.c examples/rollover_controller.c rolldesign_runtime.c | $(BUILD)
	$(ARM_CC) $(WARN) $(ARMFLAGS) $(INC) --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections \
	    examples/firmware_main.c examples/rollover_controller.c rolldesign_runtime.c -o $@

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
