# The flight software: the shared library of the back-to-back tests (libhsvfsw.so) and the flight
# controller process hsv-fc (the C `hsv fc`). `hsv fsw build` runs this with BUILD set to the
# git-ignored build directory and PYTHON to the project's interpreter (pymavlink's mavgen generates the
# MAVLink C headers of the project's dialect into $(BUILD)/mavlink at build time; never committed).
BUILD ?= ../../build/fsw
CC ?= gcc
PYTHON ?= python3
CFLAGS ?= -std=c11 -O2 -Wall -Wextra -Wpedantic -Werror -fPIC
DIALECT := ../../interfaces/dialect/hsv.xml
MAVLINK := $(BUILD)/mavlink
LIB_SRC := src/tables.c src/controller.c src/repr.c
FC_SRC := src/fc_main.c src/fc_gs.c src/fc_wire.c src/fc_out.c
LIB_OBJ := $(patsubst src/%.c,$(BUILD)/%.o,$(LIB_SRC))
FC_OBJ := $(patsubst src/%.c,$(BUILD)/%.o,$(FC_SRC))

all: $(BUILD)/libhsvfsw.so $(BUILD)/hsv-fc

$(LIB_OBJ): $(BUILD)/%.o: src/%.c include/hsv_fsw.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -Iinclude -c $< -o $@

$(FC_OBJ): $(BUILD)/%.o: src/%.c src/fc.h include/hsv_fsw.h $(MAVLINK)/hsv/mavlink.h
	$(CC) $(CFLAGS) -Iinclude -I$(MAVLINK) -c $< -o $@

$(BUILD)/libhsvfsw.so: $(LIB_OBJ)
	$(CC) -shared -o $@ $(LIB_OBJ) -lm

$(BUILD)/hsv-fc: $(FC_OBJ) $(LIB_OBJ)
	$(CC) -o $@ $(FC_OBJ) $(LIB_OBJ) -lm

# mavgen needs common.xml, standard.xml and minimal.xml beside the dialect (pymavlink ships them)
$(MAVLINK)/hsv/mavlink.h: $(DIALECT)
	@rm -rf $(MAVLINK).tmp && mkdir -p $(MAVLINK).tmp/xml
	@V20=$$($(PYTHON) -c 'import os, pymavlink; print(os.path.join(os.path.dirname(pymavlink.__file__), "dialects", "v20"))') \
	  && cp $$V20/common.xml $$V20/standard.xml $$V20/minimal.xml $(MAVLINK).tmp/xml/
	@cp $(DIALECT) $(MAVLINK).tmp/xml/hsv.xml
	@$(PYTHON) -m pymavlink.tools.mavgen --lang=C --wire-protocol=2.0 --output=$(MAVLINK).tmp/out \
	  $(MAVLINK).tmp/xml/hsv.xml > $(MAVLINK).tmp/mavgen.log 2>&1 || (cat $(MAVLINK).tmp/mavgen.log; exit 1)
	@rm -rf $(MAVLINK) && mv $(MAVLINK).tmp/out $(MAVLINK) && rm -rf $(MAVLINK).tmp

clean:
	rm -rf $(BUILD)

.PHONY: all clean
