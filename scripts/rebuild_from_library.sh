#!/usr/bin/env bash
# Ship a new library for a task and rebuild what depends on it: the state sets, the replay rates (own
# starts, and other starts where the task ships them), the oracle's labels, the search teacher's model
# and its labels. Reports and studies come after, with scripts/reproduce_results.sh and the commands in
# docs/results/learning.md.
#
#   ./scripts/rebuild_from_library.sh figure_eight runs/f8g6/figure_eight_library.h5
#
# Hours of compute; each finished step leaves a stamp under runs/rebuild/<task>-<library sha256>/ and is
# skipped when rerun, and the labelling steps resume mid-way (--resume), so a run cut off by the end of a
# session continues where it stopped. Environment: WORKERS (2), N_ORACLE (130), N_SEARCH (160: Table II
# draws subsets of 80).
#
# Staged: with KNOTLAB_DATA_DIR=DIR (core/datasets.py) every file goes to DIR instead of core/data and
# docs/results/<task>, the stamps and label checkpoints too, and every command reads DIR's files first, so
# it runs on the new library and its grip while the shipped data stay as they are. Commit DIR to keep a
# rebuild that takes several sessions; ship it by moving its files into place when it is complete:
#
#   KNOTLAB_DATA_DIR=docs/results/figure_eight/generator5/staged ./scripts/rebuild_from_library.sh figure_eight \
#       docs/results/figure_eight/generator5/figure_eight_library.h5
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# = 2 ] || { echo "usage: $0 TASK LIBRARY.h5" >&2; exit 2; }
task=$1
library=$2
[ -f "$library" ] || { echo "$0: no library file $library" >&2; exit 2; }
KNOTLAB=${KNOTLAB:-.venv/bin/knotlab}
WORKERS=${WORKERS:-2}
N_ORACLE=${N_ORACLE:-130}
N_SEARCH=${N_SEARCH:-160}
sha=$(sha256sum "$library" | cut -c1-12)
if [ -n "${KNOTLAB_DATA_DIR:-}" ]; then
    data=$KNOTLAB_DATA_DIR
    stamps="$data/rebuild-$task-$sha"
    results="$data/results"
else
    data=core/data
    stamps="runs/rebuild/$task-$sha"
    results="docs/results/$task"
fi
mkdir -p "$stamps" "$results"

step() {  # step NAME COMMAND...: run COMMAND unless NAME is stamped, then stamp it
    local name=$1
    shift
    if [ -f "$stamps/$name.done" ]; then
        echo "== $name: done before"
        return
    fi
    echo "== $name: $* ($(date -u +%FT%TZ))"
    local start=$SECONDS
    "$@"
    echo "$((SECONDS - start)) s" > "$stamps/$name.done"
    echo "== $name: $((SECONDS - start)) s"
}

step library cp "$library" "$data/${task}_library.h5"
step states "$KNOTLAB" tasks build --task "$task" --shipped --out "$data/${task}_states.h5"
step replay_rates "$KNOTLAB" library replay-rates --task "$task" --copies 10 --seed 0 --workers "$WORKERS" \
    --out "$data/${task}_replay_rates.json"
if [ -f "core/data/${task}_cross_start_rates.json" ]; then
    step cross_start_rates "$KNOTLAB" library replay-rates --task "$task" --starts others --copies 10 --seed 0 \
        --workers "$WORKERS" --out "$data/${task}_cross_start_rates.json"
fi
step oracle_labels "$KNOTLAB" label --auto --task "$task" --labeler oracle --n "$N_ORACLE" --workers "$WORKERS" \
    --resume --out "$stamps/labels_oracle.h5"
step search_teacher_model "$KNOTLAB" train --task "$task" --labels "$stamps/labels_oracle.h5" \
    --features bias_cost_landmarks --C 100 --D 100 --out "$results/search_teacher_model.json"
step search_labels "$KNOTLAB" label --auto --task "$task" --labeler search --model "$results/search_teacher_model.json" \
    --n "$N_SEARCH" --workers "$WORKERS" --resume --out "$stamps/labels.h5"
step publish_labels cp "$stamps/labels_oracle.h5" "$stamps/labels.h5" "$results/"
echo "rebuilt $task on $library ($sha); next: reports and studies (docs/results/learning.md)"
