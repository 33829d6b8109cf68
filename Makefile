# mobman-hil: `make test` sets everything up and runs the whole suite; `.ci/run` is what CI runs.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-done
NATIVE_SRC := $(shell find native -type f 2>/dev/null) dbc/mobile_manipulator.dbc hil/contract.py
BUILD_LOG := build/setup.log
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)

# The throw-away QEMU guest with a real kernel and vcan0 (../shared/tools/vcan-guest next to the checkout).
VCAN_GUEST ?= $(firstword $(wildcard ../shared/tools/vcan-guest /work/shared/tools/vcan-guest))
VCAN_HOME ?= /var/tmp/vcan-guest
GUEST_TIMEOUT ?= 2400
# in the guest / is read-only: no cache, no bytecode; a missing vcan0 is a failure there, not a skip
GUEST_PYTEST := env HIL_REQUIRE_SOCKETCAN=1 PYTHONDONTWRITEBYTECODE=1 \
	$(BIN)/pytest -v -rs --color=no -p no:cacheprovider -m socketcan tests/socketcan

.PHONY: setup test lint coverage mutate mutate-changed socketcan-guest demo bench bench-guest clean

setup: $(STAMP)

# idempotent: re-runs when pyproject.toml or the native sources change (or the venv is gone). The build
# requirements go into the venv itself (one copy of pin, built against and run with), then pip builds the
# compiled engines without an isolated build env, into the persistent build/ (incremental rebuilds).
$(STAMP): pyproject.toml $(NATIVE_SRC)
	@$(PYTHON) -c 'import ensurepip, venv' 2>/dev/null || { echo "installing python3-venv (Debian ships venv apart)"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq python3-venv; }
	@test -f /usr/include/openssl/evp.h || ! command -v apt-get >/dev/null || { echo "installing libssl-dev (the SecOC MAC)"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq libssl-dev; }
	@test -f /usr/include/msgpack.h || ! command -v apt-get >/dev/null || { echo "installing libmsgpack-dev (the compiled udp_multicast edge)"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq libmsgpack-dev; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q $$($(BIN)/python -c 'import tomllib; print(" ".join(repr(r) for r in tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"]))' | tr -d "'") cmake ninja
	@$(BIN)/python native/tools/preflight.py
	@mkdir -p build
	@echo "$(BIN)/python -m pip install --no-build-isolation -e '.[dev]'   (compiles native/: a few minutes the first time)"
	@$(BIN)/python -m pip install -q --no-build-isolation -e '.[dev]' >$(BUILD_LOG) 2>&1 || { \
		grep -m1 -E 'FATAL_ERROR|mobman-native:|error:' $(BUILD_LOG) | sed 's/^/make setup: /' >&2; \
		echo "make setup: the native build failed; the whole log is $(BUILD_LOG)" >&2; exit 1; }
	@touch $@

test: setup
	$(BIN)/pytest -q

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy hil controller plant_emulator

# The safety code (tools/safety_targets.py TARGETS): 100 % branch coverage by its targeted tests, else exit 1.
coverage: setup
	nice -n 10 $(BIN)/python tools/safety_quality.py coverage

# Mutation testing of every safety module against its targeted tests (mutmut 2): writes docs/mutation.md;
# fails below 95 % of the non-equivalent mutants killed. About an hour on a shared 2-core machine.
mutate: setup
	nice -n 10 $(BIN)/python tools/safety_quality.py mutate

# Only the lines of the safety modules changed against the merge base with BASE (default: main, or the
# previous commit on main); report in build/safety_quality/mutation.md. The CI lane.
mutate-changed: setup
	nice -n 10 $(BIN)/python tools/safety_quality.py mutate --changed $(BASE)

# The tests marked `socketcan`, inside the guest. Fails if none ran (pytest exit 5) or any was skipped.
socketcan-guest: setup
	@test -n "$(VCAN_GUEST)" || { echo "vcan-guest not found: set VCAN_GUEST=/path/to/vcan-guest" >&2; exit 1; }
	@command -v candump >/dev/null || { apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends can-utils; }
	@ls $(VCAN_HOME)/kroot/boot/vmlinuz-* $(VCAN_HOME)/cache/initrd-*.cpio.gz >/dev/null 2>&1 || \
		$(VCAN_GUEST) --setup
	$(VCAN_GUEST) --timeout $(GUEST_TIMEOUT) -- $(GUEST_PYTEST)

# The main job: the paper's seven cases, plant and controller as two processes in lockstep over
# udp_multicast on loopback (no vcan, no router): table.md, summary.json and the figures in results/paper.
demo: setup
	$(BIN)/hil bench paper --out results/paper

# Every benchmark (benchmarks/run_all.py): JSON and results/bench/summary.md. Run on a quiet machine.
bench: setup
	$(BIN)/python benchmarks/run_all.py --out results/bench

# The loop latency on vcan0 inside the emulated guest (15-25x slower than the host: labelled "emulated").
bench-guest: setup
	@mkdir -p results/bench
	$(VCAN_GUEST) --timeout $(GUEST_TIMEOUT) --rwdir $(CURDIR)/results/bench -- env PYTHONDONTWRITEBYTECODE=1 \
		MPLCONFIGDIR=/tmp/mpl $(BIN)/python benchmarks/hil_loop.py --only latency --bus socketcan:vcan0 \
		--label emulated --realtime-s 10 --no-telemetry --engines compiled,python \
		--out $(CURDIR)/results/bench/hil_loop-vcan-emulated.json

clean:
	rm -rf $(VENV) build .pytest_cache .hypothesis .mypy_cache .ruff_cache .mutmut-cache .coverage
