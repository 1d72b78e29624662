# Builds every variant of the C firmware from the same sources (docs/FIRMWARE.md):
#   make host    host shared library (ctypes) + trace runners, plain and UBSan+ASan
#   make m4      Cortex-M4 (QEMU mps2-an386) images: the controller image and the
#                replay harnesses (need $(BUILD)/m4/trace_replay.c and trace_bench.c, written
#                by `ddmr firmware build`)
#   make blank   compiles the blank port (the integrator's starting point)
#   make opt     the host trace runner at -O0, -Os and -O3 (fm_replay is -O2): the report
#                replays the same traces through each (docs/FIRMWARE.md)
#   make m4stack the controller's objects for the Cortex-M4 with -fstack-usage and
#                -fcallgraph-info=su (.su/.ci beside them: firmware.stack reads the worst path)
#   M4OPT=-Os    the Cortex-M4 images at another optimisation level (default -O2)
#   make socketcan  the Linux SocketCAN controller node (needs PROTO=<dir of `ddmr protocol export`>)
#   make drive   the drive-side protocol kit: host library (plain and UBSan), its blank port and
#                Cortex-M4 objects (needs PROTO, as socketcan)
#   make stm32g431  the example drive port's STM32G431 image, sizes printed (needs PROTO from
#                `ddmr protocol export --bitrate 500000`)
#   make conformance  the same drive app on the board link: the host build a board runs under
#                `ddmr conformance --board-cmd` (needs PROTO)
#   make stm32f405  the controller board's STM32F405 image (bxCAN1, TIM2 tick, IWDG) and its
#                QEMU netduinoplus2 images (a simulated drive on a simulated bus), sizes
#                printed (needs PROTO from `ddmr protocol export --bitrate 500000`)
# `ddmr firmware build` runs all of them. Output goes to $(BUILD), never into the tree.
BUILD ?= ../build/firmware
CC ?= gcc
ARMCC ?= arm-none-eabi-gcc

WARN := -std=c99 -pedantic -Wall -Wextra -Wconversion -Wsign-conversion -Wshadow -Werror
INC := -Iinclude -Iport/replay
CORE := src/fm_qsqrt.c src/fm_qfal.c src/fm_qtrig.c src/fm_sin_table.c src/fm_controller.c src/fm_params.c \
	src/fm_refstream.c
HDRS := $(wildcard include/*.h) port/replay/fm_replay.h
REPLAY := port/replay/fm_replay.c

HOST := $(BUILD)/host
M4 := $(BUILD)/m4
# -fno-tree-loop-distribute-patterns: keeps GCC from turning mini_libc's memset loop into
# a call to memset itself.
M4OPT ?= -O2
M4FLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft $(M4OPT) -ffreestanding -fno-common \
	-ffunction-sections -fdata-sections -fno-tree-loop-distribute-patterns
M4LINK := -nostdlib -Wl,--gc-sections -Tport/mps2-an386/mps2_an386.ld
M4PORT := port/mps2-an386/startup.c port/mps2-an386/semihost.c port/mps2-an386/mini_libc.c

.PHONY: all host opt m4 m4stack blank socketcan drive stm32g431 stm32f405 conformance clean
all: host m4 blank

host: $(HOST)/libfm.so $(HOST)/fm_replay $(HOST)/fm_replay_san

$(HOST)/libfm.so: $(CORE) $(REPLAY) port/host/fm_host_exports.c $(HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(INC) -O2 -fPIC -shared -o $@ $(CORE) $(REPLAY) port/host/fm_host_exports.c

$(HOST)/fm_replay: $(CORE) $(REPLAY) port/host/fm_replay_main.c $(HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(INC) -O2 -o $@ $(CORE) $(REPLAY) port/host/fm_replay_main.c

$(HOST)/fm_replay_san: $(CORE) $(REPLAY) port/host/fm_replay_main.c $(HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(INC) -O1 -g -fsanitize=undefined,address -fno-sanitize-recover=all \
		-fno-omit-frame-pointer -o $@ $(CORE) $(REPLAY) port/host/fm_replay_main.c

# The same runner at the other optimisation levels the report checks bit-exact.
OPT_LEVELS := O0 Os O3
OPT_RUNNERS := $(foreach o,$(OPT_LEVELS),$(HOST)/fm_replay_$(o))
opt: $(OPT_RUNNERS)

$(OPT_RUNNERS): $(HOST)/fm_replay_%: $(CORE) $(REPLAY) port/host/fm_replay_main.c $(HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(INC) -$* -o $@ $(CORE) $(REPLAY) port/host/fm_replay_main.c

m4: $(M4)/fm_m4.elf $(M4)/fm_m4_replay.elf $(M4)/fm_m4_bench.elf

# Per-function stack frames and the call graph of the controller on the Cortex-M4, at M4OPT.
STACK_OBJS := $(patsubst src/%.c,$(M4)/stack/%.o,$(CORE))
m4stack: $(STACK_OBJS)

$(STACK_OBJS): $(M4)/stack/%.o: src/%.c $(HDRS)
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) $(INC) $(M4FLAGS) -fstack-usage -fcallgraph-info=su -c -o $@ $<

# The controller image: startup, a tick loop, the controller and its configuration.
# Its sizes are the report's.
$(M4)/fm_m4.elf: $(CORE) $(M4PORT) port/mps2-an386/main_controller.c port/mps2-an386/fm_config_paper.c port/mps2-an386/mps2_an386.ld $(HDRS)
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) $(INC) -Iport/mps2-an386 $(M4FLAGS) $(M4LINK) -o $@ $(CORE) $(M4PORT) \
		port/mps2-an386/main_controller.c port/mps2-an386/fm_config_paper.c -lgcc

# The replay harness: the controller plus a recorded trace ($(M4)/trace.c, the whole run)
# or its first ticks ($(M4)/trace_bench.c, for the instruction trace); semihosting output.
$(M4)/fm_m4_replay.elf $(M4)/fm_m4_bench.elf: $(M4)/fm_m4_%.elf: $(M4)/trace_%.c $(CORE) $(REPLAY) $(M4PORT) port/mps2-an386/main_replay.c port/mps2-an386/mps2_an386.ld $(HDRS)
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) $(INC) -Iport/mps2-an386 $(M4FLAGS) $(M4LINK) -o $@ $(CORE) $(REPLAY) $(M4PORT) \
		port/mps2-an386/main_replay.c $< -lgcc

# The SocketCAN controller node: the same sources plus the protocol C that
# `ddmr protocol export --out $(PROTO)` writes (ddmr.h/.c, ddmr_e2e.h/.c).
PROTO ?= $(BUILD)/protocol
socketcan: $(BUILD)/socketcan/fm_can_node

# The generated protocol C is compiled with the warnings cantools' output passes.
$(BUILD)/socketcan/fm_can_node: $(CORE) $(REPLAY) port/socketcan/fm_can_node.c $(PROTO)/ddmr.c $(PROTO)/ddmr_e2e.c $(HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(INC) -I$(PROTO) -O2 -c port/socketcan/fm_can_node.c -o $(BUILD)/socketcan/fm_can_node.o
	$(CC) -std=c99 -Wall -Werror -I$(PROTO) -O2 -c $(PROTO)/ddmr.c -o $(BUILD)/socketcan/ddmr.o
	$(CC) -std=c99 -Wall -Werror -I$(PROTO) -O2 -c $(PROTO)/ddmr_e2e.c -o $(BUILD)/socketcan/ddmr_e2e.o
	$(CC) $(WARN) $(INC) -O2 -o $@ $(BUILD)/socketcan/fm_can_node.o $(BUILD)/socketcan/ddmr.o \
		$(BUILD)/socketcan/ddmr_e2e.o $(CORE) $(REPLAY) -lm

# The drive-side protocol kit (ddmr_drive.h) with the exported ddmr_e2e.c: the ctypes host
# library (plain, and UBSan for the tests: ASan cannot be loaded into Python without a
# preload), the blank port, and the Cortex-M4 objects whose undefined symbols the tests read
# (no float helper, no heap).
DRIVE := src/ddmr_drive.c $(PROTO)/ddmr_e2e.c
DRIVE_HDRS := include/ddmr_drive.h include/ddmr_drive_port.h $(PROTO)/ddmr_e2e.h
drive: $(HOST)/libddmr_drive.so $(HOST)/libddmr_drive_ubsan.so $(BUILD)/blank/ddmr_drive_blank.o \
	$(M4)/ddmr_drive.o $(M4)/ddmr_e2e.o

$(HOST)/libddmr_drive.so: $(DRIVE) port/host/ddmr_drive_host.c $(DRIVE_HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) -Iinclude -I$(PROTO) -O2 -fPIC -shared -o $@ $(DRIVE) port/host/ddmr_drive_host.c

$(HOST)/libddmr_drive_ubsan.so: $(DRIVE) port/host/ddmr_drive_host.c $(DRIVE_HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) -Iinclude -I$(PROTO) -O1 -g -fPIC -shared -fsanitize=undefined -fno-sanitize-recover=all \
		-o $@ $(DRIVE) port/host/ddmr_drive_host.c

$(BUILD)/blank/ddmr_drive_blank.o: port/blank/ddmr_drive_port_blank.c $(DRIVE_HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) -Iinclude -I$(PROTO) -c -o $@ port/blank/ddmr_drive_port_blank.c

$(M4)/ddmr_drive.o: src/ddmr_drive.c $(DRIVE_HDRS)
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) -Iinclude -I$(PROTO) $(M4FLAGS) -c -o $@ src/ddmr_drive.c

$(M4)/ddmr_e2e.o: $(PROTO)/ddmr_e2e.c $(DRIVE_HDRS)
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) -I$(PROTO) $(M4FLAGS) -c -o $@ $(PROTO)/ddmr_e2e.c

# The example drive port (port/stm32g431/): the kit, the portable drive app and the
# register-level STM32G431 hardware layer with its own startup and linker script, hard-float
# ABI at -Os. The sizes of the kit, the app, the hardware layer and the linked image are
# printed (docs/FIRMWARE.md quotes them; tests/firmware/test_stm32_port.py holds it to them).
STM32 := $(BUILD)/stm32g431
STM32_DIR := port/stm32g431
STM32FLAGS := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os -ffreestanding -fno-common \
	-ffunction-sections -fdata-sections -fno-tree-loop-distribute-patterns
STM32INC := -Iinclude -I$(PROTO) -I$(STM32_DIR)
STM32_HDRS := $(DRIVE_HDRS) $(PROTO)/ddmr_bit_timing.h $(STM32_DIR)/ddmr_board.h $(STM32_DIR)/stm32g431_regs.h
STM32_OBJS := $(STM32)/ddmr_drive.o $(STM32)/ddmr_e2e.o $(STM32)/drive_app.o $(STM32)/board_stm32g431.o \
	$(STM32)/startup_stm32g431.o $(STM32)/mini_libc.o
stm32g431: $(STM32)/ddmr_drive_stm32g431.elf $(STM32)/ddmr_drive_stm32g431.bin
	arm-none-eabi-size $(STM32_OBJS) $(STM32)/ddmr_drive_stm32g431.elf

$(STM32)/ddmr_drive.o: src/ddmr_drive.c $(STM32_HDRS)
$(STM32)/ddmr_e2e.o: $(PROTO)/ddmr_e2e.c $(STM32_HDRS)
$(STM32)/drive_app.o $(STM32)/board_stm32g431.o $(STM32)/startup_stm32g431.o: $(STM32)/%.o: $(STM32_DIR)/%.c $(STM32_HDRS)
$(STM32)/mini_libc.o: port/mps2-an386/mini_libc.c
$(STM32_OBJS):
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) $(STM32INC) $(STM32FLAGS) -c -o $@ $<

$(STM32)/ddmr_drive_stm32g431.elf: $(STM32_OBJS) $(STM32_DIR)/stm32g431.ld
	$(ARMCC) $(STM32FLAGS) -nostdlib -Wl,--gc-sections -T$(STM32_DIR)/stm32g431.ld \
		-Wl,-Map=$(STM32)/ddmr_drive_stm32g431.map -o $@ $(STM32_OBJS) -lgcc

$(STM32)/ddmr_drive_stm32g431.bin: $(STM32)/ddmr_drive_stm32g431.elf
	arm-none-eabi-objcopy -O binary $< $@

# The host build of the same drive app (port/conformance/): the board link's hardware layer
# (a Unix hub for CAN, the plant link for the PWM, encoders and fault inputs, the hub's frames
# taken at each period boundary as the CAN receive interrupt).
conformance: $(BUILD)/conformance/ddmr_board_host

$(BUILD)/conformance/ddmr_board_host: $(DRIVE) $(STM32_DIR)/drive_app.c port/conformance/board_host.c \
		$(DRIVE_HDRS) $(STM32_DIR)/ddmr_board.h
	@mkdir -p $(dir $@)
	$(CC) $(WARN) -Iinclude -I$(PROTO) -I$(STM32_DIR) -O2 -o $@ $(DRIVE) $(STM32_DIR)/drive_app.c \
		port/conformance/board_host.c

# The controller board's port (port/stm32f405/): the controller, its configuration, the
# protocol C, the controller app and the register-level STM32F405 layer with its own startup
# and linker script, at the Cortex-M4 images' flags (soft-float ABI, -O2: the fm_tick code is the
# benchmarked one; with -mfloat-abi=hard GCC moves 64-bit constants through d-registers), every
# object with -fstack-usage -fcallgraph-info=su (the report's worst-case stack is read from
# the .ci files of exactly the objects of the real link). The QEMU images swap can_bxcan.c
# for qemu_sim.c (a simulated bus with the drive kit on it; QEMU models no bxCAN) and add
# semihosting; _busy and _hang are the overrun and watchdog-feed variants, _nostream the one
# whose simulated host streams no reference (the enable gate stays shut).
F405 := $(BUILD)/stm32f405
F405_DIR := port/stm32f405
F405FLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft -O2 -ffreestanding -fno-common \
	-ffunction-sections -fdata-sections -fno-tree-loop-distribute-patterns
F405SU := -fstack-usage -fcallgraph-info=su
F405INC := -Iinclude -I$(PROTO) -I$(F405_DIR) -I$(F405_DIR)/libc -Iport/mps2-an386
F405_HDRS := $(HDRS) $(PROTO)/ddmr.h $(PROTO)/ddmr_e2e.h $(PROTO)/ddmr_bit_timing.h $(wildcard $(F405_DIR)/*.h)
F405_CORE := $(patsubst src/%.c,$(F405)/%.o,$(CORE)) $(F405)/fm_config_paper.o
F405_PROTO := $(F405)/ddmr.o $(F405)/ddmr_e2e.o
F405_APP := $(F405)/ctrl_app.o
F405_BOARD := $(F405)/board_stm32f405.o $(F405)/can_bxcan.o $(F405)/startup_stm32f405.o $(F405)/mini_libc.o
F405_OBJS := $(F405_CORE) $(F405_PROTO) $(F405_APP) $(F405_BOARD)
F405Q := $(F405)/qemu
F405Q_COMMON := $(F405_CORE) $(F405_PROTO) $(F405)/mini_libc.o $(F405Q)/ctrl_app.o $(F405Q)/board_stm32f405.o \
	$(F405Q)/startup_stm32f405.o $(F405Q)/ddmr_drive.o $(F405Q)/semihost.o
F405_LINK = $(ARMCC) $(F405FLAGS) -nostdlib -Wl,--gc-sections -T$(F405_DIR)/stm32f405.ld -Wl,-Map=$(basename $@).map
stm32f405: $(F405)/ctrl_stm32f405.elf $(F405)/ctrl_stm32f405.bin $(F405Q)/ctrl_stm32f405_qemu.elf \
		$(F405Q)/ctrl_stm32f405_qemu_busy.elf $(F405Q)/ctrl_stm32f405_qemu_hang.elf \
		$(F405Q)/ctrl_stm32f405_qemu_nostream.elf
	arm-none-eabi-size $(F405_OBJS) $(F405)/ctrl_stm32f405.elf $(F405Q)/ctrl_stm32f405_qemu.elf

$(patsubst src/%.c,$(F405)/%.o,$(CORE)): $(F405)/%.o: src/%.c $(F405_HDRS)
$(F405)/fm_config_paper.o: port/mps2-an386/fm_config_paper.c $(F405_HDRS)
$(F405)/ddmr_e2e.o: $(PROTO)/ddmr_e2e.c $(F405_HDRS)
$(F405_APP) $(F405)/board_stm32f405.o $(F405)/can_bxcan.o $(F405)/startup_stm32f405.o: $(F405)/%.o: $(F405_DIR)/%.c $(F405_HDRS)
$(F405)/mini_libc.o: port/mps2-an386/mini_libc.c
$(filter-out $(F405)/ddmr.o,$(F405_OBJS)):
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) $(F405INC) $(F405FLAGS) $(F405SU) -c -o $@ $<

# cantools' generated C, with the warnings its output passes (as the socketcan node's)
$(F405)/ddmr.o: $(PROTO)/ddmr.c $(F405_HDRS)
	@mkdir -p $(dir $@)
	$(ARMCC) -std=c99 -Wall -Werror $(F405INC) $(F405FLAGS) $(F405SU) -c -o $@ $<

$(F405Q)/ctrl_app.o $(F405Q)/board_stm32f405.o $(F405Q)/startup_stm32f405.o $(F405Q)/qemu_sim.o: $(F405Q)/%.o: $(F405_DIR)/%.c $(F405_HDRS)
$(F405Q)/qemu_sim_busy.o $(F405Q)/qemu_sim_hang.o $(F405Q)/qemu_sim_nostream.o: $(F405_DIR)/qemu_sim.c $(F405_HDRS)
$(F405Q)/ddmr_drive.o: src/ddmr_drive.c $(F405_HDRS)
$(F405Q)/semihost.o: port/mps2-an386/semihost.c
$(F405Q)/qemu_sim_busy.o: F405QDEF := -DF405_QEMU_BUSY_AT=700u
$(F405Q)/qemu_sim_hang.o: F405QDEF := -DF405_QEMU_HANG_AT=700u
$(F405Q)/qemu_sim_nostream.o: F405QDEF := -DF405_QEMU_HOST_STREAM=0u
$(F405Q)/%.o:
	@mkdir -p $(dir $@)
	$(ARMCC) $(WARN) $(F405INC) $(F405FLAGS) $(F405SU) -DF405_QEMU $(F405QDEF) -c -o $@ $<

$(F405)/ctrl_stm32f405.elf: $(F405_OBJS) $(F405_DIR)/stm32f405.ld
	$(F405_LINK) -o $@ $(F405_OBJS) -lgcc

$(F405)/ctrl_stm32f405.bin: $(F405)/ctrl_stm32f405.elf
	arm-none-eabi-objcopy -O binary $< $@

$(F405Q)/ctrl_stm32f405_qemu.elf: $(F405Q)/ctrl_stm32f405_qemu%.elf: $(F405Q_COMMON) $(F405Q)/qemu_sim%.o $(F405_DIR)/stm32f405.ld
	$(F405_LINK) -o $@ $(F405Q_COMMON) $(F405Q)/qemu_sim$*.o -lgcc
$(F405Q)/ctrl_stm32f405_qemu_busy.elf $(F405Q)/ctrl_stm32f405_qemu_hang.elf $(F405Q)/ctrl_stm32f405_qemu_nostream.elf: $(F405Q)/ctrl_stm32f405_qemu%.elf: $(F405Q_COMMON) $(F405Q)/qemu_sim%.o $(F405_DIR)/stm32f405.ld
	$(F405_LINK) -o $@ $(F405Q_COMMON) $(F405Q)/qemu_sim$*.o -lgcc

blank: $(BUILD)/blank/fm_blank.o

$(BUILD)/blank/fm_blank.o: port/blank/fm_port_blank.c $(HDRS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(INC) -c -o $@ port/blank/fm_port_blank.c

clean:
	rm -rf $(BUILD)
