# volstream: `make run` builds everything and serves the bundled samples;
# `make test` runs every check CI runs. Both install what they need.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
OUT ?= out
ADDR ?= 127.0.0.1:8080
VOLSTREAM := target/release/volstream
WASM := target/wasm32-unknown-unknown/release/volstream_wasm.wasm
WASM_FIXTURE := target/wasm-fixture
FUZZ_SECONDS ?= 20
APT_GET := $(shell command -v apt-get 2>/dev/null)
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: run test setup setup-rust setup-web setup-python build wasm web lint rust-test python-venv python-test wasm-test web-test e2e e2e-mock web-bench \
        crosscheck-venv crosscheck fuzz loadtest bench demo-files clean

## Set-up -------------------------------------------------------------------

setup: setup-rust setup-web setup-python

setup-rust:
	@command -v rustup >/dev/null || { echo "rustup is required (https://rustup.rs)"; exit 1; }
	rustup component add rustfmt clippy >/dev/null
	rustup target add wasm32-unknown-unknown >/dev/null
	@# libzstd is compiled for wasm32 too (the WASM decoder), which needs clang.
	@command -v clang >/dev/null || { [ -n "$(APT_GET)" ] && echo "installing Debian clang for the WASM build" && \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq clang >/dev/null; }

# Node.js and npm packages for the web client; Debian's Chromium for the
# browser tests (never a browser downloaded by a test tool).
setup-web:
	@command -v npm >/dev/null || { [ -n "$(APT_GET)" ] && $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq nodejs npm; }
	@if [ ! -x /usr/bin/chromium ] && [ -n "$(APT_GET)" ]; then \
	  echo "installing Debian chromium for the browser tests"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq chromium >/dev/null; fi
	cd web && if [ ! -d node_modules ] || [ package-lock.json -nt node_modules/.package-lock.json ]; then npm ci --no-audit --no-fund; fi

# Python for the cross-check (tests/crosscheck): a python3 >= 3.12 where
# there is one (find-python.sh); Debian's python3 needs python3-venv for
# `python3 -m venv` (ensurepip), installed from Debian like chromium.
CROSSCHECK_VENV := target/crosscheck-venv
CROSSCHECK_REQ := tests/crosscheck/requirements.txt
CROSSCHECK_PY = $(shell sh tests/crosscheck/find-python.sh)

setup-python:
	@[ -n "$(CROSSCHECK_PY)" ] || { [ -n "$(APT_GET)" ] && $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq python3 >/dev/null; }
	@if ! $(or $(CROSSCHECK_PY),python3) -c 'import ensurepip, venv' >/dev/null 2>&1 && [ -n "$(APT_GET)" ]; then \
	  echo "installing Debian python3-venv for the cross-check"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq python3-venv >/dev/null; fi

## Build and run ------------------------------------------------------------

build: setup
	$(CARGO) build --release --workspace
	$(MAKE) --no-print-directory wasm web

wasm:
	CARGO_PROFILE_RELEASE_DEBUG=0 CARGO_PROFILE_RELEASE_STRIP=symbols \
	  $(CARGO) build -p volstream-wasm --target wasm32-unknown-unknown --release

web: wasm
	cd web && npm run build

run: build
	@mkdir -p $(OUT)
	@echo "open the URL below in a browser; Ctrl-C stops the server"
	$(VOLSTREAM) serve data/samples --cache $(OUT)/cache --addr $(ADDR)

# The issue-01 demo: VOL V1 and V2 files, their info and three cross-sections.
demo-files:
	$(CARGO) build --release -p volstream-cli
	@mkdir -p $(OUT)
	$(VOLSTREAM) convert data/samples/ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz $(OUT)/sample.vols
	$(VOLSTREAM) convert data/samples/ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz $(OUT)/sample-c32.vols --chunk 32
	$(VOLSTREAM) info $(OUT)/sample.vols
	$(VOLSTREAM) info $(OUT)/sample-c32.vols --json
	$(VOLSTREAM) slice $(OUT)/sample-c32.vols --axis x --index 128 -o $(OUT)/slice-x.png
	$(VOLSTREAM) slice $(OUT)/sample-c32.vols --axis y --index 128 -o $(OUT)/slice-y.png
	$(VOLSTREAM) slice $(OUT)/sample-c32.vols --axis z --index 66 -o $(OUT)/slice-z.png

## Tests --------------------------------------------------------------------

test: setup lint rust-test python-test wasm-test web-test e2e
	@echo "make test: all checks passed"

lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) clippy -p volstream-wasm --target wasm32-unknown-unknown -- -D warnings
	cd web && npm run lint

# rust-test needs the cross-check's Python: crates/cli/tests/formats.rs
# skips `crosscheck_against_reference_libraries` without it.
rust-test: crosscheck-venv
	$(CARGO) test --workspace

# target/crosscheck-venv with nibabel, pydicom, pynrrd, tifffile (pinned).
crosscheck-venv: $(CROSSCHECK_VENV)/.installed

# A virtual environment $(1) with the pinned packages of $(2); its stamp
# keeps it quick when already there and current.
define make_venv
	@$(MAKE) --no-print-directory setup-python
	@if [ ! -x $(1)/bin/python ] || ! $(1)/bin/python -c 'import sys' 2>/dev/null; then \
	  rm -rf $(1); $(or $(CROSSCHECK_PY),python3) -m venv $(1); fi
	$(1)/bin/python -m pip install -q --disable-pip-version-check -r $(2)
	@touch $(1)/.installed
endef

$(CROSSCHECK_VENV)/.installed: $(CROSSCHECK_REQ)
	$(call make_venv,$(CROSSCHECK_VENV),$(CROSSCHECK_REQ))

# nibabel, pydicom, pynrrd and tifffile against `volstream convert`, on
# ../shared/data and generated inputs of every format.
crosscheck: crosscheck-venv
	$(CARGO) build --release -p volstream-cli
	$(CROSSCHECK_VENV)/bin/python tests/crosscheck/crosscheck.py $(VOLSTREAM) target/crosscheck-work

# The Python package (crates/python): its wheel built by maturin, installed
# into target/python-venv with numpy and pytest (pinned), and its tests.
PYTHON_VENV := target/python-venv
PYTHON_REQ := crates/python/requirements-test.txt

python-venv: $(PYTHON_VENV)/.installed

$(PYTHON_VENV)/.installed: $(PYTHON_REQ)
	$(call make_venv,$(PYTHON_VENV),$(PYTHON_REQ))

python-test: python-venv
	$(CARGO) build --release -p volstream-cli
	rm -rf target/wheels
	$(PYTHON_VENV)/bin/maturin build --release -q -m crates/python/Cargo.toml -i $(PYTHON_VENV)/bin/python -o target/wheels
	$(PYTHON_VENV)/bin/python -m pip install -q --disable-pip-version-check --force-reinstall --no-deps target/wheels/volstream-*.whl
	VOLSTREAM_BIN=$(VOLSTREAM) $(PYTHON_VENV)/bin/python -m pytest -q -p no:cacheprovider crates/python/tests

wasm-test: wasm
	$(CARGO) run -q -p volstream-store --example wasm_fixture -- $(WASM_FIXTURE)
	node --test crates/wasm/js/

web-test:
	cd web && npm test

# Headless Debian Chromium (SwiftShader WebGL2) against a real `volstream serve`.
e2e: wasm
	$(CARGO) build --release -p volstream-cli
	cd web && npm run build && VOLSTREAM_BIN=../$(VOLSTREAM) npm run e2e

# The mock-server suite (fast cancellation checks by connection close).
e2e-mock:
	cd web && npm run build && npm run e2e:mock

# Time to first render and to a lossless ROI at 1, 10, 30 Mbit/s; frame times per mode.
web-bench: wasm
	$(CARGO) build --release -p volstream-cli
	cd web && npm run build && VOLSTREAM_BIN=../$(VOLSTREAM) npm run bench:web

## Fuzzing (cargo-fuzz on nightly) -----------------------------------------

fuzz:
	@command -v cargo-fuzz >/dev/null || $(CARGO) install cargo-fuzz --locked
	rustup toolchain list | grep -q nightly || rustup toolchain install nightly --profile minimal
	cd fuzz && for t in $$($(CARGO) +nightly fuzz list); do \
	  mkdir -p corpus/$$t; \
	  $(CARGO) +nightly fuzz run $$t corpus/$$t ../tests/bad-input $$(test -d seeds/$$t && echo seeds/$$t) -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048 || exit 1; \
	done

## Measurements --------------------------------------------------------------

# Peers side by side (bench/run.sh sets up its own Python and npm packages);
# BENCH_QUICK=1 for a short run into bench/out/.
bench:
	bash bench/run.sh

loadtest:
	$(CARGO) build --release -p volstream-cli
	@command -v wrk >/dev/null || { $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq wrk; }
	python3 bench/loadtest.py $(VOLSTREAM)

clean:
	rm -rf $(OUT) $(WASM_FIXTURE)
