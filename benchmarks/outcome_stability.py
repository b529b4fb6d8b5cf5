"""How stable an action's outcome is under sub-millimetre perturbations of the rope.

    python benchmarks/outcome_stability.py --task overhand --states 20 --copies 4 --sigma-mm 0.2 [--workers 2]

For each of the first ``--states`` evaluation states it runs the nearest-neighbour episode, and at every
step executes the same action from ``--copies`` copies of that step's state with every node moved by
Gaussian noise of ``--sigma-mm`` (rebuilt through ``state_from_nodes``; copy c of state s at step t is
drawn from ``default_rng([seed, s, t, c])``). Prints, per step index, the share of copies whose outcome
class (failure cause, else knot type) differs from the unperturbed one, and the share whose crossing
count differs. This is what another CPU's last-bit differences can do to a step, amplified: a class
that flips under 0.2 mm will also flip between machines.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

Job = tuple[str, int, int, float, int]  # task, state index, copies, sigma (m), seed
StepResult = tuple[int, int, int]  # step index, class changes, crossing-count changes (of `copies`)


def _outcome_class(outcome) -> str:  # type: ignore[no-untyped-def]
    return outcome.failure or outcome.knot


def _one_state(job: Job) -> list[StepResult]:
    import numpy as np

    from core.benchmark.evaluate import EpisodeConfig, PolicySpec, build_policy, run_episode
    from core.benchmark.mdp import Transition
    from core.benchmark.tasks import TASKS, load_states
    from core.datasets import data_path
    from core.sim.state import state_from_nodes

    task, s, copies, sigma, seed = job
    spec = TASKS[task]
    rope = spec.rope
    config = EpisodeConfig.for_task(task)
    library_path = str(data_path(spec.library_file))
    start = load_states(task, "eval").states[s]
    out: list[StepResult] = []
    with Transition(config.mdp) as transition:
        policy = build_policy(PolicySpec("nn", library_path, parallel_registration=False), transition)
        segments = {seg.name: seg for seg in policy.extractor.library.segments}  # type: ignore[attr-defined]
        episode = run_episode(policy, start, config=config, transition=transition)
        state = start
        for t, step in enumerate(episode.steps):
            base = transition(state, segments[step.action])
            changed = crossings = 0
            for c in range(copies):
                rng = np.random.default_rng([seed, s, t, c])
                nodes = state.nodes() + rng.normal(0.0, sigma, size=(rope.n_nodes, 3))
                copy = state_from_nodes(nodes, n_links=rope.n_links, link_length=rope.link_length,
                                        radius=rope.radius)
                other = transition(copy, segments[step.action])
                changed += _outcome_class(other) != _outcome_class(base)
                crossings += other.n_crossings != base.n_crossings
            out.append((t, changed, crossings))
            if base.failure is not None:
                break
            state = base.next_state
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="overhand")
    ap.add_argument("--states", type=int, default=20, help="first N evaluation states")
    ap.add_argument("--copies", type=int, default=4)
    ap.add_argument("--sigma-mm", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from tqdm import tqdm

    jobs: list[Job] = [(args.task, s, args.copies, args.sigma_mm / 1000.0, args.seed) for s in range(args.states)]
    t0 = time.perf_counter()
    per_step: dict[int, list[int]] = defaultdict(lambda: [0, 0, 0])  # runs, class changes, crossing changes
    from core.parallel.executor import make_executor

    with make_executor(kind="local", workers=args.workers) as executor:
        for _, result in tqdm(executor.map(_one_state, jobs), total=len(jobs), desc="states"):
            for t, changed, crossings in result:
                row = per_step[t]
                row[0] += args.copies
                row[1] += changed
                row[2] += crossings
    print(f"task {args.task}: {args.states} evaluation states x {args.copies} copies, sigma {args.sigma_mm} mm, "
          f"nearest-neighbour actions ({time.perf_counter() - t0:.0f} s)")
    print("step  runs  outcome class changed  crossing count changed")
    for t in sorted(per_step):
        runs, changed, crossings = per_step[t]
        print(f"{t + 1:4d}  {runs:4d}  {changed:4d} ({changed / runs:6.1%})        "
              f"{crossings:4d} ({crossings / runs:6.1%})")
    total = [sum(r[i] for r in per_step.values()) for i in range(3)]
    print(f" all  {total[0]:4d}  {total[1]:4d} ({total[1] / total[0]:6.1%})        "
          f"{total[2]:4d} ({total[2] / total[0]:6.1%})")


if __name__ == "__main__":
    main()
