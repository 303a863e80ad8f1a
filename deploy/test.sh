#!/usr/bin/env bash
# Builds everything once (release) and runs the whole test suite: unit tests
# beside the code, process-level tests in tests/ that start the real binaries.
set -euo pipefail
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
# With the optional ndarray backend, so that its code and test build too.
cargo build --release --workspace --all-targets --features ndarray
cargo test --release --workspace --features ndarray
