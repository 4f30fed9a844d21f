# Host harness of the emitted network: make (plain), make asan, make run FRAMES="a.pgm b.pgm".
# The sources are the ones of the GAP8 application one folder up; only the port differs.
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2 -ffp-contract=off
SRC_DIR := ..
SRCS := $(SRC_DIR)/ddnd_kernels.c $(SRC_DIR)/ddnd_kernels_f32.c $(SRC_DIR)/ddnd_network.c $(SRC_DIR)/ddnd_tiles.c \
        $(SRC_DIR)/ddnd_port_mem.c $(SRC_DIR)/ddnd_l3_image.c $(SRC_DIR)/ddnd_control.c \
        $(SRC_DIR)/ddnd_pgm.c $(SRC_DIR)/ddnd_app.c $(SRC_DIR)/ddnd_port_host.c \
        $(SRC_DIR)/ddnd_port_files.c host_main.c
OUT ?= out

host_main: $(SRCS)
	$(CC) $(CFLAGS) -I$(SRC_DIR) $(SRCS) -o $@

host_main_asan: $(SRCS)
	$(CC) $(CFLAGS) -fsanitize=address,undefined -fno-sanitize-recover=all -g -I$(SRC_DIR) $(SRCS) -o $@

asan: host_main_asan

run: host_main
	mkdir -p $(OUT) && ./host_main $(OUT) $(FRAMES)

clean:
	rm -f host_main host_main_asan

.PHONY: asan run clean
