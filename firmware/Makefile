# Host build of the reference firmware's protocol codec and trial state machine (system cc, C99).
#   make test        build and run the unit tests
#   make tools       build build/codec_tool (cross-tests against the Python codec: tests/test_firmware.py)
# The STM32H743 build uses app/, protocol/ and hal/stm32h743.c with the board's CubeMX project.
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
BUILD ?= build
SRC := protocol/crc32.c protocol/cobs.c protocol/frame.c app/trial.c hal/host.c
HDR := $(wildcard protocol/*.h app/*.h hal/*.h)

.PHONY: test tools clean
test: $(BUILD)/test_firmware tools
	$(BUILD)/test_firmware

tools: $(BUILD)/codec_tool

$(BUILD)/test_firmware: tests/test_firmware.c $(SRC) $(HDR)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/test_firmware.c $(SRC) -lm

$(BUILD)/codec_tool: tools/codec_tool.c $(SRC) $(HDR)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ tools/codec_tool.c $(SRC) -lm

clean:
	rm -rf $(BUILD)
