#!/usr/bin/env bash
# Makes the README's results: each row is one `hindsight sweep` into
# runs/results/NAME (resumable: rerun the same line and finished runs are
# skipped), then its raw data (each seed's config.toml, metrics.jsonl,
# summary.json and launches.jsonl, and the aggregate) is copied to
# docs/results/NAME with the command that made it (also when the sweep was
# interrupted: then only the runs it finished, and rerunning the same line
# goes on from there). Each finished arm run's final checkpoint is also
# scored on 1,000 fresh test episodes (evaluate.json), and so is each
# policy it kept on the way.
#   deploy/results.sh reach             # one row
#   deploy/results.sh reach bitflip15   # several, one after another
#   deploy/results.sh --reaggregate     # every committed row's aggregate/
#                                       # rewritten from its raw data with
#                                       # the tools as they are now
# With HINDSIGHT_BIN_DIR set, the binaries there run the sweep and nothing is
# built: a copy of target/release keeps a sweep of hours safe from rebuilds.
# The fetch_* rows also need HINDSIGHT_PYTHON (see below).
set -euo pipefail
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
hs=target/release/hindsight
bin=()
if [ -n "${HINDSIGHT_BIN_DIR:-}" ]; then
    bin=(--bin-dir "$HINDSIGHT_BIN_DIR")
    run_hs="$HINDSIGHT_BIN_DIR/hindsight"
else
    cargo build --release --workspace --bins --quiet
    run_hs=$hs
fi

# name -> sweep arguments
declare -A ROWS=(
    [reach]="--preset reach --seeds 1,2,3,4,5"
    [push]="--preset push --seeds 1,2 --axis replay.strategy=future,none"
    [push-1m]="--preset push --seeds 2,1,3,4,5 --set run.total_env_steps=1000000"
    [slide]="--preset slide --seeds 1,2,3"
    # Slide's first 400,000 steps, a policy kept every 50,000, with an inbox
    # that holds new episodes back from replay for a few cycles, not ten.
    [slide-inbox-2]="--preset slide --seeds 1 --set run.total_env_steps=400000 --set learner.keep_policy_every=50000 --set replay.inbox_episodes=2"
    [pick_and_place]="--preset pick_and_place --seeds 1,2,3"
    # The preset past its budget: 3,000,000 env steps, where one worker
    # without held starts learns to lift (seed 3: see NOTES).
    [pick_and_place-3m]="--preset pick_and_place --seeds 3,1 --set run.total_env_steps=3000000"
    # Both seeds of the row above, one million env steps further (see NOTES).
    [pick_and_place-4m]="--preset pick_and_place --seeds 3,1,2 --set run.total_env_steps=4000000"
    # The HER paper's aid: half the training episodes start with the cube held.
    [pick_and_place-grasped]="--preset pick_and_place --seeds 1,2 --set env.grasped_start=0.5"
    [bitflip15]="--preset bitflip15 --seeds 1,2,3,4,5 --axis replay.strategy=future,none"
    [bitflip30]="--preset bitflip15 --seeds 1,2,3 --set env.bits=30 --set run.total_env_steps=300000 --set run.epoch_env_steps=15000"
    [bitflip50]="--preset bitflip15 --seeds 1,2,3 --set env.bits=50 --set run.total_env_steps=1500000 --set run.epoch_env_steps=50000"
    [bitflip50-4m]="--preset bitflip15 --seeds 1,2,3,4,5 --set env.bits=50 --set run.total_env_steps=4000000 --set run.epoch_env_steps=100000"
    # The algorithms side by side at the reference's schedule (one worker,
    # 0.4 updates per env step): TD3 and SAC beside DDPG, 3 seeds each.
    [push-algos]="--preset push --seeds 1,2,3 --set run.total_env_steps=1000000 --axis learner.algo=td3,sac,ddpg"
    [pick_and_place-algos]="--preset pick_and_place --seeds 1,2,3 --set run.total_env_steps=2000000 --axis learner.algo=td3,sac,ddpg"
    # Candidates for a fast Push preset (issue: wall clock): SAC with two
    # hidden layers, at the reference's 0.4 updates per env step and at 0.2.
    [push-fast-sac]="--preset push --seeds 1,2,3 --set learner.algo=sac --set learner.hidden=[256,256] --set run.total_env_steps=300000 --axis replay.samples_per_insert=102.4,51.2"
    # The same on PickAndPlace (unaided), at 0.2 updates per env step.
    [pick_and_place-fast-sac]="--preset pick_and_place --seeds 1,2,3 --set learner.algo=sac --set learner.hidden=[256,256] --set replay.samples_per_insert=51.2 --set run.total_env_steps=1500000"
    # Gymnasium-Robotics' MuJoCo Fetch tasks themselves, our presets' schedules
    # (beside the reference in docs/results/fetch-her-baselines): their actors step the env in HINDSIGHT_PYTHON.
    [fetch_reach]="--preset fetch_reach --seeds 1,2,3"
    [fetch_push]="--preset fetch_push --seeds 1,2,3"
    [fetch_slide]="--preset fetch_slide --seeds 1,2"
    [fetch_pick_and_place]="--preset fetch_pick_and_place --seeds 1,2"
)
# The interpreter of the fetch_* rows: one with gymnasium-robotics, mujoco
# and this repository's package (pip install ./python), such as the test
# venv deploy/test.sh makes.
python=${HINDSIGHT_PYTHON:-python3}
for name in fetch_reach fetch_push fetch_slide fetch_pick_and_place; do
    ROWS[$name]+=" --set env.python=$python"
done
# What a row's COMMAND must say beside its command: runs that came into its
# folder another way.
declare -A NOTES=(
    [reach]="seeds 1, 2 and 3 ran on 2026-12-14 on a 2-core Intel Xeon (family 6, model 167) as this command with --seeds 1,2,3, and were put in runs/results/reach/base/seed-N for the sweep to skip; seeds 4 and 5 ran on 2026-12-23 on a 2-core AMD EPYC (family 25, model 1)"
    [bitflip15]="seeds 1, 2 and 3 ran on 2026-12-14 on a 2-core Intel Xeon (family 6, model 167) as this command with --seeds 1,2,3, and were put in runs/results/bitflip15/CONFIGURATION/seed-N for the sweep to skip; seeds 4 and 5 ran on 2026-12-23 on a 2-core AMD EPYC (family 25, model 1)"
    [push-1m]="seeds 2 and 1 ran on 2026-12-16 on a 2-core AMD EPYC (family 25, model 1) as this command with --seeds 2,1, and were put in runs/results/push-1m/base/seed-N for the sweep to skip; seeds 3, 4 and 5 ran on 2026-12-23 on the same kind of machine (seeds 4 and 5 beside builds and tests at low priority for part of their runs, so their wall clocks are upper bounds)"
    [slide]="seeds 1 and 2 ran on 2026-12-18 on a 2-core AMD EPYC (family 25, model 1) as this command with --seeds 1,2, and were put in runs/results/slide/base/seed-N for the sweep to skip; seed 3 ran on 2026-12-23 on the same kind of machine"
    [bitflip50-4m]="seeds 1, 2 and 3 ran on 2026-12-16 on a 2-core AMD EPYC (family 25, model 1) as this command with --seeds 1,2,3, and were put in runs/results/bitflip50-4m/base/seed-N for the sweep to skip; seeds 4 and 5 ran on 2026-12-23 on the same kind of machine"
    [pick_and_place-3m]="seed 3 is seed 3 of deploy/results.sh pick_and_place resumed with \`hindsight launch --resume RUN --set run.total_env_steps=N\` to 2,000,000 (docs/results/pick_and_place-2m-seed-3) and then 3,000,000 env steps, and put in runs/results/pick_and_place-3m/base/seed-3 for the sweep to skip; its launches.jsonl records the three sittings"
    [push-algos]="seed 1 of each algorithm ran on 2026-12-25 on a 2-core AMD EPYC (family 26, model 2), alone on the machine, over three sittings (the finished runs copied back into runs/results/push-algos for the sweep to skip); the sweep was then stopped, and a rerun of this line goes on with the runs not yet finished"
    [push-fast-sac]="ran on 2026-12-25 on a 2-core AMD EPYC (family 26, model 2), one run at a time, alone on the machine"
    [pick_and_place-fast-sac]="seed 1 ran on 2026-12-25 on a 2-core AMD EPYC (family 26, model 2), alone on the machine; the sweep was then stopped, and a rerun of this line goes on with the seeds not yet finished"
    [pick_and_place-4m]="seeds 3 and 1 are copies of the runs of deploy/results.sh pick_and_place-3m resumed with \`hindsight launch --resume RUN --set run.total_env_steps=4000000\` and put in runs/results/pick_and_place-4m/base/seed-N for the sweep to skip; each run's launches.jsonl records its sittings; seed 2 ran from scratch as this command from 2026-12-24 on a 2-core AMD EPYC (family 25, model 1), over sittings (resumed by the sweep; its launches.jsonl records them)"
)

# A finished run's final checkpoint, scored on fresh test episodes
# after the run (`hindsight evaluate`), kept beside its summary; so is each
# policy it kept on the way (`learner.keep_policy_every`):
# checkpoints/policy-N-steps.safetensors -> evaluate-at-N-steps.json.
evaluate() { # run folder
    local run=$1 kept steps
    if [ ! -f "$run/checkpoints/policy-final.safetensors" ]; then
        return 0
    fi
    score "$run" "$run/checkpoints/policy-final.safetensors" "$run/evaluate.json"
    for kept in "$run"/checkpoints/policy-*-steps.safetensors; do
        [ -f "$kept" ] || continue
        steps=${kept##*/policy-}
        steps=${steps%-steps.safetensors}
        score "$run" "$kept" "$run/evaluate-at-$steps-steps.json"
    done
}
score() { # run folder, checkpoint, output (kept when it exists)
    [ -f "$3" ] && return 0
    "$run_hs" evaluate --run-dir "$1" --checkpoint "$2" --episodes "$EVALUATE_EPISODES" > "$3.part" &&
        mv "$3.part" "$3"
}
EVALUATE_EPISODES=1000

# Scores every finished run of a sweep folder, then rewrites its aggregate
# so the table holds each seed's final policy on fresh episodes.
evaluate_all() { # sweep folder, sweep arguments...
    local src=$1 s
    shift
    for s in "$src"/*/*/summary.json; do
        if grep -q '"outcome": "finished"' "$s" 2>/dev/null; then
            evaluate "$(dirname "$s")"
        fi
    done
    # shellcheck disable=SC2068
    "$run_hs" $@ --aggregate-only > /dev/null
    animate_first "$src"
}

# A finished arm run's final policy on three fresh test episodes as a GIF
# (`hindsight animate`), the first seed's, kept beside the aggregate.
animate_first() { # sweep folder
    local src=$1 s run
    [ -f "$src/episodes.gif" ] && return 0
    for s in "$src"/*/*/summary.json; do
        run=$(dirname "$s")
        if grep -q '"outcome": "finished"' "$s" 2>/dev/null &&
            [ -f "$run/checkpoints/policy-final.safetensors" ] &&
            ! grep -q '^kind = "\(bitflip\|gymnasium\)"' "$run/config.toml"; then
            "$run_hs" animate --run-dir "$run" --episodes 3 --out "$src/episodes.gif.part" > /dev/null &&
                mv "$src/episodes.gif.part" "$src/episodes.gif"
            echo "${run#"$src"/}" > "$src/episodes.gif.run"
            return 0
        fi
    done
}

# A committed row's aggregate from its raw data: the COMMAND's first line
# run with --aggregate-only on the row's folder (rows whose first line is
# not a sweep, such as diagnostics, are left as they are); and every
# `hindsight compare` line of a COMMAND run again, in order, so each
# figure and table is the last its COMMAND made.
reaggregate() { # name
    local dst=docs/results/$1 line
    [ -f "$dst/COMMAND" ] || return 0
    line=$(head -1 "$dst/COMMAND")
    case "$line" in
        "$hs sweep "* | "$hs bits-figure "*)
            line=${line#"$hs" }
            line=$(echo "$line" | sed -E "s#--dir [^ ]+#--dir $dst#; s# --quiet##")
            echo "== $1: hindsight $line --aggregate-only"
            # shellcheck disable=SC2086
            "$run_hs" $line --aggregate-only --quiet > /dev/null
            ;;
    esac
    { grep "^$hs compare " "$dst/COMMAND" || true; } | while read -r line; do
        echo "== $1: hindsight ${line#"$hs" }" | cut -c1-160
        # Our own committed command lines, with their quoted labels.
        eval "\"\$run_hs\" ${line#"$hs" }" > /dev/null
    done
}

if [ "${1:-}" = --reaggregate ]; then
    shift
    names=("$@")
    if [ ${#names[@]} -eq 0 ]; then
        for d in docs/results/*/; do names+=("$(basename "$d")"); done
    fi
    for name in "${names[@]}"; do reaggregate "$name"; done
    exit 0
fi

publish() { # name command...
    local name=$1 src=runs/results/$1 dst=docs/results/$1 gif_of
    shift
    # Which run the GIF shows: as animate_first noted it, else as the
    # published COMMAND said (a runs/ folder restored from docs/results).
    gif_of=$(cat "$src/episodes.gif.run" 2>/dev/null ||
        sed -n 's/^and for the animation, the final policy of \(.*\): .*/\1/p' "$dst/COMMAND" 2>/dev/null || true)
    rm -rf "$dst"
    mkdir -p "$dst"
    # Finished runs only: an interrupted one's files stay in runs/ until
    # a rerun of the row finishes it.
    # (A sweep keeps what a failed attempt left in seed-N.failed-K: not a result.)
    (cd "$src" && find . -path '*.failed-*' -prune -o \( -name config.toml -o -name metrics.jsonl -o -name summary.json -o -name launches.jsonl -o -name 'evaluate*.json' -o -path ./episodes.gif -o -path './aggregate/*' -type f \) -print) |
        while read -r f; do
            run=$(dirname "$f")
            if [ "${f#./aggregate/}" = "$f" ] && [ "$f" != ./episodes.gif ] && ! grep -q '"outcome": "finished"' "$src/$run/summary.json" 2>/dev/null; then
                continue
            fi
            mkdir -p "$dst/$(dirname "$f")"
            cp "$src/$f" "$dst/$f"
        done
    echo "$*" > "$dst/COMMAND"
    if [ -n "${NOTES[$name]:-}" ]; then
        echo "${NOTES[$name]}" >> "$dst/COMMAND"
    fi
    if [ -n "$(find "$dst" -name evaluate.json)" ]; then
        echo "then, for each finished run RUN: $hs evaluate --run-dir RUN --episodes $EVALUATE_EPISODES > RUN/evaluate.json" >> "$dst/COMMAND"
        if [ -n "$(find "$dst" -name 'evaluate-at-*-steps.json')" ]; then
            echo "and for each policy it kept, RUN/checkpoints/policy-N-steps.safetensors: $hs evaluate --run-dir RUN --checkpoint RUN/checkpoints/policy-N-steps.safetensors --episodes $EVALUATE_EPISODES > RUN/evaluate-at-N-steps.json" >> "$dst/COMMAND"
        fi
    fi
    if [ -f "$dst/episodes.gif" ]; then
        echo "and for the animation, the final policy of $gif_of: $hs animate --run-dir RUN --episodes 3 --out episodes.gif" >> "$dst/COMMAND"
    fi
    echo "published $dst"
}

for name in "$@"; do
    if [ "$name" = bits-figure ]; then
        cmd="$hs bits-figure --seeds 1,2 --steps-per-bit 10000 --dir runs/results/bits-figure --quiet"
    elif [ -n "${ROWS[$name]:-}" ]; then
        cmd="$hs sweep ${ROWS[$name]} --dir runs/results/$name --quiet"
    else
        echo "unknown result $name (known: ${!ROWS[*]} bits-figure)" >&2
        exit 2
    fi
    echo "== $name: $cmd"
    status=0
    # Published as the command above; run from wherever the binaries are.
    # shellcheck disable=SC2086
    "$run_hs" ${cmd#"$hs" } "${bin[@]}" || status=$?
    if [ "$name" != bits-figure ]; then
        # shellcheck disable=SC2086
        evaluate_all "runs/results/$name" sweep ${ROWS[$name]} --dir "runs/results/$name" --quiet
    fi
    # An interrupted sweep still publishes the runs it finished.
    publish "$name" "$cmd"
    [ "$status" -eq 0 ] || exit "$status"
done
