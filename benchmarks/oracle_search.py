"""Oracle search strategies on the same training starts: knots found, simulations, wall time.

    python benchmarks/oracle_search.py --task figure_eight --n 20 \
        --strategy depth_first:broaden=2,4 --strategy best_first:rank_cost=1,stall_cost=1

Each ``--strategy`` is ``search[:key=value,...]`` with ``OracleParams`` fields (``broaden`` takes
``W1,W2``; put it last). The first strategy is the baseline. Every strategy labels executions
0..N-1 of ``knotlab label`` (seed 3000, so the same perturbed starts) in this machine's cores and
prints, per strategy: executions that reached the knot, simulations, wall time, and the ratios
against the baseline; the projected time of 130 executions is wall / N * 130. Run it on a quiet
machine: the wall time is what the labelling hour is about.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.oracle import OracleParams, OracleResult  # noqa: E402


def parse_strategy(text: str, *, max_simulations: int) -> OracleParams:
    search, _, rest = text.partition(":")
    fields: dict[str, object] = {"search": search, "max_simulations": max_simulations}
    while rest:
        key, _, rest = rest.partition("=")
        if key == "broaden":
            value, rest = rest, ""
            fields[key] = OracleParams.parse_broaden(value)
            continue
        value, _, rest = rest.partition(",")
        kind = {f.name: f.type for f in dataclasses.fields(OracleParams)}.get(key)
        if kind is None:
            raise SystemExit(f"--strategy {text}: OracleParams has no field {key!r}")
        fields[key] = int(value) if kind == "int" else value == "true" if kind == "bool" else float(value)
    return OracleParams(**fields)  # type: ignore[arg-type]


def main() -> None:
    from tqdm import tqdm

    from core.datasets import data_path
    from core.evaluate import EpisodeConfig
    from core.oracle import label_many
    from core.tasks import get_task

    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="figure_eight")
    ap.add_argument("--n", type=int, default=20, help="executions 0..N-1 of the labelling starts")
    ap.add_argument("--strategy", action="append", required=True)
    ap.add_argument("--max-simulations", type=int, default=30)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    library = str(data_path(get_task(args.task).library_file))
    config = EpisodeConfig.for_task(args.task)
    rows = []
    for text in args.strategy:
        params = parse_strategy(text, max_simulations=args.max_simulations)
        bar = tqdm(total=args.n, desc=text, unit="execution", dynamic_ncols=True)

        def advance(_result: OracleResult, bar: tqdm = bar) -> None:
            bar.update(1)

        t0 = time.perf_counter()
        results = label_many(library, config, n=args.n, params=params, n_workers=args.workers,
                             on_result=advance)
        wall = time.perf_counter() - t0
        bar.close()
        found = [r for r in results if r.found]
        sims = sum(r.n_simulations for r in results)
        steps = sum(len(r.run.steps) for r in found)
        rows.append((text, len(found), sims, wall, steps, [r.run.execution_id for r in found]))
        print(f"{text}: {len(found)}/{args.n} found, {sims} simulations, {wall:.0f} s", flush=True)
    base = rows[0]
    print(f"\n{args.task}, executions 0..{args.n - 1}, at most {args.max_simulations} simulations each, "
          f"{args.workers} workers")
    print(f"{'strategy':44s} {'found':>7s} {'sims':>6s} {'wall s':>7s} {'130 exec':>9s} "
          f"{'found/base':>10s} {'sims/base':>9s} {'wall/base':>9s} {'steps':>5s}")
    for text, n_found, sims, wall, steps, _ in rows:
        print(f"{text:44s} {n_found:>3d}/{args.n:<3d} {sims:>6d} {wall:>7.0f} {wall / args.n * 130 / 60:>6.0f} min "
              f"{n_found / max(base[1], 1):>10.2f} {sims / max(base[2], 1):>9.2f} {wall / base[3]:>9.2f} {steps:>5d}")
    for text, *_, ids in rows:
        print(f"found by {text}: {ids}")


if __name__ == "__main__":
    main()
