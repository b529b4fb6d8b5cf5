#!/usr/bin/env bash
# Reproduce docs/results/ (the paper's Table I and Table II on knotlab's benchmark) from the shipped
# libraries and state sets. Every step is deterministic by seed; finished steps are cached under
# runs/<task>/ and skipped when rerun.
#
#   ./scripts/reproduce_results.sh                 # both knots, all rows (many hours on 2 cores)
#   TASKS=overhand ROWS="nn reactive" ./scripts/reproduce_results.sh
#
# Seeds: labelled executions start from perturbed library states drawn with seed 3000
# (core.oracle.LABEL_SEED), C and D are tuned on the first TUNE_N holdout states (seed 2000), the
# table is measured on the shipped evaluation states (seed 1000), Table II subsets use seed 0.
set -euo pipefail
cd "$(dirname "$0")/.."
KNOTLAB=.venv/bin/knotlab
TASKS=${TASKS:-"overhand figure_eight"}
ROWS=${ROWS:-"nn reactive reactive_ee lookahead_w2_d5 lookahead_w3_d3"}
N_LABELS=${N_LABELS:-130}
TUNE_N=${TUNE_N:-50}
TABLE2=${TABLE2:-1}

task_args=()
for task in $TASKS; do
    task_args+=(--task "$task")
    [ -f "runs/$task/labels.h5" ] || $KNOTLAB label --auto --task "$task" --n "$N_LABELS"
    [ -f "runs/$task/tune_reactive_bias_cost.json" ] ||
        $KNOTLAB tune --task "$task" --policy reactive --features bias_cost \
            --C-grid 10,100,1000 --D-grid 1,100 --n "$TUNE_N"
done
table2=()
[ "$TABLE2" = 1 ] || table2=(--no-table2)
# shellcheck disable=SC2086
$KNOTLAB report "${task_args[@]}" --rows $ROWS "${table2[@]}" --out docs/results
for task in $TASKS; do  # the per-episode results behind every number
    mkdir -p "docs/results/$task"
    cp runs/"$task"/eval/*.json runs/"$task"/tune_*.json "docs/results/$task/"
done
