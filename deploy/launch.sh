#!/usr/bin/env bash
# Starts a training run: replay service, learner, actors and evaluator.
#   deploy/launch.sh                        # default preset (reach: DDPG + HER, about a minute)
#   deploy/launch.sh --preset push
#   deploy/launch.sh --preset bitflip15 --set env.bits=30 --set run.total_env_steps=300000
# Ctrl-C stops every process; the run folder (runs/NAME-DATE-TIME) keeps
# config.toml, metrics.jsonl, summary.json and logs/.
# HINDSIGHT_FEATURES=ndarray builds burn's ndarray backend in too
# (learner.backend = "ndarray").
set -euo pipefail
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
cargo build --release --workspace --bins --quiet ${HINDSIGHT_FEATURES:+--features "$HINDSIGHT_FEATURES"}
args=("$@")
[ ${#args[@]} -gt 0 ] || args=(--preset reach)
exec target/release/hindsight launch "${args[@]}"
