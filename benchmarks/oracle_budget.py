"""What the oracle's simulation budget buys: knots found and labelling time per budget, from one run.

    python benchmarks/oracle_budget.py --task figure_eight --n 130 --broaden 2,4    # ~90 min on 2 cores
    python benchmarks/oracle_budget.py --task overhand --n 20 --budgets 5,10,20,30

Labels executions 0..N-1 of ``knotlab label`` (seed 3000: the same perturbed starts) once, with
``--max-simulations`` (default 30, the CLI's), on this machine's cores. The depth-first search
simulates in an order that does not depend on the budget, so a run with budget b finds exactly the
executions this run found within b simulations and costs min(b, simulations used) each: every row
is exact in knots and simulations. Its minutes assume this run's wall time per simulation (printed),
scaled to 130 executions. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from tqdm import tqdm

    from core.benchmark.evaluate import EpisodeConfig
    from core.benchmark.tasks import get_task
    from core.datasets import data_path
    from core.learning.oracle import OracleParams, OracleResult, label_many

    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="figure_eight")
    ap.add_argument("--n", type=int, default=20, help="executions FIRST..FIRST+N-1 of the labelling starts")
    ap.add_argument("--first", type=int, default=0, help="first execution (e.g. 130: starts no label file has)")
    ap.add_argument("--guide", help="QModel JSON ordering the candidates by Q (default: registration cost)")
    ap.add_argument("--max-simulations", type=int, default=30)
    ap.add_argument("--n-candidates", type=int, default=8)
    ap.add_argument("--broaden", default="", help="as in knotlab label, e.g. 2,4")
    ap.add_argument("--budgets", default="8,12,16,20,25,30", help="budgets to report (<= --max-simulations)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    budgets = sorted({int(b) for b in args.budgets.split(",")} | {args.max_simulations})
    if budgets[-1] > args.max_simulations or budgets[0] < 1:
        raise SystemExit(f"--budgets must lie in 1..{args.max_simulations} (--max-simulations)")
    params = OracleParams(n_candidates=args.n_candidates, max_simulations=args.max_simulations,
                          broaden=OracleParams.parse_broaden(args.broaden),
                          guide=Path(args.guide).read_text() if args.guide else "")
    bar = tqdm(total=args.n, desc=f"oracle {args.task}", unit="execution", dynamic_ncols=True)

    def advance(_result: OracleResult) -> None:
        bar.update(1)

    t0 = time.perf_counter()
    results = label_many(str(data_path(get_task(args.task).library_file)), EpisodeConfig.for_task(args.task),
                         n=args.first + args.n, skip=range(args.first), params=params, n_workers=args.workers,
                         on_result=advance)
    wall = time.perf_counter() - t0
    bar.close()
    sims_e = [r.n_simulations for r in results]
    found_sims = sorted(r.n_simulations for r in results if r.found)
    full = sum(sims_e)
    per_sim = wall / max(full, 1)
    print(f"\n{args.task}: executions {args.first}..{args.first + args.n - 1}, {args.n_candidates} candidates, "
          f"broaden '{args.broaden}', guide {args.guide or '-'}, {args.workers} workers: {wall:.0f} s, {full} "
          f"simulations, {per_sim:.2f} s wall per simulation")
    print(f"reached the knot: {[r.run.execution_id for r in results if r.found]}")
    print(f"simulations to the knot, per execution that reached it: {found_sims}")
    print(f"{'budget':>6s} {'found':>9s} {'simulations':>11s} {'vs full':>7s} {'130 executions':>15s}")
    for b in budgets:
        n_found = sum(1 for s in found_sims if s <= b)
        sims = sum(min(s, b) for s in sims_e)
        print(f"{b:>6d} {n_found:>4d}/{args.n:<4d} {sims:>11d} {sims / max(full, 1):>7.2f} "
              f"{sims * per_sim * 130 / args.n / 60:>11.0f} min")


if __name__ == "__main__":
    main()
