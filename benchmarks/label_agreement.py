"""How trained Q-functions choose at held-out labelled states, against nearest neighbour (no simulation).

    python benchmarks/label_agreement.py --task overhand --labels docs/results/overhand/labels.h5 \
        --features bias_cost,bias_cost_components --C 10,100 [--folds 5]

k-fold cross-validation by execution (``core.learning.crossval``): per feature set and C, the share of
held-out labelled steps where the model's pick is the labeler's choice, is a candidate the labeler saw
fail, saw tie the goal knot, or was never simulated there; nearest neighbour's (rank-0) picks on the
same steps in the first row. A screen for which models are worth a holdout evaluation, not a result.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _row(name: str, counts) -> str:  # type: ignore[no-untyped-def]
    n = max(counts.n, 1)
    share = [100 * x / n for x in (counts.agrees, counts.known_failure, counts.known_goal, counts.unseen)]
    return f"| {name} | {counts.n} | " + " | ".join(f"{x:.0f}%" for x in share) + " |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="overhand")
    ap.add_argument("--labels", required=True)
    ap.add_argument("--features", default="bias_cost", help="comma-separated feature sets (landmarks: drawn per fold)")
    ap.add_argument("--C", default="100", help="comma-separated")
    ap.add_argument("--D", type=float, default=1.0)
    ap.add_argument("--margins", default="trajectory", choices=["trajectory", "judged"])
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--among", default="all",
                    help="comma-separated: the model picks among the K lowest-cost actions (all: any)")
    args = ap.parse_args()

    from core.benchmark.tasks import get_task
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.learning.crossval import cross_validate
    from core.learning.labels import read_labels
    from core.learning.training import TrainConfig

    task = get_task(args.task)
    library = read_library(data_path(f"{args.task}_library.h5"))
    labels = read_labels(args.labels).for_task(args.task)
    print(f"{args.labels}: {len(labels.runs)} executions, {labels.n_steps} labelled steps; "
          f"{args.folds} folds by execution")
    print("| picks of | steps | = label | seen fail | seen tie the knot | not simulated |")
    print("|---|---|---|---|---|---|")
    nn_printed = False
    for feature_set in args.features.split(","):
        for c, among in itertools.product((float(x) for x in args.C.split(",")), args.among.split(",")):
            start = time.perf_counter()
            k = None if among == "all" else int(among)
            config = TrainConfig(feature_set=feature_set, C=c, D=args.D, margins=args.margins)
            cv = cross_validate(library, labels, config, goal=task.goal, folds=args.folds, seed=args.seed, among=k)
            if not nn_printed:
                print(_row("nearest neighbour (rank 0)", cv.nearest_neighbour))
                nn_printed = True
            print(_row(f"{feature_set}, C {c:g}, D {args.D:g}, {args.margins} margins, among {among}", cv.model)
                  + f" ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
