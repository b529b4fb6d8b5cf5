"""How much weight do the labels give a replay-rate column, and how much would change a first choice?

    .venv/bin/python scripts/rate_weight.py --task figure_eight --features bias_cost_cross_start --n 100

Trains MMQE (C 100, D 1, as ``knotlab train``) on the committed labels with the rate column scaled by
each of ``--scales``: a regulariser that held the weight down would let the effective weight (weight x
scale) grow with the scale, labels that contradict the column would not. Then, on the first ``--n``
holdout start states, counts the first actions that differ from the model without the column, prints by
how much the best first-step action leads the second, and for
each of ``--extra`` the same with that much weight added to the learnt one (a weight no label chose,
a measure of how far the learnt one is from mattering). Nothing is simulated.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from core.benchmark.evaluate import EpisodeConfig
    from core.benchmark.mdp import observe
    from core.benchmark.tasks import TASKS, load_states
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.learning.features import FeatureExtractor, replay_rate_starts
    from core.learning.labels import read_labels
    from core.learning.mmqe import MMQEParams
    from core.learning.qmodel import fit_mmqe
    from core.learning.replay_rates import shipped_replay_rates
    from core.learning.training import labelled_problem

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="figure_eight", choices=sorted(TASKS))
    parser.add_argument("--features", default="bias_cost_cross_start",
                        help="a feature set with a rate column: bias_cost_replay or bias_cost_cross_start")
    parser.add_argument("--labels", default=None, help="default docs/results/<task>/labels.h5")
    parser.add_argument("--scales", default="1,3,10,30")
    parser.add_argument("--extra", default="0.5,1,2")
    parser.add_argument("--n", type=int, default=100)
    args = parser.parse_args()
    starts = replay_rate_starts(args.features)
    if starts is None:
        sys.exit(f"{args.features} has no rate column; use bias_cost_replay or bias_cost_cross_start")
    library = read_library(data_path(TASKS[args.task].library_file))
    labels = read_labels(args.labels or f"docs/results/{args.task}/labels.h5")
    rate_a = shipped_replay_rates(args.task, starts).centred_for(library)
    mdp = EpisodeConfig.for_task(args.task).mdp
    clouds = [observe(s, mdp) for s in load_states(args.task, "holdout").states[:args.n]]

    def fit(scale: float) -> tuple[np.ndarray, float]:
        """Q-values of every start (S, A) and the rate column's learnt weight."""
        extractor = FeatureExtractor(library, args.features, replay_rate_a=rate_a * scale)
        executions, failures = labelled_problem(labels, extractor)
        model = fit_mmqe(executions, failures, params=MMQEParams(C=100.0, D=1.0),
                         feature_names=extractor.feature_names)
        weight = float(model.weights_m[extractor.feature_names.index(extractor.rate_block)])
        return np.array([model.q_values(extractor.state_features(c)) for c in clouds]), weight

    scales = [float(s) for s in args.scales.split(",")]
    fits = {scale: fit(scale) for scale in sorted({0.0, 1.0, *scales})}
    first_without = fits[0.0][0].argmax(axis=1)
    for scale in scales:
        q_sa, weight = fits[scale]
        print(f"scale {scale:g}: weight {weight:.3f}, effective {weight * scale:.3f}; "
              f"{int((q_sa.argmax(axis=1) != first_without).sum())} of {len(clouds)} first actions change")
    q_sa, weight = fits[1.0]
    first_step = [a for a, seg in enumerate(library.segments) if seg.step == 0]
    lead = np.diff(np.sort(q_sa[:, first_step], axis=1)[:, -2:], axis=1)[:, 0]
    print(f"the best first-step action leads the second by {np.median(lead):.3f} in the median "
          f"(90th percentile {np.percentile(lead, 90):.3f})")
    for extra in [float(e) for e in args.extra.split(",")]:
        first = (q_sa + extra * rate_a).argmax(axis=1)
        print(f"learnt weight {weight:.3f} + {extra:g}: {int((first != first_without).sum())} of {len(clouds)} "
              f"first actions change; mean centred rate of the first action {rate_a[first].mean():+.3f} "
              f"(without the column {rate_a[first_without].mean():+.3f})")

if __name__ == "__main__":
    main()
