# ecp210 interface box firmware.
#   make host    the core + host port as a shared library (build/host/libecp210box.so)
#   make cross   every board port with arm-none-eabi-gcc, then their code/RAM sizes
#   make qemu    the STM32F4 port for qemu-system-arm -M netduinoplus2 (build/qemu/box.elf)
#   make harness the STM32F4 and Teensy 4 ports on modelled boards, for the host (build/harness/)
#   make clean
# Options: BOX_DEFS="-DBOX_COUNTS_PER_M=226637.0f -DBOX_NEWTONS_PER_COUNT=1.6e-3f
#          -DBOX_FORCE_LIMIT=5.0f" (the scales INFO reports, per port), FLASH_SIZE=0x00800000
#          (Teensy 4.1; default 0x00200000, Teensy 4.0), -DBOX_CAN_BASE_ID=0x300 (the CAN base
#          id; default 0x110, drivers/ecp210.dbc). Run `make clean` after changing them.
BOX_DEFS ?=
FLASH_SIZE ?= 0x00200000
CORE_SRC := $(wildcard core/*.c)
WARN := -std=c11 -Wall -Wextra -Wconversion -Wshadow -Werror
B := build

.PHONY: all host cross qemu harness clean
all: host cross harness

host: $(B)/host/libecp210box.so
$(B)/host/libecp210box.so: $(CORE_SRC) ports/host/port_host.c $(wildcard core/*.h)
	@mkdir -p $(@D)
	$(CC) $(WARN) -O2 -fPIC -shared -Icore -o $@ $(CORE_SRC) ports/host/port_host.c

# The modelled board: a port compiled for the host against a simulated register file
# (harness/*_board.c, tests/test_firmware_harness.py).
harness: $(B)/harness/libstm32f4board.so $(B)/harness/libteensy4board.so
HARNESS_CC = $(CC) -std=c11 -Wall -Wextra -Werror -O2 -fPIC -shared -Icore -o $@ $(CORE_SRC)
$(B)/harness/libstm32f4board.so: $(CORE_SRC) harness/stm32f4_board.c harness/regfile.h \
		$(wildcard core/*.h ports/stm32f4/*)
	@mkdir -p $(@D)
	$(HARNESS_CC) harness/stm32f4_board.c
$(B)/harness/libteensy4board.so: $(CORE_SRC) harness/teensy4_board.c harness/regfile.h \
		$(wildcard core/*.h ports/teensy4/*)
	@mkdir -p $(@D)
	$(HARNESS_CC) harness/teensy4_board.c

ARM_CC := arm-none-eabi-gcc
ARM_SIZE := arm-none-eabi-size
ARM_FLAGS := $(WARN) -Os -ffunction-sections -fdata-sections -ffreestanding -nostartfiles \
	--specs=nano.specs -Wl,--gc-sections -Icore $(BOX_DEFS)
STM32_SRC := $(CORE_SRC) ports/stm32f4/main.c ports/stm32f4/startup.c
TEENSY_SRC := $(CORE_SRC) ports/teensy4/main.c ports/teensy4/startup.c
M4 := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
M7 := -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv5-d16

$(B)/stm32f4/box.elf: $(STM32_SRC) $(wildcard core/*.h ports/stm32f4/*)
	@mkdir -p $(@D)
	$(ARM_CC) $(ARM_FLAGS) $(M4) -Tports/stm32f4/stm32f405.ld -o $@ $(STM32_SRC) -lc -lgcc

$(B)/qemu/box.elf: $(STM32_SRC) $(wildcard core/*.h ports/stm32f4/*)
	@mkdir -p $(@D)
	$(ARM_CC) $(ARM_FLAGS) $(M4) -DBOX_QEMU -Tports/stm32f4/stm32f405.ld -o $@ $(STM32_SRC) -lc -lgcc

$(B)/teensy4/box.elf: $(TEENSY_SRC) $(wildcard core/*.h ports/teensy4/*)
	@mkdir -p $(@D)
	$(ARM_CC) $(ARM_FLAGS) $(M7) -DFLASH_SIZE=$(FLASH_SIZE) -Tports/teensy4/imxrt1062.ld -o $@ $(TEENSY_SRC) -lc -lgcc

%.hex: %.elf
	arm-none-eabi-objcopy -O ihex $< $@

cross: $(B)/stm32f4/box.hex $(B)/teensy4/box.hex $(B)/qemu/box.elf
	@echo "sizes (text = code + constants in flash, data + bss = RAM):"
	@$(ARM_SIZE) $(B)/stm32f4/box.elf $(B)/teensy4/box.elf $(B)/qemu/box.elf

qemu: $(B)/qemu/box.elf

clean:
	rm -rf $(B)
