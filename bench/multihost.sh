#!/usr/bin/env bash
# Each run twice, back to back: with its actors on this host, then with
# every actor on a second host (a network namespace with its own /dev/shm,
# deploy/netns.sh) that reaches the head only over the zenoh link. Needs
# root. The run folders land in OUT (default runs/multihost-bench);
# docs/BENCHMARKS.md, "Several hosts", has the table.
#   bench/multihost.sh [OUT]
#   PAIRS="reach bitflip15" bench/multihost.sh OUT   # some of the pairs only
#   TCP=1 bench/multihost.sh OUT                      # remote over plain TCP too
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/multihost-bench}
bin=target/release
token=$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')
name=hsb$$
export RAYON_NUM_THREADS=1
deploy/netns.sh up "$name"
trap 'deploy/netns.sh down "$name"' EXIT
mkdir -p "$out"

# remote LABEL PRESET ACTORS quic|tcp [--set …]: every actor on the other
# host, the link over QUIC (TLS 1.3; the head's fingerprint passed on as
# the head prints it) or plain TCP.
remote() {
    local label=$1 preset=$2 actors=$3 kind=$4
    shift 4
    local ep=$kind/10.201.0.1:7447 said="$out/$label-$kind.head.txt" sec=(--plain-tcp)
    local plain=(--plain-tcp)
    [ "$kind" = quic ] && plain=()
    echo "== $label: every actor on the other host, over $kind"
    deploy/netns.sh head "$name" "$bin/hindsight" launch --preset "$preset" \
        --run-dir "$out/$label-remote-$kind" --quiet --listen "$ep" "${plain[@]}" \
        --local-actors 0 --token "$token" "$@" > "$said" &
    local head=$!
    if [ "$kind" = quic ]; then
        local fp=
        for _ in $(seq 300); do
            fp=$(grep -o -- '--cert-sha256 [0-9a-f]*' "$said" | cut -d' ' -f2 || true)
            [ -n "$fp" ] && break
            sleep 0.1
        done
        sec=(--cert-sha256 "$fp")
    fi
    deploy/netns.sh host "$name" "$bin/hindsight" join --head "$ep" "${sec[@]}" \
        --token "$token" --first-actor 0 --actors "$actors" --run-dir "$out/$label-host-$kind" --quiet
    wait "$head"
}

# pair LABEL PRESET ACTORS [--set …]: on one host, then remote over QUIC
# (and over plain TCP with TCP=1, for what encryption costs).
pair() {
    local label=$1 preset=$2 actors=$3
    shift 3
    case " ${PAIRS:-$label} " in *" $label "*) ;; *) return 0 ;; esac
    echo "== $label: actors on the head's host"
    "$bin/hindsight" launch --preset "$preset" --run-dir "$out/$label-local" --quiet "$@"
    remote "$label" "$preset" "$actors" quic "$@"
    if [ -n "${TCP:-}" ]; then remote "$label" "$preset" "$actors" tcp "$@"; fi
}

pair reach reach 1
pair bitflip15 bitflip15 2
# The rate limiter out of the way: episodes go as fast as the actors and
# the transport let them.
pair bitflip15-open bitflip15 2 --set replay.samples_per_insert=0.01 --set run.total_env_steps=300000
# The same with inboxes of 64 episodes: a window of 32 unacknowledged per actor.
pair bitflip15-open-inbox64 bitflip15 2 --set replay.samples_per_insert=0.01 --set run.total_env_steps=300000 --set replay.inbox_episodes=64

for r in "$out"/*-local "$out"/*-remote-*; do
    [ -f "$r/summary.json" ] || continue
    echo "$r: $(tail -n 1 "$r/metrics.jsonl")"
    echo "$r: $(tr -d '\n ' < "$r/summary.json")"
done
