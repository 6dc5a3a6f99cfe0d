# msmtarget: the C11 real-time target. `make` (or `make target` at the top) builds build/;
# `make asan` builds build-asan/ with AddressSanitizer and UBSan for the tests.
# Needs a C11 compiler and OpenSSL's libcrypto headers (Debian: libssl-dev); comedilib's
# headers (libcomedi-dev) are optional: with them the comedi I/O backend is built too.
CC ?= cc
# -ffp-contract=off: no fused multiply-add, so the loop's arithmetic is the numba kernel's
CFLAGS_BASE := -std=c11 -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE -Wall -Wextra -Werror \
	-ffp-contract=off -fno-fast-math
CFLAGS ?= -O2 -g
LDLIBS := -lcrypto -lpthread -lm

HAVE_COMEDI := $(shell printf '#include <comedilib.h>\nint main(void){return 0;}\n' | \
	$(CC) -x c - -o /dev/null -lcomedi 2>/dev/null && echo 1)
ifeq ($(HAVE_COMEDI),1)
  CFLAGS_BASE += -DMSM_HAVE_COMEDI
  LDLIBS += -lcomedi
endif

# the library every program links: the loop, the formats, the I/O, the protocol, the log
LIB_SRC := $(filter-out main.c replay.c, $(wildcard *.c))
PROGRAMS := msmtarget msmtarget-replay
TESTS := $(patsubst tests/%.c,%,$(wildcard tests/test_*.c))

.PHONY: all asan tests clean
all: $(addprefix build/,$(PROGRAMS))
asan:
	$(MAKE) BUILD=build-asan CFLAGS='-O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer' \
		build-asan/msmtarget build-asan/msmtarget-replay $(addprefix build-asan/,$(TESTS))
tests: $(addprefix build-asan/,$(TESTS))

BUILD ?= build
HEADERS := $(wildcard *.h) $(wildcard tests/*.h) $(wildcard tests/comedi_stub/*.h)

$(BUILD)/%.o: %.c $(HEADERS) | $(BUILD)
	$(CC) $(CFLAGS_BASE) $(CFLAGS) -c $< -o $@
$(BUILD)/tests/%.o: tests/%.c $(HEADERS) | $(BUILD)
	@mkdir -p $(BUILD)/tests
	$(CC) $(CFLAGS_BASE) $(CFLAGS) -I. -c $< -o $@
$(BUILD)/msmtarget: $(BUILD)/main.o $(patsubst %.c,$(BUILD)/%.o,$(LIB_SRC))
	$(CC) $(CFLAGS) $^ -o $@ $(LDLIBS)
$(BUILD)/msmtarget-replay: $(BUILD)/replay.o $(patsubst %.c,$(BUILD)/%.o,$(LIB_SRC))
	$(CC) $(CFLAGS) $^ -o $@ $(LDLIBS)
$(BUILD)/test_%: $(BUILD)/tests/test_%.o $(patsubst %.c,$(BUILD)/%.o,$(LIB_SRC))
	$(CC) $(CFLAGS) $^ -o $@ $(LDLIBS)
# test_comedi: io_comedi.c against the in-memory comedilib stand-in of tests/comedi_stub
# (never the real libcomedi, which need not be installed)
STUB_CFLAGS := -DMSM_HAVE_COMEDI -Itests/comedi_stub
$(BUILD)/tests/test_comedi.o: tests/test_comedi.c $(HEADERS) | $(BUILD)
	@mkdir -p $(BUILD)/tests
	$(CC) $(CFLAGS_BASE) $(CFLAGS) $(STUB_CFLAGS) -I. -c $< -o $@
$(BUILD)/tests/io_comedi_stub.o: io_comedi.c $(HEADERS) | $(BUILD)
	@mkdir -p $(BUILD)/tests
	$(CC) $(CFLAGS_BASE) $(CFLAGS) $(STUB_CFLAGS) -c $< -o $@
$(BUILD)/tests/comedi_stub.o: tests/comedi_stub/comedi_stub.c $(HEADERS) | $(BUILD)
	@mkdir -p $(BUILD)/tests
	$(CC) $(CFLAGS_BASE) $(CFLAGS) $(STUB_CFLAGS) -c $< -o $@
$(BUILD)/test_comedi: $(BUILD)/tests/test_comedi.o $(BUILD)/tests/io_comedi_stub.o \
		$(BUILD)/tests/comedi_stub.o $(BUILD)/selftest.o
	$(CC) $(CFLAGS) $^ -o $@ -lm
$(BUILD):
	mkdir -p $@

clean:
	rm -rf build build-asan
