"""Success rate of the scripted teacher from perturbed demonstration start states.

    python benchmarks/teacher_success.py --task overhand --n 100 [--seed 0] [--workers 2] [--nominal]

Start s is drawn with ``np.random.default_rng([seed, s])`` (``core.teacher.starts``); the teacher's
parameters are sampled from the same generator unless ``--nominal``. Prints the success rate with a
95% Wilson interval, where runs stopped (step and cause) and the time taken.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _one(job: tuple[str, int, int, bool]) -> tuple[int, bool, str | None, list[str], float]:
    import numpy as np

    from core.sim.world import RopeWorld
    from core.teacher import get_script, run_script
    from core.teacher.starts import start_state

    task, seed, s, nominal = job
    script = get_script(task)
    t0 = time.perf_counter()
    with RopeWorld(script.rope) as world:
        rng = np.random.default_rng([seed, s])
        start = start_state(script.rope, rng, world)
        params = script.default_params() if nominal else script.sample_params(rng)
        run = run_script(script, params, start, world)
    knots = [f"{r.outcome.knot}/{r.outcome.n_crossings}" for r in run.records]
    return s, run.success, run.error, knots, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="overhand")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--nominal", action="store_true")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    from core.benchmark.stats import wilson_interval

    jobs = [(args.task, args.seed, s, args.nominal) for s in range(args.n)]
    t0 = time.perf_counter()
    from core.parallel.executor import make_executor

    with make_executor(kind="local", workers=args.workers) as executor:
        results = sorted((r for _, r in executor.map(_one, jobs)), key=lambda r: r[0])
    wall = time.perf_counter() - t0
    ok = sum(r[1] for r in results)
    causes = collections.Counter(r[2].split(" (")[0] for r in results if r[2])
    lo, hi = wilson_interval(ok, len(results))
    print(f"task {args.task}: teacher tied the knot in {ok}/{len(results)} = {ok / len(results):.0%} "
          f"(95% Wilson {lo:.0%}-{hi:.0%}); seed {args.seed}, {'nominal' if args.nominal else 'sampled'} params")
    for cause, k in causes.most_common():
        print(f"  {k:3d}  {cause}")
    print(f"  {wall:.0f} s wall, {sum(r[4] for r in results) / len(results):.1f} s per demonstration")
    if args.verbose:
        for r in results:
            print(r[0], r[1], r[2], r[3])


if __name__ == "__main__":
    main()
