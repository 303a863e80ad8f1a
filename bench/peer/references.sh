#!/usr/bin/env bash
# The reference algorithm (her_fetch.py, OpenAI baselines' HER) on the real
# Fetch tasks, with the budget and schedule of our preset for each, seed
# after seed: the runs behind docs/results/fetch-her-baselines/. Resumable:
# each run keeps its whole state in runs/her-fetch/ENV-seed-S.pkl after every
# epoch, so rerunning the same line goes on where it stopped; a seed whose
# curve is already in docs/results/fetch-her-baselines/ is skipped. A
# finished run's curve is copied there (one JSON line per epoch), beside its
# final policy's score on 1,000 fresh test episodes (NAME-seed-S.evaluate.json). To run a
# seed again from scratch, remove its curve there and its two files
# (NAME-seed-S.pkl, NAME-seed-S.jsonl) in runs/her-fetch/.
#   bench/peer/references.sh slide                    # one task, its seeds
#   bench/peer/references.sh slide pick_and_place     # several, in turn
# Needs bash 4 or later and the scratch venv of bench/peer/README.md;
# THREADS (default 2) is torch's thread count: give it no more than the idle
# cores, and the same on every rerun (a checkpoint refuses another).
set -euo pipefail
cd "$(dirname "$0")/../.."
py=.venv-peer/bin/python
[ -x "$py" ] || { echo "no $py: make the scratch venv first (bench/peer/README.md)" >&2; exit 2; }

# name -> Fetch env, env-step budget, seeds, extra flags (our preset's schedule)
# push-1m: the Push budget of the real-Fetch table (push ran 400,000 before).
# pick_and_place-hindsight: the reference algorithm on our rapier
# PickAndPlace, through the Python package (pip install ./python): one cell
# of docs/results/pick_and_place-2x2.
NAMES="reach push push-1m slide pick_and_place pick_and_place-hindsight"
declare -A ENV=([reach]=FetchReach-v4 [push]=FetchPush-v4 [push-1m]=FetchPush-v4 [slide]=FetchSlide-v4
    [pick_and_place]=FetchPickAndPlace-v4 [pick_and_place-hindsight]=hindsight:hindsight/PickAndPlace-v0)
declare -A BUDGET=([reach]=10000 [push]=400000 [push-1m]=1000000 [slide]=1000000 [pick_and_place]=1000000
    [pick_and_place-hindsight]=1000000)
declare -A SEEDS=([reach]="1 2 3" [push]="1 2" [push-1m]="1 2 3" [slide]="1 2" [pick_and_place]="1 2"
    [pick_and_place-hindsight]="1 2")
# Reach's preset evaluates every 1,000 env steps: 10 cycles of 2 episodes.
# (Expanded unquoted below on purpose: "--cycles 10" is two words, "" none.)
declare -A EXTRA=([reach]="--cycles 10" [push]="" [push-1m]="" [slide]="" [pick_and_place]=""
    [pick_and_place-hindsight]="")

[ $# -gt 0 ] || { echo "usage: $0 NAME... (names: $NAMES)" >&2; exit 2; }
for name in "$@"; do
    [ -n "${ENV[$name]:-}" ] && [ -n "${BUDGET[$name]:-}" ] && [ -n "${SEEDS[$name]:-}" ] &&
        [ -n "${EXTRA[$name]+set}" ] || { echo "unknown name '$name' (names: $NAMES)" >&2; exit 2; }
done

dst=docs/results/fetch-her-baselines
work=runs/her-fetch
mkdir -p "$dst" "$work"
for name in "$@"; do
    for seed in ${SEEDS[$name]}; do
        curve="$name-seed-$seed.jsonl"
        if [ -f "$dst/$curve" ]; then
            echo "== $name seed $seed: $dst/$curve exists, skipped"
            continue
        fi
        cmd=("$py" bench/peer/her_fetch.py --env "${ENV[$name]}" --seed "$seed"
            --total-env-steps "${BUDGET[$name]}" ${EXTRA[$name]} --threads "${THREADS:-2}"
            --out "$work/$curve" --checkpoint "$work/$name-seed-$seed.pkl")
        echo "== $name seed $seed: ${cmd[*]}"
        "${cmd[@]}"
        # Its final policy on 1,000 fresh test episodes, split by goal
        # distance, as `hindsight evaluate` scores ours.
        "${cmd[@]}" --evaluate 1000 > "$work/$name-seed-$seed.evaluate.json.part"
        mv "$work/$name-seed-$seed.evaluate.json.part" "$dst/$name-seed-$seed.evaluate.json"
        cp "$work/$curve" "$dst/$curve"
        echo "THREADS=${THREADS:-2} bench/peer/references.sh $name   # its seed $seed ran: ${cmd[*]}; then the same with --evaluate 1000 > $dst/$name-seed-$seed.evaluate.json; then its curve was copied here" >> "$dst/COMMAND"
        echo "== $name seed $seed: finished, $dst/$curve"
    done
done
