# SoftLoop: `make demo` runs the whole loop, `make test` runs every test. Both bootstrap
# their own environment (Debian packages, .venv) idempotently.
SHELL := /bin/bash
PY := .venv/bin/python
BUILD := build/host
JOBS ?= $(shell nproc)

.PHONY: all bootstrap firmware test test-firmware test-python check-generated models demo bench clean help targets

all: firmware

help:
	@echo "make demo    the whole loop: fw_emu + HIL simulator (planar arm), plot/log/metrics in out/demo"
	@echo "make test    every test: ctest (GoogleTest) and pytest, plus generated-file checks"
	@echo "make bench   benchmarks as JSON in out/bench/"
	@echo "make firmware  build fw_emu and the unit tests into $(BUILD)"

bootstrap:
	@scripts/bootstrap.sh

firmware: bootstrap
	@cmake -S firmware -B $(BUILD) -G Ninja -DSL_PYTHON=$(CURDIR)/$(PY) >/dev/null
	@cmake --build $(BUILD) -j $(JOBS)

test-firmware: firmware
	ctest --test-dir $(BUILD) --output-on-failure -j $(JOBS)

test-python: firmware
	$(PY) -m pytest -q

check-generated: bootstrap
	$(PY) protocol/vectors/make_vectors.py --check
	$(PY) -m host.codegen.default --out firmware/src/models/default_deepc.h --check

models: bootstrap
	$(PY) -m host.codegen.default --out firmware/src/models/default_deepc.h

test: test-firmware check-generated test-python

demo: firmware
	$(PY) -m host.cli demo --out out/demo

bench: firmware
	@mkdir -p out/bench
	$(PY) -m host.cli bench hil --robot planar_arm --json | tee out/bench/hil.json
	for r in swimmer six_input_arm tendon_arm eight_chamber_arm; do \
	  $(PY) -m host.cli bench hil --robot $$r --json --link serial-socket | tee out/bench/hil_$$r.json || exit 1; done
	$(PY) -m host.cli bench learn --json | tee out/bench/learn.json
	$(PY) -m host.cli bench solver --json | tee out/bench/solver.json

targets: bootstrap
	@for t in atmega2560:avr stm32f405:stm32f405; do \
	  tgt=$${t%%:*}; tc=$${t##*:}; \
	  cmake -S firmware -B build/$$tgt -G Ninja -DCMAKE_TOOLCHAIN_FILE=$(CURDIR)/firmware/cmake/toolchain-$$tc.cmake \
	    -DSL_TARGET=$$tgt -DSL_PYTHON=$(CURDIR)/$(PY) >/dev/null && \
	  cmake --build build/$$tgt -j $(JOBS) >/dev/null && \
	  cmake --build build/$$tgt --target size | grep -v '^\[' || exit 1; \
	done

clean:
	rm -rf build out
