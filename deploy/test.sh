#!/usr/bin/env bash
# Builds everything once (release) and runs the whole test suite: unit tests
# beside the code, process-level tests in tests/ that start the real binaries.
set -euo pipefail
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
# The tests' Python side (TensorBoard's own reader of our event files), in a
# virtual environment of its own made from the package registry.
venv=target/test-venv
if ! "$venv/bin/python" -c "import tensorboard" 2>/dev/null; then
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r tests/python/requirements.txt
fi
export HINDSIGHT_TEST_PYTHON="$PWD/$venv/bin/python"
# With the optional ndarray backend, so that its code and test build too.
cargo build --release --workspace --all-targets --features ndarray
cargo test --release --workspace --features ndarray
