"""Where a policy's episode went wrong, could one of the K cheapest candidates have tied the knot?

    python benchmarks/knot_step_coverage.py --task figure_eight --episodes EPISODES.json --step 2 \
        [--k 10] [--n N] [--workers 2]

EPISODES.json is an evaluation's episode file (``knotlab eval`` / ``report`` / ``study`` write them).
For every failed episode that was still running at step index ``--step`` (0 = the first action; no
failure before it), the first ``--step`` actions are replayed from the episode's start state (the
file's ``states``: eval, holdout or seed:S), and there the ``--k`` lowest-registration-cost candidates
are simulated; a candidate *ties* if it reaches the pulled goal, as the benchmark judges. Printed: how
many of those states had a tying candidate (the library covers the state: a better choice existed
there, so the policy's choice was the limit) and at which cost ranks; the rest are states where no
cheap candidate ties (library coverage or physics is the limit). Replays are bit-exact only on the
machine that wrote the file; the script says how many replays reached the recorded crossing count.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

Job = tuple[str, str, int, tuple[str, ...], int, str, int]  # task, states, index, actions, k, chosen, crossings
Result = tuple[int, bool, list[int], int]  # index, replay matched, tying ranks, rank of the chosen action


def _start_state(task: str, states: str, index: int):
    from core.benchmark.tasks import build_state_set, load_states

    if states.startswith("seed:"):
        return build_state_set(task, int(states.split(":", 1)[1]), index + 1).states[index]
    return load_states(task, states).states[index]


def _one(job: Job) -> Result:
    import numpy as np

    from core.benchmark.evaluate import EpisodeConfig
    from core.benchmark.mdp import Transition, observe
    from core.benchmark.tasks import TASKS
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.learning.features import FeatureExtractor

    task, states, index, actions, k, chosen, recorded_crossings = job
    config = EpisodeConfig.for_task(task)
    state = _start_state(task, states, index)
    library = read_library(str(data_path(TASKS[task].library_file)))
    extractor = FeatureExtractor(library, "bias_cost", parallel=False)  # for the registration costs
    segments = {seg.name: seg for seg in library.segments}
    with Transition(config.mdp) as transition:
        crossings = -1
        for action in actions:
            outcome = transition(state, segments[action])
            state, crossings = outcome.next_state, outcome.n_crossings
        cloud = observe(state, config.mdp)
        names = [library.names[a] for a in np.argsort(extractor.costs(cloud), kind="stable")]
        tying = [rank for rank, name in enumerate(names[:k])
                 if transition(state, segments[name], scene_cloud_n3=cloud).reached(config.goal)]
    matched = not actions or crossings == recorded_crossings
    return index, matched, tying, names.index(chosen)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--episodes", required=True, help="an evaluation's episode JSON")
    ap.add_argument("--step", type=int, required=True, help="step index to examine (0 = first action)")
    ap.add_argument("--k", type=int, default=10, help="cheapest candidates simulated there")
    ap.add_argument("--n", type=int, default=None, help="only the file's first N episodes")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from tqdm import tqdm

    from core.benchmark.stats import wilson_interval
    from core.parallel.executor import make_executor

    try:
        result = json.loads(Path(args.episodes).read_text())
        episodes, states = result["episodes"], result["states"]
    except (OSError, ValueError, KeyError) as error:
        sys.exit(f"--episodes {args.episodes}: not an evaluation's episode file ({error})")
    if result.get("task", args.task) != args.task:
        sys.exit(f"--episodes {args.episodes} is a {result['task']} evaluation, not {args.task}")
    jobs: list[Job] = []
    for e in episodes[:args.n]:
        steps = e["steps"]
        if e["success"] or len(steps) <= args.step or any(s["failure"] for s in steps[:args.step]):
            continue
        recorded = steps[args.step - 1]["n_crossings"] if args.step else -1
        jobs.append((args.task, states, int(e["index"]), tuple(e["actions"][:args.step]), args.k,
                     steps[args.step]["action"], recorded))
    if not jobs:
        sys.exit(f"no failed episode in {args.episodes} was still running at step index {args.step}")
    t0 = time.perf_counter()
    with make_executor(kind="local", workers=args.workers) as executor:
        results = sorted((r for _, r in tqdm(executor.map(_one, jobs), total=len(jobs), desc="states")),
                         key=lambda r: r[0])
    covered = [r for r in results if r[2]]
    lo, hi = wilson_interval(len(covered), len(results))
    print(f"task {args.task}: {len(results)} of {len(episodes[:args.n])} episodes in {args.episodes} were still "
          f"running at step index {args.step} and failed ({states} states); {args.k} cheapest candidates "
          f"simulated there ({time.perf_counter() - t0:.0f} s)")
    print(f"  a candidate ties the knot there: {len(covered)}/{len(results)} = {len(covered) / len(results):.0%} "
          f"(95% Wilson {lo:.0%}-{hi:.0%}); tying candidates per such state: "
          f"{sum(len(r[2]) for r in covered) / max(1, len(covered)):.1f}")
    first = Counter(r[2][0] for r in covered)
    print("  cost rank of the cheapest tying candidate (rank: states): "
          + (", ".join(f"{rank}: {n}" for rank, n in sorted(first.items())) or "none"))
    print(f"  rank of the policy's own choice there: median {sorted(r[3] for r in results)[len(results) // 2]}")
    print(f"  replays that reached the recorded crossing count: {sum(r[1] for r in results)}/{len(results)}")


if __name__ == "__main__":
    main()
