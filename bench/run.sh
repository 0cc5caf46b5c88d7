#!/usr/bin/env bash
# `make bench`: sets up what the benchmarks need, builds volstream, the WASM
# decoder and bench/rust (in-process timing), then runs bench/run.py.
#   BENCH_QUICK=1  one small volume, 3 runs, results in bench/out/
#   BENCH_RUNS=N   runs per number (default 5)
#   VOLSTREAM_SHARED_DATA=DIR  the shared volumes (default ../shared/data)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

# Python >= 3.12 (pyenv's if the system's is older: older Pythons get old imagecodecs wheels).
pick_python() {
  local c
  for c in "${BENCH_PYTHON:-}" python3.13 python3.12 \
           "$HOME"/.pyenv/versions/3.13*/bin/python3 "$HOME"/.pyenv/versions/3.12*/bin/python3 python3; do
    [ -n "$c" ] || continue
    command -v "$c" >/dev/null 2>&1 || [ -x "$c" ] || continue
    if "$c" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; then
      echo "$c"; return 0
    fi
  done
  return 1
}
VENV=bench/.venv
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)'; then
  PY=$(pick_python) || { echo "bench: Python >= 3.12 is required (pyenv install 3.12)"; exit 1; }
  rm -rf "$VENV"
  "$PY" -m venv "$VENV"
fi
if [ ! -f "$VENV/.installed" ] || [ bench/requirements.txt -nt "$VENV/.installed" ]; then
  "$VENV/bin/pip" install -q --upgrade pip
  "$VENV/bin/pip" install -q -r bench/requirements.txt
  touch "$VENV/.installed"
fi

# Node decoders (npm registry only; nothing downloaded at run time).
command -v node >/dev/null || { echo "bench: node is required (make setup-web installs it)"; exit 1; }
if [ ! -d bench/node_modules ] || [ bench/package-lock.json -nt bench/node_modules/.package-lock.json ]; then
  (cd bench && npm ci --no-audit --no-fund)
fi

# The web client's packages (its ParallelDecoder is timed with vitest).
if [ ! -d web/node_modules ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ]; then
  (cd web && npm ci --no-audit --no-fund)
fi

# The code under test, rebuilt from the working tree every time.
cargo build --release -p volstream-cli
# The wasm32 target and clang (libzstd is compiled for wasm32 too).
make --no-print-directory setup-rust
CARGO_PROFILE_RELEASE_DEBUG=0 CARGO_PROFILE_RELEASE_STRIP=symbols cargo build -p volstream-wasm --target wasm32-unknown-unknown --release
cargo build --release --manifest-path bench/rust/Cargo.toml --target-dir target/bench

exec "$VENV/bin/python" bench/run.py "$@"
