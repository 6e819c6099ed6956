# SoftLoop: `make demo` runs the whole loop, `make test` runs every test. Both bootstrap
# their own environment (Debian packages, .venv) idempotently.
SHELL := /bin/bash
PY := .venv/bin/python
BUILD := build/host
JOBS ?= $(shell nproc)
# sanitizer and fuzz builds (firmware/CMakeLists.txt: SL_SANITIZE, SL_FUZZ)
ASAN_BUILD := build/asan
FUZZ_BUILD := build/fuzz
FUZZERS := cobs frame link dispatch dispatch_model
FUZZ_SECONDS ?= 60
FUZZ_SMOKE_SECONDS ?= 4
SAN_ENV := ASAN_OPTIONS=abort_on_error=1:detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1

.PHONY: all bootstrap firmware test test-firmware test-python check-generated models demo bench clean help targets \
        fuzz fuzz-build fuzz-run test-fuzz test-sanitize test-valgrind valgrind

all: firmware

help:
	@echo "make demo    the whole loop: fw_emu + HIL simulator (planar arm), plot/log/metrics in out/demo"
	@echo "make test    every test: ctest (GoogleTest) and pytest, generated-file checks, the GoogleTest"
	@echo "             suites under ASan + UBSan, and each fuzz harness FUZZ_SMOKE_SECONDS s on its corpus"
	@echo "make bench   benchmarks as JSON in out/bench/"
	@echo "make firmware  build fw_emu and the unit tests into $(BUILD)"
	@echo "make fuzz    each libFuzzer harness (firmware/fuzz/) for FUZZ_SECONDS (default $(FUZZ_SECONDS)) s"
	@echo "make test-sanitize  the GoogleTest suites built and run under ASan + UBSan ($(ASAN_BUILD))"
	@echo "make valgrind  the GoogleTest suites of $(BUILD) under valgrind memcheck, every test"

bootstrap:
	@scripts/bootstrap.sh

firmware: bootstrap
	@cmake -S firmware -B $(BUILD) -G Ninja -DSL_PYTHON=$(CURDIR)/$(PY) >/dev/null
	@cmake --build $(BUILD) -j $(JOBS)

test-firmware: firmware
	ctest --test-dir $(BUILD) --output-on-failure -j $(JOBS)

# Two passes: most tests spread over $(JOBS) workers (pytest-xdist, one file per worker at a time,
# one BLAS / OpenMP thread each), then the ones marked `alone` by themselves: those on the wall
# clock, and the long lockstep experiments (pyproject.toml says why).
PAR_ENV := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
test-python: firmware
	$(PAR_ENV) $(PY) -m pytest -q -n $(JOBS) --dist loadfile -m "not alone" --durations=25
	$(PY) -m pytest -q -m alone --durations=10

check-generated: bootstrap
	$(PY) protocol/vectors/make_vectors.py --check
	$(PY) -m host.codegen.default --out firmware/src/models/default_deepc.h --check

models: bootstrap
	$(PY) -m host.codegen.default --out firmware/src/models/default_deepc.h

test: test-firmware check-generated test-sanitize test-valgrind test-fuzz test-python

# The unit tests again, everything built with -fsanitize=address,undefined -fno-sanitize-recover=all.
test-sanitize: bootstrap
	@cmake -S firmware -B $(ASAN_BUILD) -G Ninja -DSL_SANITIZE=ON -DSL_PYTHON=$(CURDIR)/$(PY) >/dev/null
	@cmake --build $(ASAN_BUILD) -j $(JOBS)
	$(SAN_ENV) ctest --test-dir $(ASAN_BUILD) --output-on-failure -j $(JOBS)

# libFuzzer harnesses (clang, ASan + UBSan). Each run writes what it finds to a scratch corpus
# under $(FUZZ_BUILD)/corpus (the committed seeds in firmware/fuzz/corpus are only read) and a
# crashing input to $(FUZZ_BUILD)/artifacts/.
fuzz-build: bootstrap
	@cmake -S firmware -B $(FUZZ_BUILD) -G Ninja -DSL_FUZZ=ON -DSL_BUILD_TESTS=OFF \
	  -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ -DSL_PYTHON=$(CURDIR)/$(PY) >/dev/null
	@cmake --build $(FUZZ_BUILD) -j $(JOBS)

# FUZZ_SECONDS per harness; prints each harness's executions (libFuzzer's final stats). The
# scratch corpus $(FUZZ_BUILD)/corpus/<harness> grows from run to run.
fuzz: fuzz-build
	@$(MAKE) --no-print-directory fuzz-run FUZZ_TIME=$(FUZZ_SECONDS) FUZZ_WORK=$(FUZZ_BUILD)/corpus

# the smoke that make test runs: FUZZ_SMOKE_SECONDS per harness from its committed corpus alone
# (a fresh scratch dir each time, so every run starts from the same seeds)
test-fuzz: fuzz-build
	@rm -rf $(FUZZ_BUILD)/smoke
	@$(MAKE) --no-print-directory fuzz-run FUZZ_TIME=$(FUZZ_SMOKE_SECONDS) FUZZ_WORK=$(FUZZ_BUILD)/smoke

# one input slower than 20 s is a hang (the slowest unit seen takes well under 1 s)
fuzz-run:
	@mkdir -p $(FUZZ_BUILD)/artifacts
	@for h in $(FUZZERS); do \
	  seeds=firmware/fuzz/corpus/$${h%_model}; work=$(FUZZ_WORK)/$$h; mkdir -p $$work; \
	  log=$(FUZZ_BUILD)/fuzz_$$h.log; \
	  $(SAN_ENV) $(FUZZ_BUILD)/fuzz/fuzz_$$h -max_total_time=$(FUZZ_TIME) -timeout=20 -print_final_stats=1 \
	    -artifact_prefix=$(FUZZ_BUILD)/artifacts/$$h- $$work $$seeds >$$log 2>&1; rc=$$?; \
	  execs=$$(sed -n 's/^stat::number_of_executed_units: *//p' $$log); \
	  rate=$$(sed -n 's/^stat::average_exec_per_sec: *//p' $$log); \
	  cov=$$(grep -o 'cov: [0-9]*' $$log | tail -1); \
	  if [ $$rc -ne 0 ]; then tail -40 $$log; \
	    echo "fuzz_$$h FAILED (exit $$rc) after $${execs:-?} executions: input in $(FUZZ_BUILD)/artifacts/, log $$log" >&2; exit 1; fi; \
	  echo "fuzz_$$h: $${execs:-?} executions in $(FUZZ_TIME) s ($${rate:-?}/s), $$cov, corpus $$(ls $$work | wc -l) + $$(ls $$seeds | wc -l) seeds"; \
	done

# The unit tests of $(BUILD) under valgrind memcheck (uninitialised reads, which ASan does not
# see; definite leaks). make valgrind runs every test (about 50 s); make test skips the numeric
# parity sweeps of VALGRIND_SLOW (45 of those 50 s), which test-sanitize runs in full.
VALGRIND_SLOW := Qp.RandomRateLimitedQpsMatchDoubleReference:Qp.CondensedMpcHorizon45:Qp.WarmStartTakesFewerIterationsOnPerturbedProblem:*.ParityWithDoubleQp
VALGRIND := valgrind -q --error-exitcode=1 --errors-for-leak-kinds=definite --leak-check=full
valgrind: firmware
	@for t in fw_tests fw_model_tests; do echo "valgrind $(BUILD)/$$t"; \
	  $(VALGRIND) $(BUILD)/$$t --gtest_brief=1 || exit 1; done

test-valgrind: firmware
	@for t in fw_tests fw_model_tests; do echo "valgrind $(BUILD)/$$t (without $(VALGRIND_SLOW))"; \
	  $(VALGRIND) $(BUILD)/$$t --gtest_brief=1 --gtest_filter=-$(VALGRIND_SLOW) || exit 1; done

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
	@cmake -S firmware/pil -B build/simavr_pil -G Ninja >/dev/null && cmake --build build/simavr_pil >/dev/null
	@echo "processor in the loop: build/<target>/softloop_<target>_hil.elf, build/simavr_pil/simavr_pil"

clean:
	rm -rf build out
