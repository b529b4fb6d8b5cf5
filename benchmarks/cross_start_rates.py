"""Do a step's segments transfer from *other* demonstrations' starts as well as from their own?

    python benchmarks/cross_start_rates.py --task figure_eight --step 0 --copies 10 --workers 2 [--episodes E.json ...]

For each library segment a of ``--step`` and copy c, another demonstration's segment b of the same step
is drawn, b's recorded start is perturbed as the replay rates perturb a's own, and a is transferred onto
it (``core.learning.replay_rates.replay_jobs(starts="others")``, the draws of the shipped cross-start
rates). Prints per segment the shipped own-start rate and this cross-start rate. With ``--episodes`` (``knotlab eval
--json`` files), also how often each segment did the step when an episode took it as its first action
(``--step 0`` only), and the correlation of both rates with that over the segments taken at least 3 times.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def first_action_outcomes(paths: list[str], task: str) -> dict[str, list[int]]:
    """Per segment, [episodes that took it first, of them the ones where it did step 0]."""
    from scripts.step_chain import CHAIN, did_step

    out: dict[str, list[int]] = {}
    for path in paths:
        with open(path) as f:
            for episode in json.load(f)["episodes"]:
                first = episode["steps"][0]
                counts = out.setdefault(first["action"], [0, 0])
                counts[0] += 1
                counts[1] += did_step(first, CHAIN[task][0])
    return out


def main() -> None:
    from core.benchmark.tasks import TASKS
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.learning.replay_rates import replay_jobs, run_replays, shipped_replay_rates
    from core.parallel.executor import make_executor

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="figure_eight", choices=sorted(TASKS))
    parser.add_argument("--step", type=int, default=0)
    parser.add_argument("--copies", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--episodes", nargs="*", default=[], help="episode JSON files (with --step 0)")
    args = parser.parse_args()
    if args.episodes and args.step != 0:
        sys.exit("--episodes: first actions are step-0 segments; use it with --step 0")
    library_path = str(data_path(TASKS[args.task].library_file))
    library = read_library(library_path)
    mine = [a for a, seg in enumerate(library.segments) if seg.step == args.step and seg.kind == "demo"]
    if len(mine) < 2:
        sys.exit(f"step {args.step} has {len(mine)} demonstration segments: nothing to cross")
    jobs = replay_jobs(args.task, library_path, copies=args.copies, seed=args.seed, starts="others", actions=mine)
    with make_executor(kind="local", workers=args.workers) as executor:
        counts = run_replays(jobs, executor)
    own = shipped_replay_rates(args.task).counts
    episodes = first_action_outcomes(args.episodes, args.task) if args.episodes else {}
    rows: list[tuple[str, tuple[int, int], tuple[int, int], list[int]]] = []  # name, own, cross, first action
    for a in mine:
        name = library.names[a]
        cross = counts.get(a, (0, 0))
        used = episodes.get(name, [0, 0])
        rows.append((name, own[name], cross, used))
        print(f"{name}: own {own[name][0]}/{own[name][1]}, cross {cross[0]}/{cross[1]}"
              + (f", first action {used[1]}/{used[0]}" if args.episodes else ""))
    total = [sum(r[2][0] for r in rows), sum(r[2][1] for r in rows)]
    print(f"step {args.step}: cross-start {total[0]} of {total[1]} replays did the step; own-start "
          f"{sum(r[1][0] for r in rows)} of {sum(r[1][1] for r in rows)}")
    taken = [r for r in rows if r[3][0] >= 3 and r[1][1] and r[2][1]]
    if len(taken) >= 3:
        episode_rate = np.array([r[3][1] / r[3][0] for r in taken])
        for label, counts in (("own", [r[1] for r in taken]), ("cross", [r[2] for r in taken])):
            rate = np.array([done / tried for done, tried in counts])
            print(f"  {label}-start rate vs first-action success over {len(taken)} segments: "
                  f"Pearson r = {np.corrcoef(rate, episode_rate)[0, 1]:.2f}")


if __name__ == "__main__":
    main()
