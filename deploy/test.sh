#!/usr/bin/env bash
# Builds everything once (release) and runs the whole test suite: unit tests
# beside the code, process-level tests in tests/ that start the real binaries.
set -euo pipefail
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
# The tests' Python side (TensorBoard's own reader of our event files, the
# Gymnasium package in python/ with Gymnasium and Stable-Baselines3), in a
# virtual environment of its own made from the package registry. Where the
# registry cannot be reached those tests are skipped, each saying why; a
# registry that answers and a requirement that fails is a failure.
venv=target/test-venv
requirements=tests/python/requirements.txt
python_skipped=""
if ! command -v python3 >/dev/null; then
    python_skipped="no python3 on PATH"
elif ! cmp -s "$requirements" "$venv/.requirements"; then
    rm -rf "$venv"
    python3 -m venv "$venv"
    if "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$requirements"; then
        cp "$requirements" "$venv/.requirements"
    elif "$venv/bin/pip" download --quiet --disable-pip-version-check --no-deps -d "$(mktemp -d)" pip >/dev/null 2>&1; then
        echo "the package registry answers, yet $requirements did not install" >&2
        exit 1
    else
        python_skipped="the package registry could not be reached"
    fi
fi
if [ -n "$python_skipped" ]; then
    echo "SKIPPED: the Python tests ($python_skipped)" >&2
    export HINDSIGHT_TEST_PYTHON_SKIPPED="$python_skipped"
else
    export HINDSIGHT_TEST_PYTHON="$PWD/$venv/bin/python"
    # The package as a user installs it (builds its Rust extension).
    "$venv/bin/pip" install --quiet --disable-pip-version-check --force-reinstall --no-deps ./python
fi
# With the optional ndarray backend, so that its code and test build too.
cargo build --release --workspace --all-targets --features ndarray
cargo test --release --workspace --features ndarray
if [ -z "$python_skipped" ]; then
    # One thread each for torch and numpy, as for our processes.
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$venv/bin/python" -m pytest -q -rs python/tests
fi
