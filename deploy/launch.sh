#!/usr/bin/env bash
# Starts a training run: replay service, learner, actors and evaluator.
#   deploy/launch.sh                        # default preset (reach: DDPG + HER, about a minute)
#   deploy/launch.sh --preset push
#   deploy/launch.sh --preset bitflip15 --set env.bits=30 --set run.total_env_steps=300000
# A run over several machines (README, "Running on several machines"):
#   deploy/launch.sh --preset reach --listen quic/HEAD:7447 --local-actors 0   # the head
#   HINDSIGHT_TOKEN=T deploy/launch.sh join --head quic/HEAD:7447 --cert-sha256 F \
#       --first-actor 0 --actors 2                                          # each actor host
# Ctrl-C stops every process; the run folder (runs/NAME-DATE-TIME) keeps
# config.toml, metrics.jsonl, summary.json and logs/.
# HINDSIGHT_FEATURES=ndarray builds burn's ndarray backend in too
# (learner.backend = "ndarray").
set -euo pipefail
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
args=("$@")
# The link to other hosts (zenoh, about 300 more crates) is built only for
# a run that spans hosts: a head (--listen) or an actor host (join).
link=(--exclude hindsight-link)
for a in "${args[@]}"; do
    case "$a" in --listen | --listen=* | join) link=() ;; esac
done
cargo build --release --workspace "${link[@]}" --bins --quiet ${HINDSIGHT_FEATURES:+--features "$HINDSIGHT_FEATURES"}
[ ${#args[@]} -gt 0 ] || args=(--preset reach)
if [ "${args[0]}" = join ]; then
    exec target/release/hindsight "${args[@]}"
fi
exec target/release/hindsight launch "${args[@]}"
