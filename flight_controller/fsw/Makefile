# The flight software: a shared library for the back-to-back tests (libhsvfsw.so).
# `hsv fsw build` runs this with BUILD set to the git-ignored build directory.
BUILD ?= ../../build/fsw
CC ?= gcc
CFLAGS ?= -std=c11 -O2 -Wall -Wextra -Wpedantic -Werror -fPIC
SRC := src/tables.c src/controller.c
OBJ := $(patsubst src/%.c,$(BUILD)/%.o,$(SRC))

all: $(BUILD)/libhsvfsw.so

$(BUILD)/%.o: src/%.c include/hsv_fsw.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -Iinclude -c $< -o $@

$(BUILD)/libhsvfsw.so: $(OBJ)
	$(CC) -shared -o $@ $(OBJ) -lm

clean:
	rm -rf $(BUILD)

.PHONY: all clean
