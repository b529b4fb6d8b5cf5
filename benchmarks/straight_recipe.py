"""Which recipe should the teacher use from the straight rope? The first that ties from all of K copies.

    python benchmarks/straight_recipe.py --task figure_eight --copies 20 --candidates 12 [--workers 2]

Candidate 0 is the nominal recipe (``default_params``), candidate k > 0 a recipe drawn around it
(``sample_params(np.random.default_rng([STRAIGHT_SEED, k]))``). Each runs the whole script from copies of
the straight rope moved by 0.2 mm, with the build's kind of keys (``(ROBUST_KEY, STRAIGHT_SEED, k)``, never
``benchmarks/teacher_robustness.py``'s), and stops at its first miss, as a library build's robustness check
does. Prints per candidate the copies tied, and the first that tied all (in candidate order, so the answer
does not depend on the worker count). The straight rope is a start the library never holds, so this is
how its recipe is held to the bar the demonstrations' are held to; the benchmark then judges it on its own
copies.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

STRAIGHT_SEED = 1 << 16


def _recipe(task: str, k: int) -> Any:
    import numpy as np

    from core.teacher import get_script

    script = get_script(task)
    return script.default_params() if k == 0 else script.sample_params(np.random.default_rng([STRAIGHT_SEED, k]))


def _candidate(job: tuple[str, int, int]) -> tuple[int, int, int]:
    """(k, copies tied, copies run) of candidate k."""
    from core.benchmark.tasks import TASKS, straight_state
    from core.sim.world import RopeWorld
    from core.teacher import get_script
    from core.teacher.library import ROBUST_KEY
    from core.teacher.robustness import copies_tied

    task, k, copies = job
    script = get_script(task)
    with RopeWorld(script.rope, gripper=TASKS[task].gripper) as world:
        tied, run = copies_tied(script, _recipe(task, k), straight_state(script.rope), world, copies=copies,
                                need=copies, key=(ROBUST_KEY, STRAIGHT_SEED, k))
    return k, tied, run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="figure_eight")
    ap.add_argument("--copies", type=int, default=20)
    ap.add_argument("--candidates", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if args.copies < 1 or args.candidates < 1:
        ap.error("--copies and --candidates must be >= 1")
    from tqdm import tqdm

    from core.benchmark.tasks import TASKS
    from core.parallel.executor import make_executor

    t0 = time.perf_counter()
    jobs = [(args.task, k, args.copies) for k in range(args.candidates)]
    with make_executor(kind="local", workers=args.workers) as executor:
        results = sorted(r for _, r in tqdm(executor.map(_candidate, jobs), total=len(jobs), desc="candidates"))
    print(f"task {args.task}: straight rope, {args.copies} copies per candidate, grip {TASKS[args.task].gripper}")
    for k, tied, run in results:
        print(f"  candidate {k:2d}: tied {tied}/{run}" + (" (all)" if tied == args.copies else ""))
    first = next((k for k, tied, _ in results if tied == args.copies), None)
    if first is None:
        print("no candidate tied from all copies")
    else:
        print(f"first to tie all: candidate {first}: {_recipe(args.task, first)}")
    print(f"{time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
