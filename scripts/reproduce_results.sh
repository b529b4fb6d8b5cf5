#!/usr/bin/env bash
# Reproduce docs/results/<task>/ (the paper's Table I and Table II on knotlab's benchmark) from the shipped
# libraries and state sets. Every step is deterministic by seed; finished steps are cached under
# runs/<task>/ and skipped when rerun.
#
#   ./scripts/reproduce_results.sh                 # both knots, all rows (many hours on 2 cores)
#   TASKS=overhand ROWS="nn reactive" TUNE=0 TABLE2=0 ./scripts/reproduce_results.sh
#
# Seeds: labelled executions start from perturbed library states drawn with seed 3000
# (core.learning.oracle.LABEL_SEED), C and D are tuned on the first TUNE_N holdout states (seed 2000), the
# table is measured on the shipped evaluation states (seed 1000), Table II subsets use seed 0.
set -euo pipefail
cd "$(dirname "$0")/.."
KNOTLAB=.venv/bin/knotlab
TASKS=${TASKS:-"overhand figure_eight"}
ROWS=${ROWS:-"nn reactive reactive_ee lookahead_w2_d5 lookahead_w3_d3"}
N_LABELS=${N_LABELS:-}  # default: as many executions as the committed labels hold (130 without them);
                        # a larger N_LABELS labels only the executions not yet in the file
N_EVAL=${N_EVAL:-100}      # first N evaluation states; a larger N_EVAL later runs only the states added
TUNE_N=${TUNE_N:-50}
TABLE2=${TABLE2:-1}
TUNE=${TUNE:-1}  # 0: the paper's C and D (the report says so)
# Labeler options are recorded in the labels file, and --resume checks them: each task resumes with
# the labeler that made its committed file (its `labeler` attribute; the oracle's files predate it),
# a task without one labels afresh with knotlab label's default, the judging expert. The search
# teacher's files resume with the lookahead model committed beside them (<task>/search_teacher_model.json)
# and the round size they record (search_rounds).
# LABEL_ARGS overrides all of these.
executions_in() {  # labelled executions in a labels file (those that reached the knot and those that did not)
    .venv/bin/python -c 'import sys; from cli.common import labelled_executions; from core.learning.labels import read_labels
print(labelled_executions(read_labels(sys.argv[1])))' "$1"
}
attr_of() {  # a labels file's root attribute $2, or $3 when absent
    .venv/bin/python -c 'import sys, h5py; print(h5py.File(sys.argv[1], "r").attrs.get(sys.argv[2], sys.argv[3]))' "$@"
}
labeler_of() {
    [ -f "$1" ] || { echo expert; return; }
    attr_of "$1" labeler oracle
}

table2=()
[ "$TABLE2" = 1 ] || table2=(--no-table2)
for task in $TASKS; do
    # the committed labels (docs/results/<task>/labels.h5) are where the labeler resumes from; every
    # evaluation is made again (the report reuses only evaluations in runs/ whose content key --
    # model, labels, library, states, code, CPU -- is the current one: it never re-publishes)
    mkdir -p "runs/$task/eval"
    if [ ! -f "runs/$task/labels.h5" ] && [ -f "docs/results/$task/labels.h5" ]; then
        cp "docs/results/$task/labels.h5" "runs/$task/labels.h5"
    fi
    labeler=$(labeler_of "runs/$task/labels.h5")
    label_args="--labeler $labeler"
    if [ "$labeler" = search ]; then
        label_args+=" --model docs/results/$task/search_teacher_model.json"
        rounds=$(attr_of "runs/$task/labels.h5" search_rounds 0)  # DAgger-style rounds, if it was made in them
        [ "$rounds" = 0 ] || label_args+=" --rounds $rounds"
    fi
    label_args=${LABEL_ARGS:-$label_args}
    n_labels=${N_LABELS:-130}
    [ -n "$N_LABELS" ] || [ ! -f "docs/results/$task/labels.h5" ] || n_labels=$(executions_in "docs/results/$task/labels.h5")
    # shellcheck disable=SC2086
    $KNOTLAB label --auto --task "$task" --n "$n_labels" --resume $label_args
    [ "$TUNE" = 0 ] || [ -f "runs/$task/tune_reactive_bias_cost.json" ] ||
        $KNOTLAB tune --task "$task" --policy reactive --features bias_cost \
            --C-grid 10,100,1000 --D-grid 1,100 --n "$TUNE_N"
    # shellcheck disable=SC2086
    $KNOTLAB report --task "$task" --rows $ROWS --n "$N_EVAL" "${table2[@]}" --out "docs/results/$task"
    cp "runs/$task/labels.h5" "docs/results/$task/labels.h5"
    mkdir -p "docs/results/$task/episodes"  # the per-episode results behind every number
    cp runs/"$task"/eval/*.json "docs/results/$task/episodes/"
    [ "$TUNE" = 0 ] || cp runs/"$task"/tune_*.json "docs/results/$task/episodes/"
done
