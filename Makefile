# flexarm-hil. `make run`: set up, build the FMU if missing or stale, run the
# paper's scenarios. `make test`: set up, build, run every test.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FMU_SRC := $(wildcard plant_fmu/c/*.c plant_fmu/c/*.h) plant_fmu/variables.py plant_fmu/build.py plant_fmu/reference.py
FMUS := build/flexarm_fmi2.fmu build/flexarm_fmi3.fmu
FW_SRC := firmware_model/c/flexarm_fw.c firmware_model/c/flexarm_fw.h firmware_model/c/fa_dsp.h \
	firmware_model/c/fa_node.c firmware_model/c/fa_node.h firmware_model/c/fa_xcp.c firmware_model/c/fa_xcp.h \
	firmware_model/c/fa_xcp_key.c
FW_LIB := build/libflexarm_fw.so
# the frames' C pack/unpack code, generated from the DBC (the contract) by cantools
DBC := bus/flexarm.dbc
FD_DBC := bus/flexarm_fd.dbc
BUS_C := build/bus_c/flexarm.c build/bus_c/flexarm.h build/bus_c/fa_frames.c build/bus_c/flexarm_fd.c \
	build/bus_c/flexarm_fd.h
FW_C := firmware_model/c/flexarm_fw.c firmware_model/c/fa_node.c firmware_model/c/fa_xcp.c \
	firmware_model/c/fa_xcp_key.c build/bus_c/flexarm.c build/bus_c/fa_frames.c
# the host's node takes the CAN FD arrangement's FA_TICK too (-DFA_NODE_FD=1, flexarm_fd.dbc's codecs); the
# Cortex-M4 images, for a board whose bxCAN is classic CAN only, leave it out
HOST_FW_C := $(FW_C) build/bus_c/flexarm_fd.c
# -ffp-contract=off: no fused multiply-add, so float32 rounds as the emulator does
FW_CFLAGS := -std=c99 -O2 -ffp-contract=off -Wall -Wextra -Werror -Wconversion
ARM_CC ?= arm-none-eabi-gcc
ARM_CFLAGS := -std=c99 -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2 -ffreestanding \
	-ffp-contract=off -Wall -Wextra -Werror

.PHONY: docs pictures cli-reference chromium guest-tools test-socketcan lock setup fmu bus-c firmware engine firmware-arm firmware-arm-noxcp firmware-coverage board arm-toolchain can-utils run run-rig run-design run-scenarios run-gains test \
	bench validate clean

# the versions are pinned by constraints.txt (the ones the tests and figures were measured with); `make lock`
# refreshes it from a fresh venv with the newest versions pyproject.toml allows
$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $@

LOCK_VENV := build/lock-venv
lock:
	rm -rf $(LOCK_VENV)
	$(PY) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install -q --upgrade pip
	$(LOCK_VENV)/bin/python -m pip install -q -e '.[test]'
	{ sed -n '/^#/p' constraints.txt; $(LOCK_VENV)/bin/python -m pip freeze --exclude-editable; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	rm -rf $(LOCK_VENV)

setup: $(STAMP)

$(FMUS) &: $(FMU_SRC) $(STAMP)
	$(BIN)/python -m plant_fmu.build --out build

fmu: $(FMUS)

$(BUS_C) &: $(DBC) $(FD_DBC) bus/c_glue.py $(STAMP)
	mkdir -p build/bus_c
	$(BIN)/cantools generate_c_source --no-floating-point-numbers $(DBC) -o build/bus_c
	$(BIN)/cantools generate_c_source --no-floating-point-numbers --database-name flexarm_fd $(FD_DBC) -o build/bus_c
	$(BIN)/python -m bus.c_glue $(DBC) build/bus_c/fa_frames.c

bus-c: $(BUS_C)

# the C reference of the controller tick and node, for the host (called through ctypes), with the statistics the
# emulator keeps (FA_FW_STATS: peaks, saturations, overflows), so that it can stand in for the emulator
$(FW_LIB): $(FW_SRC) $(BUS_C)
	mkdir -p build
	gcc $(FW_CFLAGS) -DFA_FW_STATS=1 -DFA_NODE_FD=1 -fPIC -shared -I build/bus_c -I firmware_model/c -o $@ $(HOST_FW_C)

firmware: $(FW_LIB)

# the native lock-step engine (hil/engine/c/fa_engine.c): one compiled loop a point, the FMU called through its C API;
# -ffp-contract=off so that its time arithmetic rounds as the Python loop's does. It takes the frames' CRC and
# their generated pack/unpack code from the C reference's library (found next to it: rpath $ORIGIN)
ENGINE_LIB := build/libflexarm_engine.so
$(ENGINE_LIB): hil/engine/c/fa_engine.c hil/engine/c/fa_engine.h $(FW_LIB) $(STAMP)
	mkdir -p build
	gcc $(FW_CFLAGS) -fPIC -shared -I hil/engine/c -I build/bus_c -I firmware_model/c \
	  -I "$$($(BIN)/python -c 'from plant_fmu.build import fmi_header_dir; print(fmi_header_dir())')" \
	  -o $@ hil/engine/c/fa_engine.c -L build -lflexarm_fw -Wl,-rpath,'$$ORIGIN' -lm

engine: $(ENGINE_LIB)

# the same source for a Cortex-M4F, as the MCU would get it: the objects, and an image linked for an
# STM32F4-class memory map (firmware_model/arm/stm32f4.ld) with libgcc for the float64 path's soft-float
# calls, which the processor-in-the-loop back-end runs; prints the sizes and the worst-case stack
ARM_IMAGE := build/arm/flexarm_fw.elf
ARM_SRC := firmware_model/arm/startup.c $(FW_C)
firmware-arm: $(BUS_C) $(STAMP)
	@echo '#include <string.h>' | $(ARM_CC) -E -x c - >/dev/null 2>&1 || $(MAKE) --no-print-directory arm-toolchain
	mkdir -p build/arm
	$(ARM_CC) $(ARM_CFLAGS) -c -o build/arm/flexarm_fw.o firmware_model/c/flexarm_fw.c
	$(ARM_CC) $(ARM_CFLAGS) -I build/bus_c -c -o build/arm/fa_node.o firmware_model/c/fa_node.c
	$(ARM_CC) $(ARM_CFLAGS) -I build/bus_c -c -o build/arm/fa_xcp.o firmware_model/c/fa_xcp.c
	$(ARM_CC) $(ARM_CFLAGS) -I build/bus_c -c -o build/arm/fa_xcp_key.o firmware_model/c/fa_xcp_key.c
	$(ARM_CC) $(ARM_CFLAGS) -c -o build/arm/flexarm_frames.o build/bus_c/flexarm.c
	$(ARM_CC:gcc=size) build/arm/flexarm_fw.o build/arm/fa_node.o build/arm/fa_xcp.o build/arm/fa_xcp_key.o build/arm/flexarm_frames.o
	cd build/arm && $(ARM_CC) $(ARM_CFLAGS) -fstack-usage -I ../bus_c -I ../../firmware_model/c -nostartfiles \
	  -specs=nano.specs -T ../../firmware_model/arm/stm32f4.ld -Wl,-Map=flexarm_fw.map -o flexarm_fw.elf \
	  $(addprefix ../../,$(ARM_SRC)) -lgcc -lc_nano
	$(BIN)/python -m firmware_model.pil $(ARM_IMAGE)

# the production image without the XCP slave (-DFA_XCP=0: XCP frames are foreign to it), beside the full one, for
# its flash and stack figures (docs/reference/xcp.md#production-builds)
ARM_NOXCP := build/arm/flexarm_fw_noxcp.elf
firmware-arm-noxcp: firmware-arm
	cd build/arm && $(ARM_CC) $(ARM_CFLAGS) -DFA_XCP=0 -I ../bus_c -I ../../firmware_model/c -nostartfiles \
	  -specs=nano.specs -T ../../firmware_model/arm/stm32f4.ld -o flexarm_fw_noxcp.elf \
	  $(addprefix ../../,$(ARM_SRC)) -lgcc -lc_nano
	$(BIN)/python -m firmware_model.pil $(ARM_NOXCP)

# the flashable image for an STM32F4DISCOVERY with a CAN transceiver on PD0/PD1 (docs/how-to/board-image.md): the
# board layer (firmware_model/board/board.c: clock, bxCAN1, filters, interrupts, heartbeat timer) around the same
# node; the register map generated from ST's SVD (pyOCD's copy), the configuration record (the paper's q31 gains)
# in its own sector. build/board/: .elf, .bin (sectors 0-10), _record.bin (sector 11, 0x080E0000), .hex (both);
# and for the host, libmcu_models.so: the emulated MCU's NVIC, exceptions and bxCAN1 in C, on unicorn's engine
BOARD := build/board/flexarm_board
BOARD_SRC := firmware_model/board/board.c $(FW_C) build/board/fa_board_record.c
board: $(BUS_C) $(STAMP)
	@echo '#include <string.h>' | $(ARM_CC) -E -x c - >/dev/null 2>&1 || $(MAKE) --no-print-directory arm-toolchain
	mkdir -p build/board
	$(BIN)/python -m firmware_model.board.svd build/board/stm32f4_svd.h
	UC=$$($(BIN)/python -c 'import os, unicorn; print(os.path.dirname(os.path.realpath(unicorn.__file__)))') && \
	  gcc -O2 -Wall -Wextra -Werror -fPIC -shared -I build/board -I $$UC/include -o build/board/libmcu_models.so \
	  firmware_model/board/mcu_models.c -L$$UC/lib -l:libunicorn.so.2 -Wl,-rpath,$$UC/lib
	$(BIN)/hil gains export --format q31 --out build/board/gains.bin
	$(BIN)/python -m firmware_model.board.record build/board/gains.bin build/board/fa_board_record.c
	$(BIN)/python -m firmware_model.board.record build/board/gains.bin $(BOARD)_record.bin
	cd build/board && $(ARM_CC) $(ARM_CFLAGS) -fstack-usage -I . -I ../bus_c -I ../../firmware_model/c \
	  -I ../../firmware_model/board -nostartfiles -specs=nano.specs -T ../../firmware_model/board/stm32f407.ld \
	  -Wl,-Map=flexarm_board.map -o flexarm_board.elf $(addprefix ../../,$(BOARD_SRC)) -lgcc -lc_nano
	$(ARM_CC:gcc=objcopy) -O binary -R .fa_record $(BOARD).elf $(BOARD).bin
	$(ARM_CC:gcc=objcopy) -O ihex $(BOARD).elf $(BOARD).hex
	$(BIN)/python -m firmware_model.board.mcu --report $(BOARD).elf

# the C back-end instrumented with gcc's coverage (hil test --coverage builds it itself when stale): build/coverage/
firmware-coverage: $(FW_LIB) $(STAMP)
	$(BIN)/python -m hil.campaigns.testing.coverage build

arm-toolchain:
	@if [ "$$(id -u)" != 0 ]; then \
	  echo "make: $(ARM_CC) with newlib not found; install it (Debian/Ubuntu: sudo apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)" >&2; exit 1; fi
	apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends gcc-arm-none-eabi binutils-arm-none-eabi \
	  libnewlib-arm-none-eabi

validate: fmu
	$(BIN)/python -m fmpy validate build/flexarm_fmi2.fmu
	$(BIN)/python -m fmpy validate build/flexarm_fmi3.fmu

# the main job: the CAN rig (plant, controller, capture as separate processes), then the paper's
# scenarios and a gain table checked before flashing. The rig runs alone (its real-time figures want quiet CPUs);
# the three analyses after it are independent and run side by side, each one's output printed whole when it ends
# the rig beside the rest: it runs at SCHED_FIFO, which CPU work at normal priority does not delay (docs/RELIABILITY.md);
# its verdict 3 (completed, not a clean pass: the summary's first line says why) is reported, not a failure of make run
run: fmu firmware engine
	@$(MAKE) --no-print-directory -j4 --output-sync=target run-rig run-design run-scenarios run-gains

run-rig:
	$(BIN)/hil run --out runs/rig || [ $$? -eq 3 ]

run-design:
	$(BIN)/hil design --margins

run-scenarios:
	$(BIN)/hil scenario all --out runs --quiet

run-gains:
	$(BIN)/hil gains export --format q15 --out runs/gains_q15.bin
	$(BIN)/hil validate-gains runs/gains_q15.bin --out runs/validate_q15.json --plot runs/validate_q15.png

# can-utils: an independent reader of the captures (tests/test_rig.py); installed as root, else skipped
can-utils:
	@command -v log2asc >/dev/null || [ "$$(id -u)" != 0 ] || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends can-utils >/dev/null; }

# chromium: the real browser that opens hil test's HTML report (tests/test_testing.py, through playwright);
# installed as root from Debian, else those tests skip
chromium:
	@command -v chromium >/dev/null || [ "$$(id -u)" != 0 ] || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null; }

# a Linux guest with SocketCAN (tests/guest.py): QEMU, Debian's kernel (vcan as a module) and a static busybox
# for its initramfs; installed as root, else tests/test_guest.py skips with the reason
guest-tools:
	@{ command -v qemu-system-x86_64 >/dev/null && command -v busybox >/dev/null && command -v cpio >/dev/null && \
	  ls /lib/modules/*/kernel/drivers/net/can/vcan.ko* >/dev/null 2>&1; } || [ "$$(id -u)" != 0 ] || { \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	  qemu-system-x86 linux-image-amd64 busybox-static cpio >/dev/null; }

# the SocketCAN tests in the guest: hil vcan up, the rig over vcan0 beside candump, a joining capture, foreign and
# CAN FD traffic (tests/test_socketcan.py through tests/test_guest.py; make test runs them too)
test-socketcan: fmu firmware engine can-utils guest-tools
	$(BIN)/python -m pytest -q -ra tests/test_guest.py

# every test: those that keep to lock-step time on both cores at once (pytest-xdist), then those that run the rig
# in real time, a browser or the guest one at a time (the `serial` mark, tests/conftest.py), so that no other
# test takes their CPUs; both parts run (each listing its ten slowest tests), the exit status is the first failure's
test: fmu firmware engine firmware-arm firmware-arm-noxcp board can-utils chromium guest-tools
	@rc=0; $(BIN)/python -m pytest -q -ra --durations=10 -n 2 -m "not serial" || rc=$$?; \
	$(BIN)/python -m pytest -q -ra --durations=10 -m serial || { s=$$?; [ $$rc != 0 ] || rc=$$s; }; exit $$rc

bench: fmu firmware engine firmware-arm board
	$(BIN)/python bench/bench_plant.py
	$(BIN)/python bench/bench_firmware.py
	$(BIN)/python bench/bench_pil.py
	$(BIN)/python bench/bench_engine.py --points 1000
	$(BIN)/python bench/bench_rig.py
	$(BIN)/python bench/bench_sweep.py --points 16
	$(BIN)/python bench/bench_faults.py
	$(BIN)/python bench/hostile_inputs.py
	$(BIN)/python bench/bench_solver_codes.py
	$(BIN)/python bench/bench_defaults.py

# docs/reference/cli.md: every `hil COMMAND --help`, generated from the parser (tests/test_reference.py fails when
# it is stale)
# the documentation site (mkdocs.yml) into build/docs/, offline, every warning an error: a dead link or anchor
docs: $(STAMP)
	$(BIN)/mkdocs build --quiet

# the pictures docs/ shows, drawn by the tests that check what they show: the tutorial's plots (from its own
# commands) and the live view's screenshot (from the browser test of a live rig)
pictures: fmu firmware engine chromium
	mkdir -p docs/pictures
	FLEXARM_DOC_PICTURES=$(CURDIR)/docs/pictures $(BIN)/python -m pytest -q -p no:randomly tests/test_tutorial.py \
	  tests/test_view.py::test_a_live_rig_in_the_browser

cli-reference: $(STAMP)
	mkdir -p docs/reference
	$(BIN)/python -c 'from hil.cli import reference; print(reference())' > docs/reference/cli.md

clean:
	rm -rf build runs .pytest_cache
