# volstream: `make run` builds everything and runs the demo on the bundled
# sample; `make test` runs every check CI runs. Both install what they need.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
SAMPLE ?= data/samples/ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz
OUT ?= out
VOLSTREAM := target/release/volstream
FUZZ_SECONDS ?= 20

.PHONY: run test setup setup-rust build lint rust-test fuzz clean

## Set-up -------------------------------------------------------------------

setup: setup-rust

setup-rust:
	@command -v rustup >/dev/null || { echo "rustup is required (https://rustup.rs)"; exit 1; }
	rustup component add rustfmt clippy >/dev/null
	rustup target add wasm32-unknown-unknown >/dev/null

## Build and run ------------------------------------------------------------

build: setup
	$(CARGO) build --release --workspace

run: build
	@mkdir -p $(OUT)
	$(VOLSTREAM) convert $(SAMPLE) $(OUT)/sample.vols
	$(VOLSTREAM) convert $(SAMPLE) $(OUT)/sample-c32.vols --chunk 32
	$(VOLSTREAM) info $(OUT)/sample.vols
	$(VOLSTREAM) info $(OUT)/sample-c32.vols --json
	$(VOLSTREAM) slice $(OUT)/sample-c32.vols --axis x --index 128 -o $(OUT)/slice-x.png
	$(VOLSTREAM) slice $(OUT)/sample-c32.vols --axis y --index 128 -o $(OUT)/slice-y.png
	$(VOLSTREAM) slice $(OUT)/sample-c32.vols --axis z --index 66 -o $(OUT)/slice-z.png
	@echo "wrote $(OUT)/sample.vols (V1), $(OUT)/sample-c32.vols (V2) and $(OUT)/slice-{x,y,z}.png"

## Tests --------------------------------------------------------------------

test: setup lint rust-test
	@echo "make test: all checks passed"

lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings

rust-test:
	$(CARGO) test --workspace

## Fuzzing (cargo-fuzz on nightly) -----------------------------------------

fuzz:
	@command -v cargo-fuzz >/dev/null || $(CARGO) install cargo-fuzz --locked
	rustup toolchain list | grep -q nightly || rustup toolchain install nightly --profile minimal
	cd fuzz && for t in $$($(CARGO) +nightly fuzz list); do \
	  mkdir -p corpus/$$t; \
	  $(CARGO) +nightly fuzz run $$t corpus/$$t ../tests/bad-input -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048 || exit 1; \
	done

clean:
	rm -rf $(OUT)
