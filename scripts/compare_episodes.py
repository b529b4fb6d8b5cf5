"""Two evaluations of the same start states, paired: success of each and the exact McNemar test.

    .venv/bin/python scripts/compare_episodes.py NN.json REACTIVE.json

Each file is a ``knotlab eval --json`` result; the episodes are paired by their state index, and both
must cover the same states (and, for the comparison to mean anything, the same state set).
"""

from __future__ import annotations

import argparse
import sys

from core.benchmark.evaluate import read_result
from core.benchmark.stats import PairedComparison, SuccessSummary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="the baseline's episodes (e.g. nearest neighbour)")
    parser.add_argument("b", help="the compared policy's episodes")
    args = parser.parse_args()
    a, b = read_result(args.a), read_result(args.b)
    by_a = {e.index: e.success for e in a.episodes}
    by_b = {e.index: e.success for e in b.episodes}
    if a.task != b.task or a.states != b.states or by_a.keys() != by_b.keys():
        print(f"not the same states: {a.task} {a.states} ({len(by_a)} episodes) vs {b.task} {b.states} "
              f"({len(by_b)} episodes)", file=sys.stderr)
        return 2
    order = sorted(by_a)
    for path, by in ((args.a, by_a), (args.b, by_b)):
        print(f"{path}: {SuccessSummary.from_outcomes(by[i] for i in order)}")
    paired = PairedComparison.from_outcomes([by_a[i] for i in order], [by_b[i] for i in order])
    print(f"only the second: {paired.b_only}, only the first: {paired.a_only}, p = {paired.p_value:.2g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
