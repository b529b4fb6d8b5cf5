"""Wall time per episode for nearest neighbour, reactive and lookahead (w3 d3).

    python benchmarks/eval_speed.py --task overhand --model runs/overhand/models/bias_cost_landmarks_C100_D100.json \
        [--states holdout] [--n 4]

Runs serially in this process (one core) on the first N states of a split (default holdout: never
tune or benchmark on the evaluation split) and prints seconds per episode, simulations per episode and
the projected wall time of a 100-episode evaluation on this machine's cores. Without --model only
nearest neighbour runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from core.benchmark.evaluate import EpisodeConfig, PolicySpec, evaluate
    from core.benchmark.tasks import get_task, load_states
    from core.datasets import data_path
    from core.parallel.serial import SerialExecutor

    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="overhand")
    ap.add_argument("--model", help="QModel JSON for reactive / lookahead")
    ap.add_argument("--library")
    ap.add_argument("--states", default="holdout")
    ap.add_argument("--n", type=int, default=4)
    args = ap.parse_args()
    library = args.library or str(data_path(get_task(args.task).library_file))
    states = load_states(args.task, args.states).states[: args.n]
    config = EpisodeConfig.for_task(args.task)
    model_json = Path(args.model).read_text() if args.model else None
    specs = [PolicySpec("nn", library)]
    if model_json:
        specs += [PolicySpec("reactive", library, model_json), PolicySpec("lookahead", library, model_json, 3, 3)]
    cores = os.cpu_count() or 1
    for spec in specs:
        t0 = time.perf_counter()
        result = evaluate(spec, states, config=config, executor=SerialExecutor())
        wall = time.perf_counter() - t0
        per = wall / len(states)
        sims = sum(1 for e in result.episodes for s in e.steps if not s.simulated_by_policy)
        print(f"{spec.label:22s} {per:7.1f} s/episode ({len(states)} episodes, {result.summary.successes} successes, "
              f"{sims} runner simulations); 100 episodes on {cores} cores ~ {100 * per / cores / 60:.1f} min")


if __name__ == "__main__":
    main()
