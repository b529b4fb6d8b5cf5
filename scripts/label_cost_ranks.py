"""How nearest-neighbour-like a label set is: where each labelled action ranks in registration-cost order.

    .venv/bin/python scripts/label_cost_ranks.py --task overhand docs/results/overhand/labels.h5 [more.h5 ...]

Rank 0 is the lowest-cost candidate, nearest neighbour's choice: labels that are mostly rank 0 can teach a
reactive policy little beyond nearest neighbour (docs/results/learning.md).
"""

from __future__ import annotations

import argparse

import numpy as np

from core.benchmark.tasks import get_task
from core.datasets import data_path
from core.demos.library import read_library
from core.learning.features import FeatureExtractor
from core.learning.labels import read_labels


def cost_ranks(extractor: FeatureExtractor, path: str, task: str) -> tuple[list[int], int]:
    """Each labelled step's rank in cost order (ties: lower index first), and the number of runs."""
    labels = read_labels(path).for_task(task)
    ranks = []
    for run in labels.runs:
        for step in run.steps:
            cost_a = extractor.costs(step.cloud_n3)
            order = list(np.lexsort((np.arange(len(cost_a)), cost_a)))
            ranks.append(order.index(extractor.library.index(step.action)))
    return ranks, len(labels.runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("labels", nargs="+", help="labels HDF5 files")
    args = parser.parse_args()
    library = read_library(data_path(get_task(args.task).library_file))
    extractor = FeatureExtractor(library, "bias_cost")
    for path in args.labels:
        ranks, n_runs = cost_ranks(extractor, path, args.task)
        r = np.array(ranks)
        print(f"{path}: {int((r == 0).sum())}/{len(r)} labelled steps are the lowest-cost candidate "
              f"({100 * (r == 0).mean():.0f}%); rank median {np.median(r):g}, 90th percentile "
              f"{np.percentile(r, 90):g}, max {r.max()}; {n_runs} runs, {len(r) / n_runs:.2f} steps per run")


if __name__ == "__main__":
    main()
